"""How a Tracker's public calls run: in the stepwise order, on the configured BLAS threads.

:class:`TrackerStateError` is the error of a call out of order; :func:`on_blas_threads`
scopes a public method with ``config.blas_threads`` BLAS threads (once, when nested), as
:func:`blas_scope` scopes a block.
"""

from __future__ import annotations

import contextlib
import functools

from threadpoolctl import ThreadpoolController

from batbench.errors import InputError

__all__ = ["TrackerStateError", "blas_scope", "on_blas_threads"]


class TrackerStateError(InputError):
    """A stepwise call made out of order (e.g. ``update()`` before ``predict()``)."""


@functools.lru_cache(maxsize=1)
def blas_controller() -> ThreadpoolController:
    """The process's thread pools, found once.

    ``threadpoolctl.threadpool_limits`` looks for them again at every call (it reads
    ``/proc/self/maps``: 2 ms in a plain process, 3.7 ms in ``benchmarks/workbench_latency.py``'s
    with the widgets' libraries loaded, against 0.03 ms for this controller's ``limit``), which
    a workbench step, click or correction paid each time. Made at the first tracker call, when
    numpy's and scipy's BLAS are loaded (the ones the tracker uses); a library loaded later is
    not limited.
    """
    return ThreadpoolController()


@contextlib.contextmanager
def blas_scope(tracker):
    """Run the block on ``tracker.config.blas_threads`` BLAS threads (0: as the process has).

    Counts its depth in ``tracker._blas_depth``: only the outermost scope of nested calls
    (``run`` calling ``step`` calling ``predict``) enters threadpoolctl.
    """
    if not tracker.config.blas_threads or tracker._blas_depth:
        tracker._blas_depth += 1
        try:
            yield
        finally:
            tracker._blas_depth -= 1
        return
    tracker._blas_depth += 1
    try:
        with blas_controller().limit(limits=tracker.config.blas_threads, user_api="blas"):
            yield
    finally:
        tracker._blas_depth -= 1


def on_blas_threads(method):
    """Run a public Tracker method on ``config.blas_threads`` BLAS threads.

    With more threads LAPACK rounds otherwise, so a track made in a process whose BLAS is
    threaded would differ (by 1e-14) from a batch worker's, which has one thread; a nested call
    (``step`` calling ``predict``) enters threadpoolctl only once.
    """
    @functools.wraps(method)
    def on_blas_threads(self, *args, **kwargs):
        with self._blas_limits():
            return method(self, *args, **kwargs)
    return on_blas_threads
