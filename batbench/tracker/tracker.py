"""The stepwise Tracker: SR-UKF over the articulated model, its state kept in a track Dataset.

One object, one flight. Its state is its Dataset (``tracker.ds``), filled frame by frame; the
stepwise API (``initialize``, ``predict``, ``measure``, ``correct``, ``update``, ``step``, ``run``,
``rewind``, ``smooth``, ``save``) is DESIGN.md's. In marker mode ``measure()`` takes the frame's
2D observations (imported from DLTdv, clicked, or simulated); the image mode adds optical flow
and corner refinement on top of the same object.

This module holds the filter cycle and the run loop; the parts it assembles live beside it:
``observations`` (input arrays), ``animal`` (the animal given or learnt), ``dynamics.
filter_dynamics`` (motion model), ``start`` (initialisation: the points, the first state),
``measurement`` (h(x), gating, noise), ``noise_calibration`` (the data's noise matched to the
filter), ``restart`` (divergence, re-initialisation), ``posterior`` (what a frame records),
``before_start`` (the frames before the start), ``smoothing`` (the RTS pass),
``corrections`` and ``edits`` (a user's corrections with undo, clicks), ``readout`` (the
track, its frames and posteriors, read), ``engine`` (constructors, a stoppable run, close),
``calls`` (stepwise order, BLAS threads), ``record`` and ``track_dataset`` (storage, the
Dataset), ``context`` (the evidence protocol).
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from batbench.errors import InputError
from batbench.filtering import (
    Gaussian,
    ScaledUnscentedTransform,
    iterated_update,
    update,
)
from batbench.filtering import predict as ukf_predict
from batbench.model import load as load_model
from batbench.schema import Source
from batbench.tracker import validate
from batbench.tracker.animal import Animal, animal_variances, given_animal, learn_animal
from batbench.tracker.before_start import track_before_start
from batbench.tracker.calls import TrackerStateError, blas_scope, on_blas_threads
from batbench.tracker.config import PosePrior, ProcessNoise, TrackerConfig
from batbench.tracker.context import frame_context
from batbench.tracker.corrections import Corrections
from batbench.tracker.dynamics import PoseConstraint, StateLayout, filter_dynamics, forget_rates
from batbench.tracker.edits import UserEdits
from batbench.tracker.engine import Interaction
from batbench.tracker.initialize import fit_initial_pose
from batbench.tracker.measurement import (
    MarkerEvidence,
    MeasurementFunction,
    evidence_for_mode,
    gate_outliers,
    marker_moments,
    measurement_noise,
    skin_jacobian,
)
from batbench.tracker.noise_calibration import (
    calibrate_noise,
    followed_noise_scale,
)
from batbench.tracker.observations import align_observations
from batbench.tracker.posterior import write_posterior
from batbench.tracker.readout import TrackReadout
from batbench.tracker.restart import divergence, restart_at, restart_due
from batbench.tracker.smoothing import smooth_pieces, smoothed_dataset
from batbench.tracker.start import start_track, state_from_fit
from batbench.tracker.track_dataset import new_track, store_variables, with_skin_drift
from batbench.visibility import marker_visibility

__all__ = ["Tracker", "TrackerStateError", "MarkerEvidence"]


class Tracker(UserEdits, TrackReadout, Interaction):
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
        if animal is not None:
            self._set_animal(given_animal(animal, self.model))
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
                self._set_animal(learn_animal(
                    self.model, self.rig, self._obs, self._available, self._joint_prior,
                    required=personalise is True, noise_from_data=self.config.noise_from_data,
                    refine_calibration=self.config.refine_calibration))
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

    def _set_animal(self, animal: Animal):
        """Track ``animal`` (:mod:`batbench.tracker.animal`): its model, how it was learnt,
        its skin noise; what it says goes to ``messages``."""
        self.model, self.personalisation = animal.model, animal.personalisation
        self._skin_var = animal.skin_var
        if animal.rig is not None:      # refined from this recording: tracked through it
            self.rig = animal.rig
        self.messages += animal.messages

    @functools.cached_property
    def _animal_var(self):
        """Variances the personalised animal's uncertainty adds: angles ``(n_angle,)`` deg²,
        markers ``(n_marker, 3)`` m² (:func:`~batbench.tracker.animal.animal_variances`)."""
        return animal_variances(self.personalisation)

    # ------------------------------------------------------------------ set-up
    def _set_dynamics(self):
        """Transition (eq. 7, mean-reverting where the pose prior says) and process noise
        (:func:`~batbench.tracker.dynamics.filter_dynamics`)."""
        self._F, self._chol_q, self._joint_prior, self._initial_rate_std = filter_dynamics(
            self.model, self.layout, self.config, self.dt)

    def _allocate(self):
        """An empty track of the frames: its store and Dataset (:mod:`~batbench.tracker.
        track_dataset`)."""
        self._arrays, self._ds = new_track(
            self._obs[0], model=self.model, rig=self.rig, layout=self.layout, fps=self.fps,
            title=self._title, config=self.config, evidence=self.evidence,
            personalisation=self.personalisation)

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
        return start_track(self, frame, clicks, sigma, q_guess)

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
        """Filter state of a pose fit (:func:`~batbench.tracker.start.state_from_fit`)."""
        return state_from_fit(fit, self.model, self.layout,
                              radial_std=self._constraint.radial_std,
                              rate_std=self._initial_rate_std, dt=self.dt)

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

        Markers predicted hidden (mesh rays, image bounds) are not measured, but for a custom
        marker's observations in marker mode (the mesh only guesses its surface); measurements far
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
            if self.evidence.name == "markers":
                # a lab's custom markers sit on a body surface the mesh only guesses at: its
                # prediction of their occlusion is no reason to drop what was digitised (the
                # gate judges them); the model's own markers keep the mesh's drop
                visible = visible | (np.arange(visible.shape[1]) >= len(self.model.marker_spec))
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
        return followed_noise_scale(a["noise_scale"][i - 1], a["n_measurements"][i - 1],
                                    a["nis"][i - 1], self.config.noise_level_frames)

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
        lost = divergence(result.nis, n, int(a["n_rejected"][i]),
                          self.config.divergence_probability)
        a["diverged"][i] = int(lost is not None)
        if lost is not None:
            self.messages.append(f"frame {self.frame}: {lost}")
        self._write_posterior(i, post, uv)
        self._stage = "updated"
        if restart_due(a["diverged"], a["n_rejected"], a["n_measurements"], i,
                       init_index=self._init_index, restart_after=self.config.restart_after,
                       tried=self._restarts + self._restart_attempts) and not restart_at(self, i):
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

    def track_before_start(self, *, progress=True) -> bool:
        """Track the frames before the initial frame: backward from it, then all forward.

        The start is the earliest well-observed frame, not the first with data; a
        time-reversed pass carries its posterior back to the first frame with data, and the
        track starts there, one forward filter (:mod:`batbench.tracker.before_start` says
        how, and why the estimate is widened). Marker mode only, and only from a start on
        the data's own points, right after :meth:`initialize`. A later :meth:`initialize`
        (a correction or undo at the first frame re-fits the start) clears the frames before
        the start again; ``run()`` redoes this pass.

        Returns
        -------
        bool
            True when frames before the start were tracked (the initial frame moved).
        """
        return track_before_start(self)

    @on_blas_threads
    def calibrate_noise(self, n_frames=80, *, iterations=3):
        """Scale the data's 2D noise until the filter's NIS per measurement is 1.

        The first ``n_frames`` are tracked and every data point's sigma (and the skin's 3D
        noise) is scaled by the square root of the mean NIS per measurement, ``iterations``
        times, and the tracker is reset to before ``initialize()``
        (:func:`~batbench.tracker.noise_calibration.calibrate_noise` says why). Only the
        data's points (imported or simulated) change; clicks and corrections keep their sigma.

        Returns
        -------
        float
            The overall factor applied to the sigmas.
        """
        return calibrate_noise(self, n_frames, iterations=iterations)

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
            A copy whose ``marker_xyz`` follows each marker where two cameras see it, lies
            on the ray of the one camera that sees it where one does, and is carried by the
            model plus the drift's estimate where none does, held at their distances to the
            triangulated markers the data show near-rigid to it;
            ``marker_xyz_std`` includes the drift's uncertainty; ``skin_drift`` holds the
            drift (m, world axes) and the attribute ``skin_drift = 1`` says it was applied.
        """
        from batbench.tracker.skin import estimate_skin_drift

        ds = self.ds if ds is None else ds
        q = ds["q"].values
        scale = ds["state_mean"].values[:, self.layout.scale_index] if self.layout.has_scale \
            else None
        drift = estimate_skin_drift(self.model, self.rig, q, ds["marker_xyz"].values,
                                    self._obs[1], scale=scale,
                                    marker_var=ds["marker_xyz_std"].values ** 2)
        return with_skin_drift(ds, drift)

    def _blas_limits(self):
        """Scope of ``config.blas_threads`` BLAS threads (:func:`~batbench.tracker.calls.
        blas_scope`); entered once per public call, a nested one goes straight through."""
        return blas_scope(self)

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

    def smooth(self, *, cross_cov: bool = False) -> xr.Dataset:
        """Unscented RTS smoothing of everything tracked since initialisation.

        One backward pass, frame by frame (:func:`~batbench.tracker.smoothing.smooth_pieces`):
        each prediction's record (gain, backward factor) is made from its posterior when the
        pass reaches it and dropped after, and the smoothed frames are written into a
        copy-on-write snapshot of the track's storage, so a long flight holds its filtered
        track and the smoothed estimates, nothing twice.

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
        store = self._arrays.snapshot()
        observed = self._arrays["observed_uv"]
        n_x = self.layout.n_state
        cross = np.full((self.n_frames, n_x, n_x), np.nan) if cross_cov else None
        with self._blas_limits():
            smooth_pieces(zip(starts, [*starts[1:], self._index + 1], strict=True),
                          self._posterior, lambda k: self._arrays["state_mean"][k],
                          self._record, self._constraint,
                          lambda k, g: self._write_posterior(k, g, observed[k], store=store),
                          cross=cross)
        self.smoothed = smoothed_dataset(self.ds, store_variables(store),
                                         title=self._title, cross=cross)
        return self.smoothed

    def save(self, path, *, smoothed=False):
        """Write the track (or its smoothed version) to NetCDF atomically; returns the path."""
        from batbench.io.track import save_track

        if self._stage == "new":
            raise TrackerStateError("initialize() (and track) before saving: the track would "
                                    "be all NaN")
        if smoothed and self.smoothed is None:
            raise TrackerStateError("smooth() before saving the smoothed track")
        return save_track(self.smoothed if smoothed else self.ds, path)
