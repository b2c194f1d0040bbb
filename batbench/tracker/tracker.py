"""The stepwise Tracker: SR-UKF over the articulated model, its state kept in a track Dataset.

One object, one flight. Its state is its Dataset (``tracker.ds``), filled frame by frame; the
stepwise API (``initialize``, ``predict``, ``measure``, ``correct``, ``update``, ``step``, ``run``,
``rewind``, ``smooth``, ``save``) is DESIGN.md's. In marker mode ``measure()`` takes the frame's
2D observations (imported from DLTdv, clicked, or simulated); the image mode adds optical flow
and corner refinement on top of the same object.

This module holds the filter cycle, the run loop and its re-initialisation policy; the parts
it assembles live beside it: ``observations`` (input arrays), ``dynamics.filter_dynamics``
(motion model), ``measurement`` (h(x), gating, noise), ``posterior`` (what a frame records),
``corrections`` and ``edits`` (a user's corrections with undo, clicks), ``calls`` (stepwise
order, BLAS threads), ``record`` (storage), ``context`` (the evidence protocol).
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import replace

import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from batbench import schema
from batbench.errors import InputError
from batbench.filtering import (
    Gaussian,
    LinearTransition,
    PredictionRecord,
    ScaledUnscentedTransform,
    iterated_update,
    predict_with_record,
    smooth_step,
    update,
)
from batbench.filtering import predict as ukf_predict
from batbench.model import load as load_model
from batbench.schema import Source
from batbench.tracker import validate
from batbench.tracker.calls import TrackerStateError, blas_controller, on_blas_threads
from batbench.tracker.config import PosePrior, ProcessNoise, TrackerConfig
from batbench.tracker.context import frame_context
from batbench.tracker.corrections import Corrections
from batbench.tracker.dynamics import PoseConstraint, StateLayout, filter_dynamics, forget_rates
from batbench.tracker.edits import UserEdits
from batbench.tracker.initialize import InitializationError, fit_initial_pose
from batbench.tracker.measurement import (
    MarkerEvidence,
    MeasurementFunction,
    chi2_quantile,
    evidence_for_mode,
    gate_outliers,
    marker_moments,
    measurement_noise,
    skin_jacobian,
)
from batbench.tracker.observations import align_observations, clicks_as_arrays, first_good_frame
from batbench.tracker.posterior import write_posterior
from batbench.tracker.record import FrameStore, VariableSpec
from batbench.visibility import marker_visibility

__all__ = ["Tracker", "TrackerStateError", "MarkerEvidence"]


#: 2D points that are data (a points file, a simulation), as opposed to a user's clicks: the
#: noise estimated from the recording applies to them
_DATA_SOURCES = (Source.IMPORTED, Source.SIMULATED)


class Tracker(UserEdits):
    """Track an articulated animal through a multi-camera sequence.

    Parameters
    ----------
    sequence : Sequence, optional
        From :func:`batbench.io.open_sequence`: calibration, frame rate, observations, frames.
    model : str or ArticulatedModel
        Model name or object (default ``"bat52"``).
    config : TrackerConfig, optional
    rig : CameraRig, optional
        Instead of ``sequence`` (with ``observations`` and ``fps``).
    observations : xarray.Dataset, optional
        Observations Dataset (``uv``, ``sigma``, ``source`` over frame, camera, marker);
        markers may be any subset of the model's, cameras must match the rig.
    fps : float, optional
    evidence : MarkerEvidence or ImageEvidence, optional
        Where measurements come from; default :class:`MarkerEvidence` (``mode="markers"``).
    mode : {"markers", "images"}, optional
        Shortcut for ``evidence``: ``"images"`` is ``ImageEvidence()`` (optical flow and
        corners on the sequence's frames), ``"markers"`` the default.

    Examples
    --------
    Marker mode on the bundled sample's ``observations.nc``, ten frames:

    >>> from batbench.demo import SAMPLE
    >>> from batbench.io import open_sequence
    >>> tracker = Tracker(open_sequence(SAMPLE))
    >>> fit = tracker.initialize(frame=0)
    >>> _ = tracker.run(stop=10, progress=False)        # returns the track Dataset
    >>> track = tracker.smooth()
    >>> int(track.q.notnull().all("dof").sum())
    10
    >>> elbow = track.joint_angle.sel(angle="left_elbow_flexion")      # degrees
    >>> bool(abs(elbow - tracker.sequence.truth.joint_angle.sel(
    ...     angle="left_elbow_flexion", frame=track.frame)).max() < 5)
    True
    """

    def __init__(self, sequence=None, model="bat52", config: TrackerConfig | None = None, *,
                 rig=None, observations=None, fps=None, title=None, evidence=None, mode=None,
                 animal=None, personalise=False):
        self.model = load_model(model) if isinstance(model, str) else model
        self.config = config or TrackerConfig()
        self.sequence = sequence
        if sequence is not None:
            rig = sequence.rig if rig is None else rig
            observations = sequence.observations if observations is None else observations
            fps = sequence.fps if fps is None else fps
            title = title or f"batbench track of {getattr(sequence, 'name', 'a sequence')}"
        if rig is None or fps is None:
            raise InputError("Tracker needs a sequence, or a rig and fps (and observations)")
        if personalise not in (False, True, "auto"):
            raise InputError(f"personalise must be False, True or 'auto', got {personalise!r}")
        self.messages: list[str] = []
        self.personalisation = None
        self._skin_var = None        # (n_marker,) m²: 3D noise shared by a marker's cameras
        self.rig, self.fps = rig, validate.check_fps(fps)
        self.dt = 1.0 / self.fps
        self._use_animal(animal)
        self.layout = StateLayout(self.model.n_q,
                                  order=2 if self.config.dynamics == "constant_acceleration" else 1,
                                  has_scale=self.config.estimate_scale)
        self.scheme = ScaledUnscentedTransform(self.config.sigma_alpha, self.config.sigma_beta,
                                               self.config.sigma_kappa)
        if self.config.pose_prior is None:
            self.config = replace(self.config, pose_prior=PosePrior.for_model(self.model.name))
        if self.config.process_noise is None:
            self.config = replace(self.config,
                                  process_noise=ProcessNoise.for_model(self.model.name))
        self._blas_depth = 0
        with self._blas_limits():
            self._set_dynamics()
        aligned = align_observations(observations, self.model, self.rig, self.config,
                                     n_frames=getattr(sequence, "n_frames", None))
        self._obs, self._available, self._click_obs = aligned
        if personalise and animal is None:
            # its least squares and normal equations are as small as the filter's: one BLAS
            # thread, like tracking (unlimited, a batch's workers would also fight over cores)
            with self._blas_limits():
                self._personalise(required=personalise is True)
        self._h = MeasurementFunction(self.model, self.rig, self.layout,
                                      limits=self.model.limits if self.config.enforce_limits
                                      else None)
        limits = self.model.limits if self.config.enforce_limits else None
        self._constraint = PoseConstraint(
            self.layout, lower=None if limits is None else limits[:, 0],
            upper=None if limits is None else limits[:, 1])
        self._title = title or "batbench track"
        self.evidence = evidence if evidence is not None else evidence_for_mode(mode)
        self._begin(Corrections())
        self._noise_follows = False
        if self.config.noise_from_data and (personalise or animal is not None):
            # learning the animal from the recording (or given it): learn the noise as well,
            # its level over the flight, then how it changes (calibrated without following)
            self.calibrate_noise()
            self._noise_follows = self.config.noise_level_frames > 0

    #: what a tracker is made of besides its frames and its track (set in ``__init__``): the
    #: animal, the cameras, the dynamics, the noise and the evidence. :meth:`_sharing` gives
    #: them to a tracker of other frames (``tests/test_tracker.py`` checks that the list and
    #: ``__init__`` agree)
    _PARTS = ("model", "config", "sequence", "personalisation", "_skin_var", "rig", "fps", "dt",
              "layout", "scheme", "_joint_prior", "_F", "_chol_q", "_initial_rate_std",
              "_available", "_h", "_constraint", "_title", "evidence", "_noise_follows")

    def _begin(self, corrections):
        """Start the track empty (stage "new") with ``corrections``: every field of the
        track's state is set here, for :meth:`__init__` and :meth:`_sharing` alike."""
        self._allocate()
        self._corrections = corrections
        # the posteriors live in the store (state_mean, chol_cov): frames _init_index.._index;
        # of the priors only the latest two are kept (the frame being processed, and the
        # current one for a correction), others are made again from their posterior
        self._priors: dict[int, Gaussian] = {}
        self._index = None          # frame index of the latest posterior
        self._init_index = None
        self._restarts: list[int] = []     # frame positions re-initialised after divergence
        self._restart_attempts: list[int] = []
        self._stage = "new"
        self._pending = None        # measurements of the frame being processed
        self._skin_cache = None     # (prior, J): the skin noise's Jacobian at that prediction
        # the initialisation: its fit, its clicks after corrections, the clicks as given
        # (undo), and whether they were a user's clicks (not the data's own points)
        self._last_fit = self._init_clicks = self._given_clicks = None
        self._init_clicked = False
        self.smoothed: xr.Dataset | None = None

    @classmethod
    def _sharing(cls, other, observations, corrections) -> Tracker:
        """A new tracker of other frames made of ``other``'s parts (``_PARTS``, shared, not
        copied), its track empty.

        Parameters
        ----------
        other : Tracker
        observations : tuple
            ``(frames (F,), uv (F, C, M, 2), sigma (F, C, M), source (F, C, M))`` in model
            marker order, as ``Tracker._obs`` (aligned already: taken as they are).
        corrections : Corrections
            Of these frames (positions in ``observations``).
        """
        new = cls.__new__(cls)
        for name in cls._PARTS:
            setattr(new, name, getattr(other, name))
        new.messages, new._blas_depth = [], 0
        new._obs, new._click_obs = observations, None
        new._begin(corrections)
        return new

    def _use_animal(self, animal):
        """The animal filmed: a Personalisation, a personalised model or an animal TOML."""
        if animal is None:
            return
        from batbench.tracker.personalise import Personalisation

        if isinstance(animal, Personalisation):
            self.personalisation, self.model = animal, animal.model
            self._skin_var = animal.marker_sigma_3d ** 2
        elif hasattr(animal, "marker_positions"):
            self.model = animal
        else:
            from batbench.io.animal import read_animal

            self.model = read_animal(animal, self.model)
            self.messages.append(f"bone lengths and marker offsets from {animal}")

    @functools.cached_property
    def _animal_var(self):
        """Variances the personalised animal's uncertainty adds: angles ``(n_angle,)`` deg²
        (body roll, pitch, yaw from the rotation vector's, then the joints) and markers
        ``(n_marker, 3)`` m² (each offset's variance, spread evenly over the world axes)."""
        p = self.personalisation
        pose = np.degrees(p.pose_std) ** 2
        angles = np.concatenate([pose[3:6], pose[6:]])
        offsets = np.nan_to_num(p.offsets_std) ** 2
        return angles, np.broadcast_to(offsets.mean(-1, keepdims=True), offsets.shape)

    def _personalise(self, *, required):
        """Estimate the animal's bones and markers from the observations (see personalise)."""
        from batbench.tracker.personalise import PersonalisationError, personalise

        _, uv, sigma, source = self._obs
        try:
            p = personalise(self.model, self.rig, uv, sigma, available=self._available,
                            joint_prior_mean=self._joint_prior[0],
                            joint_prior_std=self._joint_prior[1],
                            min_markers=min(6, int(self._available.sum())))
        except PersonalisationError as exc:
            if required:
                raise
            self.messages.append(f"not personalised: {exc}")
            return
        self.personalisation, self.model = p, p.model
        self._skin_var = p.marker_sigma_3d ** 2
        self.messages.append(
            f"personalised on {p.frames.size} frames: bone lengths of "
            f"{', '.join(p.determined) or 'no bone'} determined by the recording (the others "
            f"stay near the model's); residual {p.rms_whitened:.2f} sigma")
        self.messages += list(p.messages)
        if self.config.noise_from_data:
            # imported observations take their camera's estimated noise (clicks keep theirs)
            cam = np.where(np.isfinite(p.camera_sigma_px), p.camera_sigma_px, np.nan)
            imported = np.isin(source, _DATA_SOURCES)
            sigma[imported] = np.broadcast_to(cam[None, :, None], sigma.shape)[imported]
            self.messages.append("2D noise per camera from the recording: " + ", ".join(
                f"{n} {s:.2f} px" for n, s in zip(self.rig.names, cam, strict=True)))

    # ------------------------------------------------------------------ set-up
    def _set_dynamics(self):
        """Transition (eq. 7, mean-reverting where the pose prior says) and process noise
        (:func:`~batbench.tracker.dynamics.filter_dynamics`)."""
        self._F, self._chol_q, self._joint_prior, self._initial_rate_std = filter_dynamics(
            self.model, self.layout, self.config, self.dt)

    def _allocate(self):
        frames = self._obs[0]
        F, C, M = frames.size, len(self.rig), self.model.n_marker
        n_x, n_q, n_a = self.layout.n_state, self.model.n_q, len(self.model.angle_names)
        layout = schema.track_frame_layout({
            schema.DOF: n_q, schema.STATE: n_x, schema.STATE_COL: n_x, schema.ANGLE: n_a,
            schema.CAMERA: C, schema.MARKER: M, schema.XYZ_AXIS: 3, schema.UV_AXIS: 2,
            schema.UV_AXIS_COL: 2})
        # frames are stored as they are tracked, in chunks (see tracker.record): a long flight
        # costs memory for the frames tracked, and chol_cov is kept as its lower triangle
        self._arrays = FrameStore(F, {k: VariableSpec(shape, dtype, k == "chol_cov")
                                      for k, (shape, dtype) in layout.items()})
        coords = schema.coordinates(frames, self.fps, self.rig.names, self.model.marker_names)
        coords[schema.DOF] = np.asarray(self.model.dof_names, dtype=str)
        coords[schema.ANGLE] = np.asarray(self.model.angle_names, dtype=str)
        coords[schema.XYZ_AXIS] = np.array(["x", "y", "z"], dtype=str)
        names = np.asarray(self.layout.names(self.model.dof_names), dtype=str)
        coords[schema.STATE] = names
        coords[schema.STATE_COL] = names
        coords[schema.UV_AXIS_COL] = np.array(["u", "v"], dtype=str)
        attrs = schema.global_attrs(title=self._title, model=self.model.name, fps=self.fps,
                                    config=self.config.to_toml(), smoothed=0,
                                    mode=getattr(self.evidence, "name", "markers"),
                                    evidence_config=getattr(self.evidence, "to_toml", str)(),
                                    state_layout=f"order={self.layout.order} "
                                                 f"scale={int(self.layout.has_scale)} "
                                                 "entries=pose,scale,rates")
        self._ds = schema.annotate(xr.Dataset(self._store_variables(self._arrays),
                                              coords=coords, attrs=attrs))
        self._write_animal(self._ds)

    @staticmethod
    def _store_variables(store) -> dict:
        """The store's variables as Dataset variables that read it when read."""
        return {k: store.variable(k, schema.VARIABLES[k][0]) for k in store}

    def _write_animal(self, ds):
        """The animal's bone lengths and marker offsets (NaN std: the model's, not estimated)."""
        p, m = self.personalisation, self.model
        ds.coords[schema.SEGMENT] = np.asarray(m.segment_names, dtype=str)
        n_seg, M = len(m.segment_names), m.n_marker
        ds["segment_length"] = (schema.SEGMENT, np.array(m.default_lengths, dtype=float))
        ds["segment_length_std"] = (schema.SEGMENT, np.full(n_seg, np.nan) if p is None
                                    else p.lengths_std)
        ds["marker_offset"] = ((schema.MARKER, schema.XYZ_AXIS), m.offsets * m.scale)
        ds["marker_offset_std"] = ((schema.MARKER, schema.XYZ_AXIS),
                                   np.full((M, 3), np.nan) if p is None else p.offsets_std)
        if p is not None:
            ds["camera_sigma"] = (schema.CAMERA, p.camera_sigma_px)
        ds.attrs["personalised"] = int(p is not None)
        ds.attrs["marker_segments"] = " ".join(m.marker_segments)
        schema.annotate(ds)

    @property
    def ds(self) -> xr.Dataset:
        """The track Dataset (DESIGN.md contract), filled as tracking goes on."""
        self._corrections.write(self._ds, self._obs[0], self.rig.names,
                                self.model.marker_names)
        return self._ds

    def frame_values(self, name: str, frame) -> np.ndarray:
        """One frame of a per-frame track variable as a new array, without building a Dataset.

        Parameters
        ----------
        name : str
            A variable of :attr:`ds` with a leading ``frame`` axis, e.g. ``"predicted_uv"``.
        frame : int
            Frame number.

        Returns
        -------
        ndarray
            The frame's value, e.g. ``(n_camera, n_marker, 2)`` px for ``predicted_uv`` (NaN or
            0 for a frame not tracked), equal to ``ds[name].sel(frame=frame).values``.
        """
        if name not in self._arrays:
            raise InputError(f"{name!r} is not a per-frame track variable; they are "
                             f"{', '.join(self._arrays)}")
        return self._arrays.read(name, self._frame_index(frame))

    @property
    def frame(self) -> int | None:
        """Frame number of the latest posterior (None before initialisation)."""
        return None if self._index is None else int(self._obs[0][self._index])

    @property
    def data_points(self) -> np.ndarray:
        """``(n_frame,)`` int: the 2D points the data has in each frame (all cameras)."""
        return np.isfinite(self._obs[1]).all(-1).sum((1, 2))

    @property
    def n_frames(self) -> int:
        return int(self._obs[0].size)

    def _frame_index(self, frame) -> int:
        hits = np.flatnonzero(self._obs[0] == frame)
        if hits.size == 0:
            raise InputError(f"frame {frame} is not in this sequence (frames "
                             f"{self._obs[0][0]}..{self._obs[0][-1]})")
        return int(hits[0])

    def _has_posterior(self, i) -> bool:
        return self._index is not None and self._init_index <= i <= self._index

    def _posterior(self, i) -> Gaussian:
        """The filtered posterior of frame position ``i`` (a tracked frame), from the store."""
        if not self._has_posterior(i):
            raise TrackerStateError(f"frame {int(self._obs[0][i])} has not been tracked")
        return Gaussian(self._arrays["state_mean"][i], self._arrays["chol_cov"][i])

    def _prior(self, i) -> Gaussian:
        """The prediction of frame position ``i`` from the posterior before it (remade when it
        is not among the latest kept: the same computation on the same posterior)."""
        prior = self._priors.get(i)
        if prior is None:
            prior = self._priors[i] = ukf_predict(self._posterior(i - 1), self._F, self._chol_q,
                                                  scheme=self.scheme)
        return prior

    # ------------------------------------------------------------------ initialisation
    @on_blas_threads
    def initialize(self, frame=None, clicks=None, *, sigma=None, q_guess=None):
        """Fit the model to clicks at a frame and set the initial state (paper §3.2).

        Parameters
        ----------
        frame : int, optional
            Frame to start at. Default: the clicks' frame, or the first frame where at least
            ``config.min_markers_init`` markers are seen by two or more cameras.
        clicks : xarray.Dataset or (n_camera, n_marker, 2) array_like, optional
            Clicked markers (OpenCV pixels, NaN = none): a Dataset with ``uv(camera, marker,
            uv_axis)`` (or the observations layout with a frame axis), or an array in model
            marker order. Default: the observations' ``click_uv``, else that frame's observations.
        sigma : (n_camera, n_marker) array_like or float, optional
            Click standard deviations, px (default ``config.click_sigma_px``).
        q_guess : (n_q,) array_like, optional
            Starting pose of the fit.

        Returns
        -------
        InitialFit
        """
        return self._initialize(frame, clicks, sigma, q_guess)

    def _initialize(self, frame, clicks, sigma, q_guess):
        uv, sig, index = self._resolve_clicks(frame, clicks, sigma)
        # clicks that leave a joint undetermined are an error naming what to click; a start on
        # imported points leaves such joints to the prior (later frames see them) and says so.
        # A re-fit with the stored clicks (a correction at the initial frame) keeps the rule.
        again = clicks is not None and self._init_clicks is not None and \
            clicks is self._init_clicks[1]
        clicked = self._init_clicked if again else clicks is not None or (
            self._click_obs is not None and (frame is None or frame == self._click_obs[0]))
        self._init_clicked = clicked
        if clicks is None or not again:
            self._given_clicks = (index, uv.copy(), sig.copy())   # before corrections: undo()
        self._corrections.apply(index, uv, sig)       # corrections made at the initial frame
        fit = self._fit_pose(uv, sig, q_guess=q_guess,
                             allow_unobserved=self.config.allow_unobserved or not clicked)
        for d in fit.dropped:
            self.messages.append(f"frame {int(self._obs[0][index])}: dropped the view of {d}")
        self._last_fit, self._init_clicks = fit, (index, uv, sig)
        posterior = self._state_from_fit(fit)
        # everything goes, frames before the start too (a track_before_start() filled them)
        self._clear_after(-1)
        self._index = self._init_index = index
        self._restarts, self._restart_attempts = [], []
        a = self._arrays
        a["observed_uv"][index] = uv
        a["observed_sigma"][index] = np.where(np.isfinite(uv[..., 0]), sig, np.nan)
        a["observed_source"][index] = np.where(np.isfinite(uv[..., 0]), Source.USER,
                                               Source.NONE)
        a["visible"][index] = marker_visibility(self.model, fit.q, self.rig, scale=fit.scale)
        self._write_posterior(index, posterior, uv)
        self._stage = "updated"
        return fit

    def _fit_pose(self, uv, sig, *, allow_unobserved, q_guess=None):
        """The initial fit (eq. 2-6) of one frame's points with this tracker's model and prior;
        epipolar-inconsistent views dropped, markers the recording lacks left to the prior."""
        return fit_initial_pose(self.model, self.rig, uv, sig,
                                estimate_scale=self.config.estimate_scale,
                                joint_prior_mean=self._joint_prior[0],
                                joint_prior_std=self._joint_prior[1], q_guess=q_guess,
                                allow_unobserved=allow_unobserved, available=self._available,
                                inconsistent="drop")

    def _state_from_fit(self, fit) -> Gaussian:
        """Filter state of a pose fit: its covariance (eq. 6), rates at their prior spread."""
        n_q, lay = self.model.n_q, self.layout
        cov = np.zeros((lay.n_state, lay.n_state))
        cov[:n_q, :n_q] = fit.cov[:n_q, :n_q]
        quat = self.model.quaternion_slice
        u = fit.q[quat]
        cov[quat, quat] += self._constraint.radial_std ** 2 * np.outer(u, u)
        v_std = self._initial_rate_std
        cov[lay.velocity, lay.velocity] = np.diag(v_std**2)
        if lay.order == 2:
            a_std = 10 * v_std / np.sqrt(self.dt)
            cov[lay.acceleration, lay.acceleration] = np.diag(a_std**2)
        mean = np.zeros(lay.n_state)
        mean[:n_q] = fit.q
        if lay.has_scale:
            si = lay.scale_index
            mean[si] = fit.scale
            cov[:n_q, si] = cov[si, :n_q] = fit.cov[:n_q, n_q]
            cov[si, si] = fit.cov[n_q, n_q]
        return Gaussian.from_covariance(mean, cov)

    def _restart(self, i) -> bool:
        """Re-initialise at frame position ``i`` from its observations after a divergence.

        The pose is re-fitted to the frame's own 2D points (from their triangulation, not from
        the diverged estimate), and the filter restarts there with the fit's covariance; the
        smoother treats the frames before and after as separate pieces. Returns False when the
        frame cannot be fitted (too few markers), and the filter goes on as it was.
        """
        _, obs_uv, obs_sigma, _ = self._obs
        uv = obs_uv[i].copy()
        sig = np.where(np.isfinite(obs_sigma[i]), obs_sigma[i], self.config.marker_sigma_px)
        self._corrections.apply(i, uv, sig)
        try:
            fit = self._fit_pose(uv, sig, allow_unobserved=True)
        except InitializationError:
            return False
        # restart only when the frame's own fit explains it far better than the filter does;
        # otherwise the filter has not lost the animal (the noise is off) and keeps its memory
        used = np.isfinite(uv).all(-1) & np.isfinite(self._arrays["reprojection_error"][i])
        if not used.any():
            return False
        filtered_rms = np.sqrt(np.mean(
            (self._arrays["reprojection_error"][i][used] / sig[used]) ** 2) / 2)
        if not fit.rms_whitened < 0.5 * filtered_rms:
            return False
        post = self._state_from_fit(fit)
        self._restarts.append(i)
        self._arrays["restarted"][i] = 1
        self._write_posterior(i, post, uv)
        self.messages.append(f"frame {int(self._obs[0][i])}: re-initialised from its "
                             f"observations after {self.config.restart_after} diverged frames")
        return True

    def _resolve_clicks(self, frame, clicks, sigma):
        C, M = len(self.rig), self.model.n_marker
        frames, obs_uv, obs_sigma, _ = self._obs
        if sigma is not None:
            sigma = validate.check_sigma(sigma, "initialize(sigma=...)", (C, M), allow_nan=True)
        if clicks is None:
            if self._click_obs is not None and (frame is None or frame == self._click_obs[0]):
                cf, uv, sig = self._click_obs
                return uv.copy(), sig.copy() if sigma is None else sigma, self._frame_index(cf)
            index = self._first_good_frame() if frame is None else self._frame_index(frame)
            uv = obs_uv[index].copy()
            sig = np.where(np.isfinite(obs_sigma[index]), obs_sigma[index],
                           self.config.click_sigma_px) if sigma is None else sigma
            return uv, sig, index
        uv, sig, frame = clicks_as_arrays(clicks, frame, self.model, self.rig,
                                          self.config.click_sigma_px)
        if sigma is not None:
            sig = np.broadcast_to(np.asarray(sigma, float), (C, M)).copy()
        index = self._frame_index(0 if frame is None and frames[0] == 0 else
                                  (frames[0] if frame is None else frame))
        return uv, sig, index

    def _first_good_frame(self) -> int:
        """The earliest frame observed nearly as well as the best one
        (:func:`~batbench.tracker.observations.first_good_frame`); says so in ``messages``."""
        index, count, best = first_good_frame(self._obs[1], self.config.min_markers_init)
        self.messages.append(f"starting at frame {int(self._obs[0][index])}: {count} "
                             f"markers seen in two or more cameras (the best frame has {best})")
        return index

    # ------------------------------------------------------------------ the filter steps
    def _require(self, *stages):
        if self._stage not in stages:
            order = "initialize() -> predict() -> measure() -> update()"
            raise TrackerStateError(f"this call needs the tracker to be {' or '.join(stages)}; "
                                    f"it is {self._stage} (order: {order})")

    @on_blas_threads
    def predict(self):
        """SR-UKF time update to the next frame; predicted markers and their covariance.

        Returns
        -------
        Gaussian
            The predicted state of the next frame.
        """
        self._require("updated")
        if self._index + 1 >= self.n_frames:
            raise TrackerStateError(f"frame {self.frame} is the last of the sequence")
        i = self._index + 1
        post = self._posterior(self._index)
        # the smoother's record (gain, backward factor) is made when smooth() needs it
        prior = ukf_predict(post, self._F, self._chol_q, scheme=self.scheme)
        for k in [k for k in self._priors if k < i - 1]:
            del self._priors[k]
        self._priors[i] = prior
        uv_mean, uv_cov = self._predicted_markers(prior)
        self._arrays["predicted_uv"][i] = uv_mean
        self._arrays["predicted_uv_cov"][i] = uv_cov
        q = prior.mean[self.layout.q]
        vis = marker_visibility(self.model, q, self.rig, scale=self.layout.scale_of(prior.mean),
                                check_occlusion=self.config.occlusion == "drop")
        self._arrays["visible"][i] = vis
        self._pending = None
        self._stage = "predicted"
        return prior

    def _skin_jacobian(self, i):
        """``J s`` per camera and marker ``(C, M, 2, 3)`` px at the prediction of frame
        position ``i``: how the marker's 3D skin noise (std ``s``) shows in each camera; None
        without skin noise. Computed once per prediction."""
        if self._skin_var is None or not np.any(self._skin_var > 0):
            return None
        cached = self._skin_cache
        prior = self._prior(i)
        if cached is not None and cached[0] is prior:
            return cached[1]
        J = skin_jacobian(self.model, self.rig, self.layout, prior.mean, self._skin_var)
        self._skin_cache = (prior, J)
        return J

    def _predicted_markers(self, prior):
        """Unscented mean ``(C, M, 2)`` and covariance ``(C, M, 2, 2)`` of the markers (px)."""
        return marker_moments(self.scheme, prior, self._h, self.layout.n_measured)

    @on_blas_threads
    def measure(self):
        """Collect the measurements of the predicted frame (marker mode: its observations).

        Markers predicted hidden (mesh rays, image bounds) are not measured; measurements far
        from their prediction (``config.outlier_gate``) are rejected and counted; user
        corrections of the frame replace observations and are never gated.

        Returns
        -------
        (n_camera, n_marker, 2) ndarray
            The measurements to be used (NaN = none), OpenCV pixels.
        """
        self._require("predicted", "measured")
        i = self._index + 1
        uv, sigma, source = self.evidence.measure(frame_context(self, i))
        uv, sigma, source = uv.copy(), np.fmax(sigma, self.config.marker_sigma_px), source.copy()
        scale = self._arrays["noise_scale"][i] = self._noise_scale(i)
        sigma = sigma * scale            # the data's points; corrections come with their own
        visible = self._arrays["visible"][i].astype(bool)
        if self.config.occlusion == "drop":
            uv[~visible] = np.nan
        self._arrays["n_rejected"][i] = gate_outliers(
            uv, sigma, self._arrays["predicted_uv"][i], self._arrays["predicted_uv_cov"][i],
            self._skin_jacobian(i), self.config.outlier_gate)
        self._corrections.apply(i, uv, sigma, source)
        present = np.isfinite(uv).all(-1)
        source = np.where(present, source, Source.NONE).astype(np.int8)
        self._pending = (uv, np.where(present, sigma, np.nan), source)
        self._stage = "measured"
        return uv

    def _noise_scale(self, i) -> float:
        """The factor on the data's 2D sigmas at frame position ``i`` (see
        ``TrackerConfig.noise_level_frames``): from the previous frame's factor and NIS."""
        a = self._arrays
        if not self._noise_follows or i - 1 < self._init_index:
            return 1.0
        before = a["noise_scale"][i - 1]
        level = 1.0 if not np.isfinite(before) else float(before) ** 2
        n, nis = a["n_measurements"][i - 1], a["nis"][i - 1]
        if n > 0 and np.isfinite(nis) and nis > 0:
            step = np.clip(np.log(nis / n), -1.0, 1.0) / self.config.noise_level_frames
            level = float(np.clip(level * np.exp(step), 1.0, 100.0))
        return float(np.sqrt(level))

    @on_blas_threads
    def update(self):
        """SR-UKF measurement update with the quaternion projection; writes the frame.

        Returns
        -------
        UpdateResult
        """
        self._require("measured")
        i = self._index + 1
        uv, sigma, source = self._pending
        prior = self._prior(i)
        z = uv.reshape(-1)
        noise = measurement_noise(sigma, self._skin_jacobian(i))
        joint_std = np.sqrt(np.sum(prior.chol_cov[self.model.joint_slice] ** 2, axis=1))
        wide = self.config.iterate_above_deg > 0 and \
            np.degrees(joint_std.max()) > self.config.iterate_above_deg
        if wide:
            # a wide prior: one unscented step would linearise over its whole spread
            result = iterated_update(prior, z, self._h, noise, scheme=self.scheme,
                                     mask=np.isfinite(z), constraint=self._constraint,
                                     max_iterations=self.config.max_iterations,
                                     n_measured_states=self.layout.n_measured)
            self._arrays["update_iterations"][i] = result.iterations
        else:
            result = update(prior, z, self._h, noise, scheme=self.scheme, mask=np.isfinite(z),
                            constraint=None, n_measured_states=self.layout.n_measured)
            self._arrays["update_iterations"][i] = 0
        self._arrays["n_limited"][i] = self._constraint.clip_count(result.posterior)
        post = self._constraint(result.posterior)
        if result.n_observed == 0 and self._arrays["n_measurements"][i - 1] > 0:
            # the first frame of a gap without data: see dynamics.forget_rates
            post = forget_rates(post, self.layout, self._initial_rate_std)
        self._index = i
        a = self._arrays
        a["observed_uv"][i], a["observed_sigma"][i], a["observed_source"][i] = uv, sigma, source
        n = result.n_observed
        a["n_measurements"][i] = n
        a["nis"][i] = result.nis if n else np.nan
        a["log_likelihood"][i] = result.log_likelihood if n else np.nan
        rejected = int(a["n_rejected"][i])
        if n and result.nis > chi2_quantile(self.config.divergence_probability, n):
            a["diverged"][i] = 1
            self.messages.append(f"frame {self.frame}: innovation failed the gate "
                                 f"(NIS {result.nis:.0f} for {n} measurements)")
        elif rejected >= 4 and 2 * rejected > rejected + n // 2:
            # most points far from the prediction: the filter has lost the animal, even though
            # the few points it kept agree with it
            a["diverged"][i] = 1
            self.messages.append(f"frame {self.frame}: the outlier gate rejected {rejected} of "
                                 f"{rejected + n // 2} points")
        else:
            a["diverged"][i] = 0
        self._write_posterior(i, post, uv)
        self._stage = "updated"
        k = self.config.restart_after
        if k and i - k >= self._init_index and a["diverged"][i - k + 1:i + 1].all() and \
                not any(r > i - k for r in self._restarts + self._restart_attempts):
            if not self._restart(i):
                self._restart_attempts.append(i)
        return result

    @on_blas_threads
    def step(self):
        """predict + measure + update of one frame."""
        self.predict()
        self.measure()
        return self.update()

    def _finish_cycle(self) -> bool:
        """Before running on: initialise a new tracker, or finish a half-done cycle (measure
        and update after ``predict()``, update after ``measure()``); True if that tracked a
        frame."""
        if self._stage == "new":
            self.initialize()
        if self._stage not in ("predicted", "measured"):
            return False
        if self._stage == "predicted":
            self.measure()
        self.update()
        return True

    def run(self, stop=None, *, progress=True, before_start=None):
        """Track frame after frame until ``stop`` (a frame number, exclusive; default: the end).

        From the initial frame, the frames before it are tracked first
        (:meth:`track_before_start`; ``before_start``, default
        ``config.track_before_start``), so the track begins at the first frame with data.
        Frames flagged as diverged are reported at the end (and in ``tracker.messages``).
        """
        self._finish_cycle()
        if self.config.track_before_start if before_start is None else before_start:
            self.track_before_start(progress=progress)
        last = self.n_frames if stop is None else self._frame_index(stop)
        n_before = len(self.messages)
        with self._blas_limits():
            for _ in tqdm(range(self._index + 1, last), disable=not progress, desc="tracking",
                          unit="frame"):
                self.step()
        new = self.messages[n_before:]
        if new and progress:
            tqdm.write(f"{len(new)} frame(s) failed the innovation gate: "
                       + "; ".join(new[:5]) + (" ..." if len(new) > 5 else ""))
        return self.ds

    def _first_data_frame(self) -> int:
        """Position of the first frame with any 2D point (0 when there is none)."""
        seen = self.data_points > 0
        return int(np.argmax(seen)) if seen.any() else 0

    def _time_reversed(self, g: Gaussian) -> Gaussian:
        """The same state with time running the other way: rates negated (a second
        derivative keeps its sign)."""
        flip = np.ones(self.layout.n_state)
        flip[self.layout.velocity] = -1.0
        return Gaussian(g.mean * flip, g.chol_cov * np.outer(flip, flip))   # D L D

    def track_before_start(self, *, progress=True) -> bool:
        """Track the frames before the initial frame: backward from it, then all forward.

        The start is the earliest well-observed frame, not the first with data: the animal
        may enter the view, or a lab's first frames be sparse. A time-reversed pass (the same
        filter on the frames in reverse order, rates negated: the motion model is the same
        either way in time) carries the start's posterior back to the first frame with data.
        The tracker then starts there with that estimate and tracks the whole flight forward,
        so the track is one forward filter, which :meth:`smooth` smooths as any other. The
        estimate's covariance is widened by the start's own (one frame's fit), so that the
        frames before the start, which the forward pass sees again, do not count twice at
        full weight. Corrections of those frames are used by both passes.

        Marker mode only, and only from a start on the data's own points, right after
        :meth:`initialize` (a start on clicks keeps its frame as the first: the clicks are
        that frame's data). A later :meth:`initialize` (a correction or undo at the first
        frame re-fits the start) clears the frames before the start again; ``run()`` redoes
        this pass.

        Returns
        -------
        bool
            True when frames before the start were tracked (the initial frame moved).
        """
        i0, first = self._init_index, self._first_data_frame()
        if self._stage != "updated" or self._index != i0 or first >= i0 or \
                self._init_clicked or not isinstance(self.evidence, MarkerEvidence):
            return False
        _, uv, sig, src = self._obs
        back = slice(i0, first - 1 if first else None, -1)
        # the same model, dynamics and noise on the frames in reverse order, a store of its own
        rev = Tracker._sharing(self, (np.arange(i0 - first + 1), uv[back], sig[back], src[back]),
                               self._corrections.time_reversed(i0, first))
        start = self._posterior(i0)
        rev._index = rev._init_index = 0
        rev._write_posterior(0, self._time_reversed(start), self._arrays["observed_uv"][i0])
        rev._stage = "updated"
        rev.run(progress=False, before_start=False)
        last = rev._index
        end = self._time_reversed(rev._posterior(last))
        widened = Gaussian.from_covariance(end.mean, end.covariance + start.covariance)
        self._clear_after(-1)
        for name in self._arrays:
            self._arrays[name][first] = rev._arrays[name][last]
        self._index = self._init_index = first
        self._write_posterior(first, widened, self._arrays["observed_uv"][first])
        n_bad = int(np.sum(rev._arrays["diverged"][1:last + 1]))
        self.messages.append(
            f"frames {int(self._obs[0][first])}..{int(self._obs[0][i0]) - 1} before the start "
            f"tracked backward from frame {int(self._obs[0][i0])}"
            + (f" ({n_bad} failed the innovation gate)" if n_bad else "")
            + f"; the track starts at frame {int(self._obs[0][first])}")
        return True

    @on_blas_threads
    def calibrate_noise(self, n_frames=80, *, iterations=3):
        """Scale the data's 2D noise until the filter's NIS per measurement is 1.

        The bundle adjustment's residuals give each camera's noise about the rigid animal,
        and so their ratios; but each of its frames fits the pose freely, while the filter is
        held by its dynamics and meets errors its pose cannot absorb (a calibration's, the
        skin's), correlated across cameras. So the first ``n_frames`` are tracked and every
        data point's sigma (and the skin's 3D noise) is scaled by the square root of the mean
        NIS per measurement (frames above its 99th percentile left out), ``iterations``
        times, and the tracker is reset to before ``initialize()``. Only the data's points
        (imported or simulated) change; clicks and corrections keep their sigma.

        Returns
        -------
        float
            The overall factor applied to the sigmas.
        """
        if self._stage != "new":
            raise TrackerStateError("calibrate_noise() is for a tracker not yet initialised")
        _, _, sigma_obs, source = self._obs
        data = np.isin(source, _DATA_SOURCES)
        n_messages = len(self.messages)
        total = 1.0
        for _ in range(iterations):
            self.initialize()
            end = min(self._init_index + n_frames, self.n_frames)
            self.run(stop=None if end == self.n_frames else int(self._obs[0][end]),
                     progress=False, before_start=False)
            a = self._arrays
            rows = slice(self._init_index + 1, end)
            per = a["nis"][rows] / a["n_measurements"][rows]
            per = per[np.isfinite(per)]
            self._clear_after(-1)
            self._index = self._init_index = None
            self._stage = "new"
            if per.size < 5:
                break
            factor = float(np.mean(per[per <= np.percentile(per, 99)]))
            factor = float(np.clip(factor, 0.05, 50.0))
            sigma_obs[data] *= np.sqrt(factor)
            if self._skin_var is not None:
                self._skin_var = self._skin_var * factor
            self._skin_cache = None
            total *= np.sqrt(factor)
        del self.messages[n_messages:]
        cams = [np.nanmedian(sigma_obs[:, c][data[:, c]]) if data[:, c].any() else np.nan
                for c in range(len(self.rig))]
        self.messages.append("2D noise per camera matched to the filter's innovations: "
                             + ", ".join(f"{n} {s:.2f} px"
                                         for n, s in zip(self.rig.names, cams, strict=True)))
        if self._skin_var is not None and np.any(self._skin_var > 0):
            self.messages.append("skin sliding (3D, shared by a marker's cameras): median "
                                 f"{1e3 * np.median(np.sqrt(self._skin_var)):.2f} mm, largest "
                                 f"{1e3 * np.sqrt(self._skin_var.max()):.2f} mm ("
                                 f"{self.model.marker_names[int(np.argmax(self._skin_var))]})")
        return total

    @on_blas_threads
    def follow_skin(self, ds=None) -> xr.Dataset:
        """The track with each marker's skin drift added to its 3D (:mod:`batbench.tracker.skin`).

        Parameters
        ----------
        ds : xarray.Dataset, optional
            A track of this tracker (default :attr:`ds`; pass ``tracker.smoothed`` for the
            smoothed one).

        Returns
        -------
        xarray.Dataset
            A copy whose ``marker_xyz`` follows each marker where two cameras see it and is
            carried by the model plus the drift's estimate where they do not;
            ``marker_xyz_std`` includes the drift's uncertainty; ``skin_drift`` holds the
            drift (m, world axes) and the attribute ``skin_drift = 1`` says it was applied.
        """
        from batbench.tracker.skin import estimate_skin_drift

        # a shallow copy: only the 3D markers change (a long flight's chol_cov is not copied)
        ds = (self.ds if ds is None else ds).copy(deep=False)
        q = ds["q"].values
        scale = ds["state_mean"].values[:, self.layout.scale_index] if self.layout.has_scale \
            else None
        drift = estimate_skin_drift(self.model, self.rig, q, ds["marker_xyz"].values,
                                    self._obs[1], scale=scale)
        ds["marker_xyz"] = ds["marker_xyz"] + drift.world
        ds["marker_xyz_std"] = np.sqrt(ds["marker_xyz_std"] ** 2 + drift.world_var)
        ds["skin_drift"] = ((schema.FRAME, schema.MARKER, schema.XYZ_AXIS), drift.world,
                            {"long_name": "slow skin sliding of the marker about its "
                                          "personalised offset (world axes)", "units": "m"})
        ds["skin_drift_rate"] = (schema.MARKER, drift.rate_std,
                                 {"long_name": "random-walk standard deviation of the skin "
                                               "drift per frame (NaN: not estimated)",
                                  "units": "m"})
        ds.attrs["skin_drift"] = 1
        return ds

    @contextlib.contextmanager
    def _blas_limits(self):
        # entered once per public call (a nested one inside goes straight through)
        if not self.config.blas_threads or self._blas_depth:
            self._blas_depth += 1
            try:
                yield
            finally:
                self._blas_depth -= 1
            return
        self._blas_depth += 1
        try:
            with blas_controller().limit(limits=self.config.blas_threads, user_api="blas"):
                yield
        finally:
            self._blas_depth -= 1

    # ------------------------------------------------------------------ rewind
    @on_blas_threads
    def rewind(self, frame):
        """Go back to the posterior of an earlier tracked frame; later frames become NaN.

        Corrections are kept: those of later frames apply again when tracking gets there.
        """
        i = self._frame_index(frame)
        if not self._has_posterior(i):
            raise TrackerStateError(f"frame {frame} has not been tracked")
        self._clear_after(i)
        self._index = i
        self._stage = "updated"

    def _clear_after(self, i):
        for k in [k for k in self._priors if k > i]:
            del self._priors[k]
        self._restarts = [r for r in self._restarts if r <= i]
        self._restart_attempts = [r for r in self._restart_attempts if r <= i]
        self._arrays.clear_after(i)
        if self._index is not None and self._index > i:
            self._index = i if i >= (self._init_index or 0) else None
        self.smoothed = None

    # ------------------------------------------------------------------ outputs
    def _write_posterior(self, i, g: Gaussian, uv_used, *, store=None):
        """The estimates of ``g`` at frame position ``i`` (:func:`~batbench.tracker.posterior.
        write_posterior`), into the track's store or ``store``."""
        write_posterior(self._arrays if store is None else store, i, g, uv_used,
                        model=self.model, layout=self.layout, scheme=self.scheme, rig=self.rig,
                        animal_var=None if self.personalisation is None else self._animal_var)

    def _record(self, k):
        """What the smoother needs of the prediction from frame position ``k``: made from the
        posterior when the smoother reaches it, and dropped after (its prediction equals the
        forward pass's bit for bit: the joint factorisation starts with the same QR as
        :func:`predict`)."""
        return predict_with_record(self._posterior(k), self._F, self._chol_q, scheme=self.scheme)

    def smooth(self, *, cross_cov: bool = False) -> xr.Dataset:
        """Unscented RTS smoothing of everything tracked since initialisation.

        One backward pass, frame by frame: each prediction's record (gain, backward factor) is
        made from its posterior when the pass reaches it and dropped after, and the smoothed
        frames are written into a copy-on-write snapshot of the track's storage, so a long
        flight holds its filtered track and the smoothed estimates, nothing twice.

        Parameters
        ----------
        cross_cov : bool
            Also return the lag-one cross-covariance of the smoothed states, ``cross_cov(frame,
            state, state_col) = Cov(x_k, x_{k+1} | all frames) = G_k P_{k+1}^s`` (the RTS
            gain times the next frame's smoothed covariance; Särkkä 2013, §8.2 and ex. 8.3;
            NaN on the last frame of each smoothed piece). With it the posterior of any
            frames jointly is known (the smoothed states form a Gauss-Markov chain), which
            quantities of several frames need: :func:`batbench.analysis.wingbeats` times the
            wingbeat from three frames' poses. It costs as much as ``chol_cov`` again (86 kB a
            frame at bat52's 106 states, held in memory, not stored as a triangle), so it is
            asked for. The smoothed estimates are the same either way, bit for bit. The
            constraint's projection of frame ``k``'s estimate (unit quaternion, joint limits)
            is not carried into ``C_k``: where it acts, a pair's joint covariance can be
            slightly indefinite (``wingbeats`` uses one wing's joints, and clips).

        Returns
        -------
        xarray.Dataset
            A copy of :attr:`ds` with smoothed estimates (attribute ``smoothed = 1``); also kept
            as ``tracker.smoothed``.
        """
        if self._stage == "new" or self._index == self._init_index:
            raise TrackerStateError("track at least two frames before smoothing")
        if self._stage != "updated":
            raise TrackerStateError("finish the frame (update()) before smoothing")
        # a restart after a divergence breaks the chain: each piece is smoothed on its own
        starts = [self._init_index, *sorted(r for r in self._restarts if r <= self._index)]
        ends = [*starts[1:], self._index + 1]
        store = self._arrays.snapshot()
        observed = self._arrays["observed_uv"]
        n_x = self.layout.n_state
        cross = np.full((self.n_frames, n_x, n_x), np.nan) if cross_cov else None
        with self._blas_limits():
            for start, end in zip(starts, ends, strict=True):
                if end - start < 2:
                    continue
                last = self._constraint(self._posterior(end - 1))
                following = Gaussian(np.ascontiguousarray(last.mean),
                                     np.ascontiguousarray(last.chol_cov))
                self._write_posterior(end - 1, following, observed[end - 1], store=store)
                for k in range(end - 2, start - 1, -1):
                    record = self._record(k)
                    if cross is not None:
                        lower = following.chol_cov
                        cross[k] = record.smoother_gain @ (lower @ lower.T)
                    following = smooth_step(
                        self._arrays["state_mean"][k], record.smoother_gain,
                        record.predicted.mean, record.chol_backward_cov, following,
                        constraint=self._constraint, step=k - start)
                    self._write_posterior(k, following, observed[k], store=store)
        out = self.ds.copy(deep=False)
        if cross is not None:
            out["cross_cov"] = (("frame", "state", "state_col"), cross,
                                {"long_name": "lag-one cross-covariance of the smoothed "
                                              "states, Cov(x[frame], x[frame + 1])",
                                 "comment": "units of the state entries (row: this frame, "
                                            "column: the next)"})
        for name, var in self._store_variables(store).items():
            out[name] = var.copy(deep=False)
            out[name].attrs.update(self._ds[name].attrs)
        out.attrs["smoothed"] = 1
        out.attrs["title"] = self._title + " (RTS smoothed)"
        self.smoothed = out
        return out

    def save(self, path, *, smoothed=False):
        """Write the track (or its smoothed version) to NetCDF atomically; returns the path."""
        from batbench.io.track import save_track

        if self._stage == "new":
            raise TrackerStateError("initialize() (and track) before saving: the track would "
                                    "be all NaN")
        if smoothed and self.smoothed is None:
            raise TrackerStateError("smooth() before saving the smoothed track")
        return save_track(self.smoothed if smoothed else self.ds, path)

    # ------------------------------------------------------------------ the engine of interaction
    # Added for the notebook workbench (issue 12): constructors, a cancellable run, corrections
    # of any frame with undo, close(). They only call the stepwise methods above, in the order
    # run() and correct() do, so the numbers are those of the plain API bit for bit.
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

    @property
    def stage(self) -> str:
        """Where the stepwise cycle stands: "new", "predicted", "measured" or "updated"."""
        return self._stage

    @property
    def initial_frame(self) -> int | None:
        """Frame number of the initialisation (None before it)."""
        return None if self._init_index is None else int(self._obs[0][self._init_index])

    @property
    def transition(self) -> LinearTransition:
        """The dynamics of one frame step, ``x_{k+1} = F x_k (+ offset)`` (the motion prior's
        reversion towards the typical posture is the offset; ``None`` without a pose prior)."""
        return self._F

    @property
    def chol_process_noise(self) -> np.ndarray:
        """Lower Cholesky factor ``(n_state, n_state)`` of the process noise of one frame step
        (state units: m, quaternion, rad, and their rates per second)."""
        return self._chol_q

    @property
    def pose_constraint(self) -> PoseConstraint:
        """The constraint applied to every posterior: unit quaternion, joint limits if
        ``config.enforce_limits``."""
        return self._constraint

    @on_blas_threads
    def prediction_record(self, frame) -> PredictionRecord:
        """What the smoother needs of the prediction from ``frame`` to the next: made again from
        the frame's posterior, equal bit for bit to the forward pass's prediction.

        Raises
        ------
        InputError
            ``frame`` is not a frame of this sequence.
        TrackerStateError
            ``frame`` has not been tracked.
        """
        return self._record(self._frame_index(frame))

    def close(self) -> None:
        """Stop the evidence's image reader thread (it restarts on demand)."""
        closer = getattr(self.evidence, "close", None)
        if closer is not None:
            closer()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
