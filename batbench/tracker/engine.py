"""The Tracker as an engine for interaction (issue 12): made from a folder, run and stopped.

:class:`Interaction` is the part of :class:`~batbench.tracker.Tracker` the notebook workbench
needs besides the user's edits (:mod:`batbench.tracker.edits`): constructors from a sequence
folder or an Observations Dataset, a run one frame at a time that the caller can stop
(:meth:`iter_run`), and ``close()`` with the context manager. They only call the stepwise
methods, in the order ``run()`` does, so the numbers are those of the plain API bit for bit.
A mixin of ``Tracker``: the methods are the Tracker's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from batbench.errors import InputError
from batbench.tracker.config import TrackerConfig

if TYPE_CHECKING:
    from batbench.tracker.tracker import Tracker

__all__ = ["Interaction"]


class Interaction:
    """Constructors, a stoppable run, close() (a mixin of ``Tracker``)."""

    @classmethod
    def from_sequence(cls, sequence, *, model=None, config: TrackerConfig | None = None,
                      mode=None, evidence=None) -> Tracker:
        """A tracker of a sequence folder (a path) or an opened :class:`Sequence`.

        Parameters
        ----------
        sequence : str, Path or Sequence
        model : str or ArticulatedModel, optional
            Default: the sequence's ``model`` entry.
        mode : {"markers", "images", "auto"}, optional
            ``"auto"``: images when the sequence has frames, else markers. Default markers.
        """
        if not hasattr(sequence, "rig"):
            from batbench.io import open_sequence

            sequence = open_sequence(sequence)
        if mode == "auto":
            mode = "images" if getattr(sequence, "has_frames", False) else "markers"
        return cls(sequence, model=model or getattr(sequence, "model", "bat52"), config=config,
                   mode=mode, evidence=evidence)

    @classmethod
    def from_observations(cls, observations, rig, *, fps=None, model="bat52",
                          config: TrackerConfig | None = None, title=None) -> Tracker:
        """A marker-mode tracker of an Observations Dataset without images.

        Parameters
        ----------
        observations : xarray.Dataset
            ``uv(frame, camera, marker, uv_axis)`` px (and optional ``sigma``, ``source``).
        rig : CameraRig
            Cameras in the observations' camera order.
        fps : float, optional
            Default: the observations' ``fps`` attribute.
        """
        fps = observations.attrs.get("fps") if fps is None else fps
        if fps is None:
            raise InputError("from_observations needs fps= (the observations have no 'fps' "
                             "attribute)")
        return cls(None, model=model, config=config, rig=rig, observations=observations,
                   fps=fps, title=title)

    def iter_run(self, stop=None):
        """Track like :meth:`run`, one frame per iteration; stop iterating to cancel.

        Yields
        ------
        int
            The frame number just tracked. Closing the generator (``break``) leaves the tracker
            at that frame, consistent; tracking can go on later from there.
        """
        if self._finish_cycle():
            yield self.frame
        last = self.n_frames if stop is None else self._frame_index(stop)
        for _ in range(self._index + 1, last):
            self.step()
            yield self.frame

    def close(self) -> None:
        """Stop the evidence's image reader thread (it restarts on demand)."""
        closer = getattr(self.evidence, "close", None)
        if closer is not None:
            closer()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
