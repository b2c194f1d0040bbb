"""Image mode: measurements from the frames themselves (paper §3.3.2, §3.3.3, §3.4, §3.5).

:class:`ImageEvidence` plugs into :class:`~batbench.tracker.Tracker` (``evidence=`` or
``mode="images"``) in place of the marker mode's observations. For frame ``i`` and every camera:

1. **Optical-flow prediction** (§3.3.2) of each marker from frame ``i - 1`` to ``i``
   (:class:`~batbench.features.OpticalFlowTracker`, pyramids reused between frames).
   *Start points*: the previous frame's measurement where it is precise (``observed_sigma <=
   start_sigma_max``: corner measurements and corrections) and not itself a flow measurement
   (flow chained on flow drifts with the texture), else the projection of the previous
   posterior mean. The initial clicks (1.5 px) are therefore not used as start points:
   the model fitted to all clicks of all cameras projects closer to the dots than any one click
   (bundled sample, frame 0: 0.78 px median, 1.7 px 95th percentile, against 1.74 / 3.3 px).
   Only markers visible at both frames are tracked: a marker hidden at ``i - 1`` has no image
   of its own there, its flow would follow whatever hides it.
2. **Fusion** (§3.3.3, eq. 9, :func:`~batbench.features.fuse_predictions`) with the Kalman
   prediction ``predicted_uv[i]``, whose covariance is ``predicted_uv_cov[i]`` plus the
   measurement noise ``kalman_sigma_px**2 I`` (the additive term ``v⁽²⁾`` of eq. 8, "estimated
   from the covariance matrix of measurements in the previous time-step": by default
   ``TrackerConfig.marker_sigma_px``).
3. **Refinement** (§3.5, :func:`~batbench.features.refine_markers`): Harris features in windows
   sized from the fused covariance, for markers predicted visible (§3.4; the visibility is the
   tracker's, computed from the Kalman prediction's mesh); wide predictions are searched
   after and apart from the narrow ones (``wide_sigma``). Each found feature is a measurement
   with ``source = Source.CORNER`` and standard deviation ``CornerConfig.measurement_sigma``.

**Flow-only measurements.** The paper measures only corners; the flow prediction only places
and sizes the search. With ``flow_fallback=True`` a marker whose corner search failed (no
feature, or ambiguous) but whose flow prediction passed its checks is measured at the flow
prediction with ``source = Source.FLOW`` and the flow's own standard deviation (at least
``FlowConfig.sigma_flow``); it is never a start point of the next frame's flow (flow chained
on flow drifts with the texture it follows). Off by default, as in the paper: on the bundled
sample and seeds 11 and 12 (``benchmarks/ablation.py``) the fused prediction loses no marker,
so the fallback changes the RMS errors by less than 0.01 degree.

User corrections are applied by the tracker after :meth:`ImageEvidence.measure` and keep
``Source.USER``; :meth:`ImageEvidence.snap` moves a correction click onto the nearest Harris
feature of the frame (:func:`~batbench.features.refine_click`).

Shapes: ``C`` cameras, ``M`` model markers; points ``(C, M, 2)`` OpenCV px, NaN = missing.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from batbench.errors import InputError
from batbench.features import (
    CornerConfig,
    CornerMeasurement,
    CornerReason,
    FlowConfig,
    OpticalFlowTracker,
    fuse_predictions,
    largest_eigenvalue_2x2,
    refine_click,
    refine_markers,
)
from batbench.schema import Source

__all__ = ["ImageConfig", "ImageEvidence", "PREDICTION_MODES"]

PREDICTION_MODES = ("fused", "kalman", "flow")


#: px: the flow box's edges lie on this grid (rounded to the pyramid's)
_BOX_GRID = 64


@dataclass(frozen=True)
class ImageConfig:
    """Options of the image mode (frozen).

    Attributes
    ----------
    prediction : {"fused", "kalman", "flow"}
        The prediction that centres and sizes the corner search: eq. 9 on both (``"fused"``,
        the paper's), the Kalman prediction alone (``"kalman"``: no optical flow) or the
        optical flow alone (``"flow"``: markers without a flow prediction are not measured).
        The last two exist for the ablation (``benchmarks/ablation.py``).
    flow : FlowConfig
        Default: ``levels=2`` (motions up to about 40 px per frame). Measured on the bundled
        sample (every visible marker, 59 frame pairs, from the true positions; markers move up
        to 20 px per frame): the same predictions as with 3 levels (6017 tracked, median error
        0.086 px, 99th percentile 0.69 px) in 5.3 instead of 7.1 ms per frame of 4 cameras;
        1 level lost 1.3 % of them.
    corners : CornerConfig
        Default: ``subpixel="harris"``. Measured on the bundled sample (every visible marker
        of every 4th frame, predictions 1 px off): median error 0.080 px, 95th percentile
        0.38 px, against 0.126 / 0.46 px for the log-quadratic fit, whose worst markers (wing
        tips, ankles: dots on a membrane corner) are biased by 0.3 px.
    kalman_sigma_px : float or None
        Standard deviation (px) added in quadrature to the Kalman prediction's covariance
        before the fusion (eq. 8's additive term). ``None``: ``TrackerConfig.marker_sigma_px``.
    start_sigma_max : float
        A previous measurement with at most this standard deviation (px) is the flow's start
        point; otherwise the previous posterior's projection is.
    flow_fallback : bool
        Measure a marker at its flow prediction (``Source.FLOW``) where the corner search
        failed and the flow passed its checks.
    wide_sigma : float or None
        Predictions wider than this (standard deviation along the widest axis, px) are
        searched in a second pass, apart from the narrow ones: a lost marker's uncertainty
        grows while it is not measured, and in one pass its gate overlaps its neighbours', so
        they become ambiguous, go unmeasured and grow in turn (measured with
        ``prediction="kalman"``: seed 11 lost every marker by frame 34). In the second pass
        wide markers are ambiguous only among themselves, and a dot a narrow marker claimed
        (within ``CornerConfig.min_separation``) is not theirs. ``None``: ``max_half_window /
        window_scale`` (5 px with the defaults), beyond which the search window no longer
        covers the gate.
    snap_radius : float
        Search radius of :meth:`ImageEvidence.snap`, px.
    cached_frames : int
        Frames kept in memory per camera (the previous and the current frame are needed;
        more make ``rewind`` and re-runs cheaper).
    prefetch : bool
        Read the next frame's images in a background thread while the filter works (one
        thread; every read of the sequence goes through it, so video decoders are never
        used from two threads).
    crop_flow : bool
        Run Lucas–Kanade on the part of the two images around the markers (see
        :meth:`ImageEvidence.flow_box`) instead of the whole images: OpenCV computes the
        image derivatives of a whole level at every call, which dominated the cost of the
        flow on 1024 x 1024 frames. The box keeps ``(window // 2 + 2) * 2**levels + 16`` px
        around the start points, so every level's window lies inside, and its edges lie on a
        64 px grid, so that successive frame pairs mostly share a box and the frame they share
        has its pyramid built once (on the sample, 1162 pyramids built and 750 reused over
        239 frames, against 1911 and 1; the track is the same bit for bit).
    """

    prediction: str = "fused"
    flow: FlowConfig = field(default_factory=lambda: FlowConfig(levels=2))
    corners: CornerConfig = field(default_factory=lambda: CornerConfig(subpixel="harris"))
    kalman_sigma_px: float | None = None
    start_sigma_max: float = 1.0
    flow_fallback: bool = False
    wide_sigma: float | None = None
    snap_radius: float = 6.0
    cached_frames: int = 4
    prefetch: bool = True
    crop_flow: bool = True

    def __post_init__(self):
        if self.prediction not in PREDICTION_MODES:
            raise InputError(f"ImageConfig.prediction must be one of {PREDICTION_MODES}, got "
                             f"{self.prediction!r}")
        if self.kalman_sigma_px is not None and not self.kalman_sigma_px >= 0:
            raise InputError("ImageConfig.kalman_sigma_px must be >= 0 px or None")
        if self.wide_sigma is not None and not self.wide_sigma > 0:
            raise InputError("ImageConfig.wide_sigma must be > 0 px or None")
        if not (self.start_sigma_max >= 0 and self.snap_radius > 0):
            raise InputError("ImageConfig.start_sigma_max must be >= 0 and snap_radius > 0 px")
        if self.cached_frames < 2:
            raise InputError("ImageConfig.cached_frames must be >= 2 (previous and current)")


class ImageEvidence:
    """Measurements of a frame from its images: flow, fusion (eq. 9), Harris refinement.

    Parameters
    ----------
    config : ImageConfig, optional
    prediction : {"fused", "kalman", "flow"}, optional
        Shortcut for ``ImageConfig(prediction=...)``.

    Attributes
    ----------
    name : str
        ``"images"`` (the track's ``mode`` attribute).
    config : ImageConfig
    last : dict
        Diagnostics of the latest :meth:`measure`: ``flow`` (FlowPrediction per camera),
        ``fused`` (FusedPrediction, ``(C, M, ...)``), ``corners`` (CornerMeasurement per
        camera); ``flow`` holds None for a camera without markers to track. For inspection;
        never read back by the tracker.

    Notes
    -----
    The object holds caches only (frames, image pyramids), keyed by camera and frame number:
    results do not depend on what was measured before, so ``rewind`` and corrections re-run a
    frame exactly.

    Examples
    --------
    >>> from batbench.demo import SAMPLE
    >>> from batbench.io import open_sequence
    >>> from batbench.tracker import Tracker
    >>> tracker = Tracker(open_sequence(SAMPLE), evidence=ImageEvidence())
    >>> fit = tracker.initialize(frame=0)
    >>> _ = tracker.run(stop=3, progress=False)
    >>> int(tracker.ds.n_measurements.sel(frame=2)) > 0      # flow and corners measured
    True
    """

    name = "images"

    def __init__(self, config: ImageConfig | None = None, *, prediction: str | None = None):
        config = ImageConfig() if config is None else config
        if prediction is not None:
            config = dataclasses.replace(config, prediction=prediction)
        self.config = config
        self._lk: dict[int, OpticalFlowTracker] = {}
        self._frames: OrderedDict = OrderedDict()     # (camera, frame) -> image or Future
        self._reader: ThreadPoolExecutor | None = None
        self.last: dict = {}
        self._memo: tuple | None = None     # (inputs, results) of the last measure()

    def close(self) -> None:
        """Stop the reading thread and forget cached frames (both come back on demand)."""
        if self._reader is not None:
            self._reader.shutdown(wait=True, cancel_futures=True)
            self._reader = None
        self._frames.clear()

    def to_toml(self) -> str:
        """The configuration as TOML text (saved in the track's ``evidence_config``)."""
        import tomli_w

        data = dataclasses.asdict(self.config)
        data = {k: v for k, v in data.items() if v is not None}
        for part in ("flow", "corners"):
            data[part] = {k: v for k, v in data[part].items() if v is not None}
        return tomli_w.dumps(data)

    # ------------------------------------------------------------------ frames
    @staticmethod
    def _sequence(seq):
        if seq is None or not hasattr(seq, "frames"):
            raise InputError("image mode needs a sequence with frames: Tracker(open_sequence("
                             "path), evidence=ImageEvidence()); use marker mode for "
                             "observations without images")
        return seq

    def frame_image(self, sequence, camera: int, frame: int) -> np.ndarray:
        """The ``(H, W)`` uint8 image of camera ``camera`` (index) at frame number ``frame``
        of ``sequence`` (cached, read ahead in a thread)."""
        key = (int(camera), int(frame))
        entry = self._frames.get(key)
        if entry is None:
            entry = self._request(sequence, key)
        self._frames.move_to_end(key)
        if not isinstance(entry, np.ndarray):
            entry = entry.result()
            self._frames[key] = entry
        return entry

    def _request(self, sequence, key):
        seq = self._sequence(sequence)
        if self.config.prefetch:
            if self._reader is None:
                self._reader = ThreadPoolExecutor(1, thread_name_prefix="batbench-frames")
            entry = self._reader.submit(seq.frames, *key)
        else:
            entry = seq.frames(*key)
        self._frames[key] = entry
        while len(self._frames) > self.config.cached_frames * len(seq.rig):
            self._frames.popitem(last=False)
        return entry

    def _prefetch(self, context) -> None:
        """Start reading the frames after ``context``'s."""
        if not self.config.prefetch or context.next_frame is None:
            return
        for c in range(context.n_cameras):
            key = (c, context.next_frame)
            if key not in self._frames:
                self._request(context.sequence, key)

    @property
    def pyramid_counts(self) -> tuple[int, int]:
        """``(built, reused)``: image pyramids built for the flow, and lookups served from the
        cache, over every camera since this evidence was made."""
        caches = [lk.cache for lk in self._lk.values()]
        return sum(c.n_builds for c in caches), sum(c.n_hits for c in caches)

    def _flow_tracker(self, camera: int) -> OpticalFlowTracker:
        """One tracker (and pyramid cache) per camera."""
        lk = self._lk.get(camera)
        if lk is None:
            lk = self._lk[camera] = OpticalFlowTracker(self.config.flow, max_cached=4)
        return lk

    # ------------------------------------------------------------------ the evidence protocol
    def start_points(self, previous, context, wanted=None) -> np.ndarray:
        """Flow start points ``(C, M, 2)`` px in the frame ``previous`` (a
        :class:`~batbench.tracker.context.PreviousFrame` of ``context``; see the module doc).

        ``wanted (C, M)`` bool limits them to those markers (the others are NaN); the
        posterior's projection is computed only when a wanted marker needs it.
        """
        obs = previous.observed_uv
        precise = (np.isfinite(obs).all(-1)
                   & (previous.observed_sigma <= self.config.start_sigma_max)
                   & (previous.observed_source != Source.FLOW))
        wanted = np.ones(precise.shape, bool) if wanted is None else wanted
        start = np.where((precise & wanted)[..., None], obs, np.nan)
        if (wanted & ~precise).any():
            mean = previous.mean
            proj = context.rig.project(context.model.marker_positions(
                mean[:context.model.n_q], scale=context.layout.scale_of(mean)))
            start = np.where((wanted & ~precise)[..., None], proj, start)
        return start

    def flow_box(self, points, shape) -> tuple[int, int, int, int]:
        """The image box ``(u0, v0, u1, v1)`` (px, end exclusive) the flow runs in.

        Parameters
        ----------
        points : (N, 2) ndarray
            Start points, px (NaN ignored; at least one finite).
        shape : (int, int)
            Image ``(H, W)``.
        """
        flow = self.config.flow
        step = 2**flow.levels
        margin = (flow.window // 2 + 2) * step + 16
        finite = points[np.isfinite(points).all(-1)]
        # edges on a coarse grid (a multiple of the pyramid's): the boxes of successive frame
        # pairs then mostly coincide, and the pyramid of the frame the two pairs share is
        # built once (the cache is keyed by the box)
        grid = step * max(1, _BOX_GRID // step)
        lo = np.floor((finite.min(0) - margin) / grid) * grid
        hi = np.ceil((finite.max(0) + margin + 1) / grid) * grid
        u0, v0 = (int(max(0, x)) for x in lo)
        u1, v1 = int(min(shape[1], hi[0])), int(min(shape[0], hi[1]))
        return u0, v0, u1, v1

    def _flow(self, c, image0, image1, start, f0, f1):
        lk = self._flow_tracker(c)
        if not self.config.crop_flow:
            return lk.predict(image0, image1, start, camera=c, frame=f0, next_frame=f1)
        u0, v0, u1, v1 = box = self.flow_box(start, image0.shape)
        off = np.array([u0, v0], float)
        pred = lk.predict(image0[v0:v1, u0:u1], image1[v0:v1, u0:u1], start - off,
                          camera=(c, box), frame=f0, next_frame=f1)
        return pred._replace(uv=pred.uv + off)

    def measure(self, context):
        """Measurements of the frame of ``context`` (a
        :class:`~batbench.tracker.context.FrameContext` with a ``previous`` frame).

        Parameters
        ----------
        context : FrameContext
            The predicted frame: ``predicted_uv``, ``predicted_uv_cov``, ``visible``, and the
            tracked frame before it.

        Returns
        -------
        uv : (C, M, 2) ndarray
            OpenCV px, NaN = not measured.
        sigma : (C, M) ndarray
            Standard deviations, px (NaN where not measured).
        source : (C, M) int8 ndarray
            ``Source.CORNER`` / ``Source.FLOW`` / ``Source.NONE``.
        """
        # A correction re-runs its frame's update from the same prediction: the flow and
        # corners then come out the same, so the last frame's are reused when its context is
        # equal (half of a correction's time in the workbench)
        inputs = (context.fingerprint(), self.config)
        if self._memo is not None and self._memo[0] == inputs:
            self._prefetch(context)
            return tuple(x.copy() for x in self._memo[1])
        out = self._measure(context)
        self._memo = (inputs, tuple(x.copy() for x in out))
        return out

    def _measure(self, context):
        cfg = self.config
        prev = context.previous
        seq = context.sequence
        C, M = context.n_cameras, context.model.n_marker
        visible = context.visible
        kal_uv = context.predicted_uv
        r = context.config.marker_sigma_px if cfg.kalman_sigma_px is None else \
            cfg.kalman_sigma_px
        kal_cov = context.predicted_uv_cov + r**2 * np.eye(2)
        images = [self.frame_image(seq, c, context.frame) for c in range(C)]

        flow_uv = np.full((C, M, 2), np.nan)
        flow_cov = np.full((C, M, 2, 2), np.nan)
        flows = [None] * C
        self._prefetch(context)
        if cfg.prediction != "kalman":
            both = visible & prev.visible
            start = self.start_points(prev, context, both)
            f0, f1 = prev.frame, context.frame
            for c in range(C):
                if not both[c].any():
                    continue
                pred = self._flow(c, self.frame_image(seq, c, f0), images[c], start[c], f0, f1)
                flow_uv[c], flow_cov[c] = pred.uv, pred.cov
                flows[c] = pred
        if cfg.prediction == "flow":
            fused = fuse_predictions(np.full_like(kal_uv, np.nan), kal_cov, flow_uv, flow_cov)
        else:
            fused = fuse_predictions(kal_uv, kal_cov, flow_uv, flow_cov)

        uv = np.full((C, M, 2), np.nan)
        sigma = np.full((C, M), np.nan)
        source = np.zeros((C, M), np.int8)
        narrow = self._narrow(fused.cov)
        want = visible & np.isfinite(fused.uv).all(-1)
        cov = np.where(want[..., None, None], fused.cov, np.eye(2))
        corners = [self._refine(images[c], fused.uv[c], cov[c], want[c] & narrow[c],
                                want[c] & ~narrow[c]) for c in range(C)]
        for c, m in enumerate(corners):
            want_c = want[c]
            uv[c][m.found] = m.uv[m.found]
            sigma[c][m.found] = cfg.corners.measurement_sigma
            source[c][m.found] = Source.CORNER
            if cfg.flow_fallback:
                use = want_c & ~m.found & np.isfinite(flow_uv[c]).all(-1)
                uv[c][use] = flow_uv[c][use]
                sigma[c][use] = np.sqrt(flow_cov[c][use, 0, 0])
                source[c][use] = Source.FLOW
        self.last = {"flow": flows, "fused": fused, "corners": corners}
        return uv, sigma, source

    def refine_corners(self, image, uv, cov) -> CornerMeasurement:
        """Corner measurements of one camera's predictions, the narrow ones first.

        What :meth:`measure` does in each camera: predictions whose widest standard deviation
        is at most ``config.wide_sigma`` are refined first; the wide ones then, and a wide one
        whose corner lies within ``min_separation`` of a narrow one's is ambiguous (it does not
        take the narrow marker's dot).

        Parameters
        ----------
        image : (H, W) uint8 ndarray
        uv : (M, 2) ndarray
            Predicted positions, OpenCV px.
        cov : (M, 2, 2) ndarray
            Their covariances, px^2.

        Returns
        -------
        CornerMeasurement
        """
        narrow = self._narrow(np.asarray(cov)[None])[0]
        return self._refine(image, uv, cov, narrow, ~narrow)

    def _narrow(self, cov) -> np.ndarray:
        """``(C, M)`` True where the prediction's widest standard deviation <= ``wide_sigma``."""
        limit = self.config.wide_sigma
        if limit is None:
            limit = self.config.corners.max_half_window / self.config.corners.window_scale
        with np.errstate(invalid="ignore"):
            return largest_eigenvalue_2x2(cov) <= limit**2

    def _refine(self, image, uv, cov, narrow, wide) -> CornerMeasurement:
        """Corners of the narrow predictions, then of the wide ones (see ``wide_sigma``)."""
        corners = self.config.corners
        first = refine_markers(image, uv, cov, config=corners, requested=narrow)
        if not wide.any():
            return first
        second = refine_markers(image, uv, cov, config=corners, requested=wide)
        found, reason = second.found.copy(), second.reason.copy()
        if first.found.any() and found.any():
            gap = np.linalg.norm(second.uv[found][:, None] - first.uv[first.found][None],
                                 axis=-1)
            taken = np.flatnonzero(found)[(gap < corners.min_separation).any(axis=1)]
            found[taken], reason[taken] = False, CornerReason.AMBIGUOUS
        use = wide[:, None]
        return CornerMeasurement(
            uv=np.where(found[:, None], second.uv, first.uv),
            cov=np.where(found[:, None, None], second.cov, first.cov),
            found=first.found | found, reason=np.where(wide, reason, first.reason),
            distance=np.where(use[:, 0] & found, second.distance, first.distance))

    def snap(self, context, camera: int, uv):
        """Move a click in camera ``camera`` (index) of ``context``'s frame onto the nearest
        Harris feature within ``snap_radius`` px.

        Returns
        -------
        uv : (2,) ndarray
            The feature, or the click itself when none is near.
        snapped : bool
        """
        image = self.frame_image(context.sequence, camera, context.frame)
        m = refine_click(image, np.asarray(uv, float), self.config.snap_radius,
                         config=self.config.corners)
        if bool(m.found):
            return np.asarray(m.uv, float), True
        return np.asarray(uv, float), False
