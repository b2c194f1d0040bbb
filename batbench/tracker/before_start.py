"""The frames before a track's start: tracked backward from it, then forward with the rest.

:func:`track_before_start` is :meth:`batbench.Tracker.track_before_start`. The start is the
earliest well-observed frame, not the first with data: the animal may enter the view, or a
lab's first frames be sparse. A time-reversed pass (the same filter on the frames in reverse
order, rates negated, :func:`time_reversed`: the motion model is the same either way in time)
carries the start's posterior back to the first frame with data. The tracker then starts there
with that estimate and tracks the whole flight forward, so the track is one forward filter,
which :meth:`~batbench.Tracker.smooth` smooths as any other. The estimate's covariance is
widened by the start's own (one frame's fit), so that the frames before the start, which the
forward pass sees again, do not count twice at full weight. Corrections of those frames are
used by both passes.
"""

from __future__ import annotations

import numpy as np

from batbench.filtering import Gaussian
from batbench.tracker.measurement import MarkerEvidence

__all__ = ["first_data_frame", "time_reversed", "track_before_start"]


def time_reversed(layout, g: Gaussian) -> Gaussian:
    """The state ``g`` with time running the other way: rates negated (a second derivative
    keeps its sign).

    Parameters
    ----------
    layout : StateLayout
        Where the state's rates are (``layout.velocity``).
    g : Gaussian
        ``(n_state,)`` filter state.
    """
    flip = np.ones(layout.n_state)
    flip[layout.velocity] = -1.0
    return Gaussian(g.mean * flip, g.chol_cov * np.outer(flip, flip))   # D L D


def first_data_frame(data_points) -> int:
    """Position of the first frame with any 2D point (0 when there is none).

    Parameters
    ----------
    data_points : (n_frame,) int array_like
        The 2D points of each frame (:attr:`batbench.Tracker.data_points`).
    """
    seen = np.asarray(data_points) > 0
    return int(np.argmax(seen)) if seen.any() else 0


def track_before_start(tracker) -> bool:
    """Track ``tracker``'s frames before its initial frame: backward, then all forward.

    Marker mode only, and only from a start on the data's own points, right after
    ``initialize()`` (a start on clicks keeps its frame as the first: the clicks are that
    frame's data); otherwise nothing is done.

    Parameters
    ----------
    tracker : Tracker
        Initialised (stage "updated" at its initial frame). The backward pass is a tracker of
        the reversed frames made of its parts (``Tracker._sharing``); ``tracker`` then holds
        the first frame with data as its initial frame, with the widened estimate there.

    Returns
    -------
    bool
        True when frames before the start were tracked (the initial frame moved).
    """
    t = tracker
    i0, first = t._init_index, first_data_frame(t.data_points)
    if t.stage != "updated" or t._index != i0 or first >= i0 or \
            t._init_clicked or not isinstance(t.evidence, MarkerEvidence):
        return False
    _, uv, sig, src = t._obs
    back = slice(i0, first - 1 if first else None, -1)
    # the same model, dynamics and noise on the frames in reverse order, a store of its own
    rev = type(t)._sharing(t, (np.arange(i0 - first + 1), uv[back], sig[back], src[back]),
                           t._corrections.time_reversed(i0, first))
    start = t._posterior(i0)
    rev._index = rev._init_index = 0
    rev._write_posterior(0, time_reversed(t.layout, start), t._arrays["observed_uv"][i0])
    rev._stage = "updated"
    rev.run(progress=False, before_start=False)
    last = rev._index
    end = time_reversed(t.layout, rev._posterior(last))
    widened = Gaussian.from_covariance(end.mean, end.covariance + start.covariance)
    t._clear_after(-1)
    for name in t._arrays:
        t._arrays[name][first] = rev._arrays[name][last]
    t._index = t._init_index = first
    t._write_posterior(first, widened, t._arrays["observed_uv"][first])
    n_bad = int(np.sum(rev._arrays["diverged"][1:last + 1]))
    frames = t._obs[0]
    t.messages.append(
        f"frames {int(frames[first])}..{int(frames[i0]) - 1} before the start tracked "
        f"backward from frame {int(frames[i0])}"
        + (f" ({n_bad} failed the innovation gate)" if n_bad else "")
        + f"; the track starts at frame {int(frames[first])}")
    return True
