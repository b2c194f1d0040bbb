"""Optical-flow prediction of markers from one frame to the next (paper §3.3.2).

Each marker is tracked from frame ``n`` to frame ``n + 1`` by pyramidal Lucas–Kanade
(:func:`cv2.calcOpticalFlowPyrLK`, Bouguet's implementation) and tracked back again; a marker
whose back-tracked point misses its start by more than ``FlowConfig.fb_threshold`` px is
rejected (forward–backward check, Kalal et al. 2010). A marker whose small window around it
changes appearance (normalised cross-correlation below ``FlowConfig.min_ncc``) is rejected too:
measured on rendered scenes where dots vanish between frames (occlusion), LK often stays
put in both directions, so the forward–backward error alone (threshold 0.5 px) rejects 84 %
of vanished dots; with the correlation check (0.9 on 9 x 9 px) 96 %, while no visible dot
was rejected (their forward–backward errors stay below 0.01 px, correlations above 0.98).

**Pyramid reuse.** The Python bindings of OpenCV cannot pass the pyramid of
:func:`cv2.buildOpticalFlowPyramid` to :func:`cv2.calcOpticalFlowPyrLK` (opencv/opencv#4777,
still open: a list of levels is rejected as "not a numpy array"). :class:`OpticalFlowTracker`
therefore caches the levels of every frame's pyramid, keyed by ``(camera, frame)``, and runs
the coarse-to-fine loop itself: one single-level call (``maxLevel=0``) per level, seeded with
twice the flow found one level up. This is the loop OpenCV runs internally (level ``L`` holds
coordinates ``uv / 2**L``; same window, same termination criteria; a level where the point
cannot be refined — window off the level, or too flat — is skipped, and only the
full-resolution level sets the status), so the result equals one multi-level call (tested
against it), while frame ``n + 1``'s pyramid, built for the forward and backward calls, is
reused when ``n + 1`` becomes the reference frame.

**Covariance.** The paper assigns the flow prediction a diagonal covariance with a
pre-configured variance. We keep that as the floor and add the forward–backward error in
quadrature: ``cov = (sigma_flow**2 + (fb_gain * fb_error)**2) * I`` px². The forward–backward
error is a direct, per-marker measurement of how inconsistent the track is, so a marker that
barely passes the check weighs less in the fusion (eq. 9) than one that tracks back exactly;
``fb_gain=0`` gives the paper's constant covariance.

Shapes: ``N`` markers; points are ``(N, 2)`` arrays of ``(u, v)`` OpenCV pixels, NaN = missing.
"""

from __future__ import annotations

import enum
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from batbench.errors import InputError

__all__ = [
    "FlowConfig",
    "FlowPrediction",
    "FlowReason",
    "OpticalFlowTracker",
    "PyramidCache",
    "build_pyramid",
    "predict_flow",
]


class FlowReason(enum.IntEnum):
    """Why a flow prediction is (not) available; the values of ``FlowPrediction.reason``."""

    OK = 0
    """Tracked forward and back within the threshold."""
    OUTSIDE_IMAGE = 1
    """Start or end point outside the image."""
    LOST = 2
    """Lucas–Kanade lost the point (flat window: small eigenvalue, or no convergence)."""
    FORWARD_BACKWARD = 3
    """The back-tracked point misses the start by more than ``fb_threshold``."""
    NOT_REQUESTED = 4
    """The start point was NaN."""
    APPEARANCE = 5
    """The dot does not look the same at both ends (normalised cross-correlation too low)."""


