"""The evidence protocol: what a source of measurements is given for one frame.

An evidence source (:class:`~batbench.tracker.MarkerEvidence`, the image mode's
:class:`~batbench.tracker.images.ImageEvidence`, or your own) has two methods:

``measure(context) -> (uv, sigma, source)``
    The measurements of ``context.frame``: ``uv (C, M, 2)`` OpenCV px (NaN = none),
    ``sigma (C, M)`` px and ``source (C, M)`` (:class:`batbench.schema.Source`). The tracker
    then gates them against the prediction and applies the user's corrections.
``snap(context, camera, uv) -> (uv, snapped)``
    Where a user's click at ``uv (2,)`` px in camera ``camera`` (index) of ``context.frame``
    lands: on an image feature, or unchanged (``snapped`` False) without images.

The :class:`FrameContext` the tracker hands over is frozen: read-only copies of the values the
frame's measurement may depend on, so a source cannot reach into the tracker, and two equal
contexts (:meth:`FrameContext.fingerprint`) give the same measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FrameContext", "PreviousFrame", "frame_context"]


def _frozen(x) -> np.ndarray:
    a = np.array(x, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PreviousFrame:
    """The tracked frame before the one measured (all arrays read-only).

    Attributes
    ----------
    frame : int
        Its frame number.
    visible : (C, M) bool ndarray
        Markers predicted visible there (mesh rays, image bounds).
    observed_uv : (C, M, 2) ndarray
        The measurements its update used, px (NaN = none).
    observed_sigma : (C, M) ndarray
        Their standard deviations, px.
    observed_source : (C, M) int8 ndarray
        Their :class:`batbench.schema.Source`.
    mean : (n_state,) ndarray
        Its posterior mean (pose ``q``, then scale, then rates: ``FrameContext.layout``).
    chol_cov : (n_state, n_state) ndarray
        Its posterior covariance's lower Cholesky factor.
    """

    frame: int
    visible: np.ndarray
    observed_uv: np.ndarray
    observed_sigma: np.ndarray
    observed_source: np.ndarray
    mean: np.ndarray
    chol_cov: np.ndarray


@dataclass(frozen=True, eq=False)
class FrameContext:
    """What an evidence source is given to measure or snap in one frame (read-only).

    Attributes
    ----------
    index : int
        The frame's position in the track (0-based).
    frame : int
        Its frame number.
    next_frame : int or None
        The next frame's number (what a reader may fetch ahead), None at the end.
    rig : CameraRig
    model : ArticulatedModel
    layout : StateLayout
        How the filter state is laid out (``layout.q``, ``layout.scale_of(mean)``).
    config : TrackerConfig
    sequence : object or None
        The sequence (``frames(camera, frame)`` gives images), None for observations only.
    visible : (C, M) bool ndarray
        Markers predicted visible in this frame.
    predicted_uv : (C, M, 2) ndarray
        The Kalman prediction's projections, px.
    predicted_uv_cov : (C, M, 2, 2) ndarray
        Their covariances, px².
    observed : tuple of ndarray
        ``(uv (C, M, 2), sigma (C, M), source (C, M))``: this frame's imported observations
        (marker mode; NaN where none).
    previous : PreviousFrame or None
        The tracked frame before, None when there is none (a frame being initialised).
    """

    index: int
    frame: int
    next_frame: int | None
    rig: object
    model: object
    layout: object
    config: object
    sequence: object
    visible: np.ndarray
    predicted_uv: np.ndarray
    predicted_uv_cov: np.ndarray
    observed: tuple
    previous: PreviousFrame | None

    @property
    def n_cameras(self) -> int:
        return len(self.rig)

    def fingerprint(self) -> tuple:
        """The context's values (frame numbers, configs, arrays as bytes): equal fingerprints,
        equal measurements from a deterministic source (used to reuse a frame's measurement
        when a correction re-runs it from the same prediction)."""
        arrays = [self.visible, self.predicted_uv, self.predicted_uv_cov, *self.observed]
        prev = self.previous
        if prev is not None:
            arrays += [prev.visible, prev.observed_uv, prev.observed_sigma,
                       prev.observed_source, prev.mean, prev.chol_cov]
        return (self.index, self.frame, None if prev is None else prev.frame, self.config,
                *(np.ascontiguousarray(a).tobytes() for a in arrays))


def frame_context(tracker, index: int) -> FrameContext:
    """The :class:`FrameContext` of ``tracker``'s frame position ``index``, from its store.

    ``previous`` is filled when position ``index - 1`` holds a posterior.
    """
    a = tracker._arrays
    frames, uv, sigma, source = tracker._obs
    prev = None
    i0 = index - 1
    if i0 >= 0 and tracker._has_posterior(i0):
        prev = PreviousFrame(
            frame=int(frames[i0]), visible=_frozen(a["visible"][i0].astype(bool)),
            observed_uv=_frozen(a["observed_uv"][i0]),
            observed_sigma=_frozen(a["observed_sigma"][i0]),
            observed_source=_frozen(a["observed_source"][i0]),
            mean=_frozen(a["state_mean"][i0]), chol_cov=_frozen(a["chol_cov"][i0]))
    nxt = int(frames[index + 1]) if index + 1 < len(frames) else None
    return FrameContext(
        index=int(index), frame=int(frames[index]), next_frame=nxt, rig=tracker.rig,
        model=tracker.model, layout=tracker.layout, config=tracker.config,
        sequence=tracker.sequence, visible=_frozen(a["visible"][index].astype(bool)),
        predicted_uv=_frozen(a["predicted_uv"][index]),
        predicted_uv_cov=_frozen(a["predicted_uv_cov"][index]),
        observed=(_frozen(uv[index]), _frozen(sigma[index]), _frozen(source[index])),
        previous=prev)