@dataclass(frozen=True)
class FlowConfig:
    """Options of the optical-flow prediction.

    Parameters
    ----------
    window : int
        Side of the Lucas–Kanade integration window, px (odd, >= 3). The default 21 is OpenCV's;
        it must hold the marker dot and enough of the surrounding membrane texture.
    levels : int
        Pyramid levels above the full-resolution image (OpenCV ``maxLevel``). Motions up to
        about ``window / 2 * 2**levels`` px per frame are recovered.
    max_iterations : int
        Lucas–Kanade iterations per level.
    epsilon : float
        Stop iterating when the update is smaller than this, px (of the level).
    min_eigen_threshold : float
        OpenCV's ``minEigThreshold``: a point whose window's spatial-gradient matrix has a
        smaller normalised minimum eigenvalue is lost (flat window).
    fb_threshold : float
        Forward–backward gate, px: reject when ``|backward(forward(uv)) - uv| > fb_threshold``.
    min_ncc : float or None
        Appearance gate: reject when the normalised cross-correlation of the
        ``ncc_window``-square windows around the start and the end point is below this.
        ``None`` switches the check off.
    ncc_window : int
        Side of the appearance window, px (odd); about the size of a dot.
    sigma_flow : float
        Standard deviation of a flow prediction that tracks back exactly, px (the paper's
        pre-configured variance is ``sigma_flow**2``).
    fb_gain : float
        Weight of the forward–backward error in the covariance (see the module docstring).
    """

    window: int = 21
    levels: int = 3
    max_iterations: int = 30
    epsilon: float = 0.01
    min_eigen_threshold: float = 1e-4
    fb_threshold: float = 0.5
    min_ncc: float | None = 0.9
    ncc_window: int = 9
    sigma_flow: float = 1.0
    fb_gain: float = 1.0

    def __post_init__(self) -> None:
        if self.window < 3 or self.window % 2 != 1:
            raise InputError(f"FlowConfig.window must be odd and >= 3 px, got {self.window}")
        if self.levels < 0:
            raise InputError(f"FlowConfig.levels must be >= 0, got {self.levels}")
        if self.max_iterations < 1:
            raise InputError(f"FlowConfig.max_iterations must be >= 1, got {self.max_iterations}")
        for name in ("epsilon", "fb_threshold", "sigma_flow"):
            if not getattr(self, name) > 0:
                raise InputError(f"FlowConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.ncc_window < 3 or self.ncc_window % 2 != 1:
            raise InputError(f"FlowConfig.ncc_window must be odd and >= 3 px, got "
                             f"{self.ncc_window}")
        if self.min_ncc is not None and not -1 <= self.min_ncc <= 1:
            raise InputError(f"FlowConfig.min_ncc must be in [-1, 1] or None, got {self.min_ncc}")
        if not (self.fb_gain >= 0 and self.min_eigen_threshold >= 0):
            raise InputError("FlowConfig.fb_gain and min_eigen_threshold must be >= 0")


class FlowPrediction(NamedTuple):
    """Optical-flow prediction of ``N`` markers in the next frame.

    Attributes
    ----------
    uv : (N, 2) float ndarray
        Predicted positions in the next frame, px; NaN where ``ok`` is False.
    cov : (N, 2, 2) float ndarray
        Covariance of ``uv``, px² (see :class:`FlowConfig`); NaN where ``ok`` is False.
    ok : (N,) bool ndarray
        The prediction is usable.
    fb_error : (N,) float ndarray
        Forward–backward error, px; NaN where it could not be computed.
    lk_error : (N,) float ndarray
        OpenCV's tracking error: mean absolute intensity difference between the two windows,
        gray levels; NaN where the point was lost.
    ncc : (N,) float ndarray
        Normalised cross-correlation of the appearance windows at start and end (see
        ``FlowConfig.min_ncc``); NaN where not computed.
    reason : (N,) int8 ndarray
        A :class:`FlowReason` per marker.
    """

    uv: np.ndarray
    cov: np.ndarray
    ok: np.ndarray
    fb_error: np.ndarray
    lk_error: np.ndarray
    ncc: np.ndarray
    reason: np.ndarray


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise InputError(
            f"{name} must be an 8-bit grayscale (H, W) uint8 image, got dtype {image.dtype} and "
            f"shape {image.shape}; convert colour frames with cv2.cvtColor(..., "
            "cv2.COLOR_BGR2GRAY)"
        )
    return np.ascontiguousarray(image)


def build_pyramid(
    image: np.ndarray, *, config: FlowConfig = FlowConfig()
) -> tuple[np.ndarray, ...]:
    """Gaussian pyramid of an image, as Lucas–Kanade uses it.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
        Grayscale frame.
    config : FlowConfig
        ``window`` and ``levels`` select the pyramid.

    Returns
    -------
    tuple of uint8 ndarray
        Level ``L`` has shape about ``(H / 2**L, W / 2**L)``; pixel ``x`` of level ``L`` is at
        ``x * 2**L`` in the image. Fewer than ``levels + 1`` levels when the image is small.
    """
    image = _check_image(image, "image")
    win = (config.window, config.window)
    _, levels = cv2.buildOpticalFlowPyramid(image, win, config.levels, withDerivatives=False)
    return tuple(np.ascontiguousarray(level) for level in levels)


def _fingerprint(image: np.ndarray) -> tuple:
    """Cheap identity check of a frame: shape and a strided sample of pixels."""
    sample = image[:: max(1, image.shape[0] // 37), :: max(1, image.shape[1] // 41)]
    return image.shape, hash(sample.tobytes())


class PyramidCache:
    """A small least-recently-used cache of image pyramids keyed by ``(camera, frame)``.

    Parameters
    ----------
    config : FlowConfig
        The pyramid's window and levels.
    max_entries : int
        Pyramids kept; two per camera suffice for frame-to-frame tracking.

    Notes
    -----
    A key is trusted to name one image. A sampled fingerprint (shape and a strided subset of
    pixels) catches the common mistake of reusing a key for another image; the pyramid is
    then rebuilt and the event counted in ``n_stale``. ``n_builds`` counts every pyramid
    built, ``n_hits`` every lookup served from the cache.
    """

    def __init__(self, *, config: FlowConfig = FlowConfig(), max_entries: int = 8) -> None:
        if max_entries < 2:
            raise InputError(f"PyramidCache needs max_entries >= 2, got {max_entries}")
        self.config = config
        self.max_entries = max_entries
        self._entries: OrderedDict[Hashable, tuple[tuple, tuple[np.ndarray, ...]]] = OrderedDict()
        self.n_builds = 0
        self.n_hits = 0
        self.n_stale = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def get(self, image: np.ndarray, *, key: Hashable) -> tuple[np.ndarray, ...]:
        """The pyramid of ``image`` (cached under ``key``, built if absent)."""
        image = _check_image(image, "image")
        fingerprint = _fingerprint(image)
        entry = self._entries.get(key)
        if entry is not None:
            if entry[0] == fingerprint:
                self._entries.move_to_end(key)
                self.n_hits += 1
                return entry[1]
            self.n_stale += 1
        pyramid = build_pyramid(image, config=self.config)
        self.n_builds += 1
        self._entries[key] = (fingerprint, pyramid)
        self._entries.move_to_end(key)
        while len(self._entries) > self.max_entries:
            self._entries.popitem(last=False)
        return pyramid

    def clear(self) -> None:
        """Forget every pyramid (the counters are kept)."""
        self._entries.clear()


def _lk_coarse_to_fine(prev_pyr, next_pyr, uv, config: FlowConfig):
    """Pyramidal LK over prebuilt pyramids; ``uv`` (M, 2) finite float32. Returns uv, ok, err."""
    n_level = min(len(prev_pyr), len(next_pyr))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.max_iterations,
                config.epsilon)
    win = (config.window, config.window)
    guess = None
    for level in range(n_level - 1, -1, -1):
        start = (uv * np.float32(0.5**level)).reshape(-1, 1, 2)
        init = start.copy() if guess is None else guess * np.float32(2.0)
        # as inside OpenCV, a failure on a coarse level (window off the level, flat window)
        # only skips that level's refinement; the status is the full-resolution level's
        guess, status, err = cv2.calcOpticalFlowPyrLK(
            prev_pyr[level], next_pyr[level], start, init, winSize=win, maxLevel=0,
            criteria=criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            minEigThreshold=config.min_eigen_threshold,
        )
    ok = status.reshape(-1).astype(bool)
    return guess.reshape(-1, 2).astype(float), ok, err.reshape(-1).astype(float)


def _window_ncc(image_a, uv_a, image_b, uv_b, window: int) -> np.ndarray:
    """Normalised cross-correlation of ``window``-square windows centred on (M, 2) points.

    Windows are sampled bilinearly at sub-pixel positions, all at once by one
    :func:`cv2.remap` per image on an (M * window, window) map. NaN for a flat window.
    """
    m = len(uv_a)
    grid = np.arange(window, dtype=np.float32) - np.float32(window // 2)

    def sample(image, uv):
        map_u = np.broadcast_to(uv[:, 0, None, None].astype(np.float32) + grid[None, None, :],
                                (m, window, window)).reshape(m * window, window)
        map_v = np.broadcast_to(uv[:, 1, None, None].astype(np.float32) + grid[None, :, None],
                                (m, window, window)).reshape(m * window, window)
        out = cv2.remap(image, np.ascontiguousarray(map_u), np.ascontiguousarray(map_v),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out = out.reshape(m, window * window).astype(float)
        return out - out.mean(axis=1, keepdims=True)

    a, b = sample(image_a, uv_a), sample(image_b, uv_b)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (a * b).sum(axis=1) / np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))


def _inside(uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    return (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)


def _flow_from_pyramids(prev_pyr, next_pyr, uv, config: FlowConfig) -> FlowPrediction:
    uv = np.asarray(uv, dtype=float)
    if uv.ndim != 2 or uv.shape[-1] != 2:
        raise InputError(f"uv must have shape (N, 2) (u, v) px, got {uv.shape}")
    n = len(uv)
    shape = prev_pyr[0].shape
    if next_pyr[0].shape != shape:
        raise InputError(f"the two frames differ in size: {shape} and {next_pyr[0].shape}")
    reason = np.full(n, FlowReason.OK, dtype=np.int8)
    finite = np.isfinite(uv).all(axis=-1)
    reason[~finite] = FlowReason.NOT_REQUESTED
    start_in = finite & _inside(np.where(finite[:, None], uv, 0.0), shape)
    reason[finite & ~start_in] = FlowReason.OUTSIDE_IMAGE
    out_uv = np.full((n, 2), np.nan)
    fb_error = np.full(n, np.nan)
    lk_error = np.full(n, np.nan)
    ncc = np.full(n, np.nan)
    idx = np.flatnonzero(start_in)
    if idx.size:
        start = uv[idx].astype(np.float32)
        fwd, ok_f, err_f = _lk_coarse_to_fine(prev_pyr, next_pyr, start, config)
        back, ok_b, _ = _lk_coarse_to_fine(next_pyr, prev_pyr, fwd.astype(np.float32), config)
        fb = np.hypot(*(back - start).T)
        lost = ~(ok_f & ok_b)
        end_out = ~lost & ~_inside(fwd, shape)
        fb_bad = ~lost & ~end_out & ~(fb <= config.fb_threshold)
        sub = np.full(idx.size, FlowReason.OK, dtype=np.int8)
        tracked = ~(lost | end_out)
        if tracked.any():
            ncc[idx[tracked]] = _window_ncc(prev_pyr[0], start[tracked], next_pyr[0],
                                            fwd[tracked], config.ncc_window)
        if config.min_ncc is not None:
            sub[tracked & ~(ncc[idx] >= config.min_ncc)] = FlowReason.APPEARANCE
        sub[fb_bad] = FlowReason.FORWARD_BACKWARD
        sub[end_out] = FlowReason.OUTSIDE_IMAGE
        sub[lost] = FlowReason.LOST
        reason[idx] = sub
        fb_error[idx] = np.where(lost, np.nan, fb)
        lk_error[idx] = np.where(ok_f, err_f, np.nan)
        out_uv[idx] = fwd
    ok = reason == FlowReason.OK
    out_uv[~ok] = np.nan
    variance = config.sigma_flow**2 + (config.fb_gain * fb_error) ** 2
    cov = variance[:, None, None] * np.eye(2)
    cov[~ok] = np.nan
    return FlowPrediction(uv=out_uv, cov=cov, ok=ok, fb_error=fb_error, lk_error=lk_error,
                          ncc=ncc, reason=reason)


def predict_flow(
    image: np.ndarray, next_image: np.ndarray, uv: np.ndarray, *, config: FlowConfig = FlowConfig()
) -> FlowPrediction:
    """Predict markers in ``next_image`` by pyramidal Lucas–Kanade (no caching).

    Parameters
    ----------
    image, next_image : (H, W) uint8 ndarray
        Frames ``n`` and ``n + 1`` of one camera.
    uv : (N, 2) float ndarray
        Marker positions in ``image``, OpenCV px; NaN rows are not tracked.
    config : FlowConfig

    Returns
    -------
    FlowPrediction

    See Also
    --------
    OpticalFlowTracker : the same, reusing each frame's pyramid between consecutive calls.

    Examples
    --------
    >>> import numpy as np
    >>> v, u = np.mgrid[0:64, 0:64]
    >>> blob = lambda cu, cv: 40 + 200 * np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / 8.0)
    >>> a, b = blob(30.0, 32.0).astype(np.uint8), blob(31.5, 32.0).astype(np.uint8)
    >>> pred = predict_flow(a, b, np.array([[30.0, 32.0], [np.nan, np.nan]]))
    >>> bool(abs(pred.uv[0, 0] - 31.5) < 0.1), pred.ok.tolist(), pred.reason.tolist()
    (True, [True, False], [0, 4])
    """
    prev_pyr = build_pyramid(image, config=config)
    next_pyr = build_pyramid(next_image, config=config)
    return _flow_from_pyramids(prev_pyr, next_pyr, uv, config)


class OpticalFlowTracker:
    """Frame-to-frame optical-flow prediction that reuses image pyramids.

    The one stateful object of this module: it holds a :class:`PyramidCache` and nothing
    else, so it can be dropped and rebuilt at any time without changing results.

    Parameters
    ----------
    config : FlowConfig
    max_cached : int
        Pyramids kept (least recently used are dropped); use ``2 * n_camera`` or more.

    Examples
    --------
    >>> import numpy as np
    >>> v, u = np.mgrid[0:64, 0:64]
    >>> frames = [(40 + 200 * np.exp(-((u - 30 - k) ** 2 + (v - 32) ** 2) / 8.0)).astype(np.uint8)
    ...           for k in range(3)]
    >>> tracker = OpticalFlowTracker()
    >>> uv = np.array([[30.0, 32.0]])
    >>> for n in range(2):
    ...     uv = tracker.predict(frames[n], frames[n + 1], uv, camera="cam0", frame=n).uv
    >>> tracker.cache.n_builds, tracker.cache.n_hits   # frame 1 built once, reused once
    (3, 1)
    """

    def __init__(self, config: FlowConfig = FlowConfig(), *, max_cached: int = 8) -> None:
        self.config = config
        self.cache = PyramidCache(config=config, max_entries=max_cached)

    def predict(
        self,
        image: np.ndarray,
        next_image: np.ndarray,
        uv: np.ndarray,
        *,
        camera: Hashable,
        frame: int,
        next_frame: int | None = None,
    ) -> FlowPrediction:
        """Predict markers of ``camera`` from frame ``frame`` to ``next_frame``.

        Parameters
        ----------
        image, next_image : (H, W) uint8 ndarray
            The two frames.
        uv : (N, 2) float ndarray
            Marker positions in ``image``, px; NaN rows are not tracked.
        camera : hashable
            Camera name or index (part of the cache key).
        frame : int
            Index of ``image``.
        next_frame : int, optional
            Index of ``next_image``; default ``frame + 1`` (use ``frame - 1`` to track
            backwards in time).

        Returns
        -------
        FlowPrediction
        """
        next_frame = frame + 1 if next_frame is None else next_frame
        prev_pyr = self.cache.get(image, key=(camera, frame))
        next_pyr = self.cache.get(next_image, key=(camera, next_frame))
        return _flow_from_pyramids(prev_pyr, next_pyr, uv, self.config)
