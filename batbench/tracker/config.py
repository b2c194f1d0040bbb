"""Tracker configuration: one frozen value, saved as TOML text in every track file."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from importlib import resources

import numpy as np
import tomli_w

from batbench.errors import InputError

__all__ = ["TrackerConfig", "ProcessNoise", "PosePrior", "DOF_GROUPS", "dof_group"]

# Joint-name fragments -> process-noise group, checked in order.
DOF_GROUPS = (
    ("body_position", ("body_x", "body_y", "body_z")),
    ("body_orientation", ("body_q",)),
    ("shoulder", ("shoulder_",)),
    ("elbow", ("elbow_",)),
    ("wrist", ("wrist_",)),
    ("thumb", ("thumb_",)),
    ("digits", ("_d3_", "_d4_", "_d5_", "d3_", "d4_", "d5_")),
    ("legs", ("hip_", "knee_")),
)


def dof_group(name: str) -> str:
    """The process-noise group of a pose entry (``left_elbow_flexion`` -> ``"elbow"``)."""
    for group, fragments in DOF_GROUPS:
        if any(f in name for f in fragments):
            return group
    return "other"


def _side_free(name: str) -> str | None:
    """``"left_hip_rotation"`` -> ``"hip_rotation"``; None for names without a side."""
    return name.split("_", 1)[1] if name.startswith(("left_", "right_")) else None


def _shipped_table(kind: str, model: str) -> dict | None:
    """The TOML file ``<kind>_<model>.toml`` shipped with the tracker, parsed; None if absent."""
    path = resources.files("batbench.tracker").joinpath(f"{kind}_{model}.toml")
    return tomllib.loads(path.read_text()) if path.is_file() else None


def _lookup(table: dict, name: str):
    """An entry of ``table`` for ``name``: its own, else its side-free name's, else None."""
    if name in table:
        return table[name]
    return table.get(_side_free(name))


@dataclass(frozen=True)
class ProcessNoise:
    """Acceleration noise per group of DOF (paper eq. 7), as a continuous white-noise density.

    Each value ``sigma`` is the square root of the spectral density of the acceleration: over one
    step ``dt`` the velocity variance grows by ``sigma**2 * dt``. ``per_dof`` holds
    ``(name, sigma)`` pairs that override the group value for one entry; a name without side
    prefix (``"hip_rotation"``) applies to both sides. ``correlation`` holds ``(name, name, r)``
    triples, the off-diagonal part of the paper's acceleration covariance M_a: the default
    correlates the joints of one limb (each wing, each leg), estimated from the same flights and
    shrunk towards independence (see :meth:`correlation_matrix` and
    ``benchmarks/estimate_motion_prior.py``). Units: m s^-1.5 for the body
    position, s^-1.5 for quaternion entries, rad s^-1.5 for joint angles. The defaults were
    estimated with :func:`batbench.tracker.estimate_process_noise` from simulated flights of
    seeds other than the ones tests use (see ``benchmarks/estimate_motion_prior.py``), rounded up.
    """

    body_position: float = 3.0
    body_orientation: float = 20.0
    shoulder: float = 600.0
    elbow: float = 600.0
    wrist: float = 900.0
    thumb: float = 300.0
    digits: float = 900.0
    legs: float = 300.0
    other: float = 300.0
    scale: float = 1e-4          # the size factor: a near-constant state (random walk, s^-0.5)
    per_dof: tuple[tuple[str, float], ...] = ()
    correlation: tuple[tuple[str, str, float], ...] = ()

    @classmethod
    def for_model(cls, name: str) -> ProcessNoise:
        """Defaults estimated for a shipped model (``process_noise_<name>.toml``), or groups."""
        data = _shipped_table("process_noise", name)
        if data is None:
            return cls()
        pairs = data.get("correlation", {}).get("pairs", [])
        return cls(per_dof=tuple((k, float(v)) for k, v in data["per_dof"].items()),
                   correlation=tuple((a, b, float(r)) for a, b, r in pairs))

    def correlation_matrix(self, dof_names) -> np.ndarray:
        """Correlation ``(n_q, n_q)`` of the acceleration noise of the pose entries.

        A pair of side-free names (``("hip_flexion", "knee_flexion", r)``) correlates the two
        entries of the same side, on both sides; a pair of full names just those two entries.
        Pairs not listed are independent.

        Raises
        ------
        InputError
            If a pair names an entry the model does not have, or a correlation outside (-1, 1).
        """
        names = list(dof_names)
        index = {n: i for i, n in enumerate(names)}
        C = np.eye(len(names))
        for a, b, r in self.correlation:
            if not -1 < r < 1:
                raise InputError(f"process-noise correlation of {a} and {b} must lie in (-1, 1); "
                                 f"got {r}")
            if a in index and b in index:
                rows = [(index[a], index[b])]
            else:
                rows = [(index[f"{side}_{a}"], index[f"{side}_{b}"]) for side in ("left", "right")
                        if f"{side}_{a}" in index and f"{side}_{b}" in index]
            if not rows:
                raise InputError(f"the process-noise correlation pairs {a} with {b}, which the "
                                 f"model does not have (on one side)")
            for i, j in rows:
                C[i, j] = C[j, i] = r
        return C

    def for_dof(self, name: str) -> float:
        """Noise level of one pose entry: its own value in ``per_dof`` or its group's."""
        own = _lookup(dict(self.per_dof), name)
        return getattr(self, dof_group(name)) if own is None else float(own)


@dataclass(frozen=True)
class PosePrior:
    """The animal's typical posture: mean and spread of its joint angles and their rates.

    The tracker uses it twice. At initialisation it is the prior of the constrained fit (eq. 2)
    in place of the neutral pose with ``joint_prior_std``, so that a joint the clicks barely
    determine (a hip's rotation under a straight knee) starts from a typical value with an
    honest spread instead of wherever the fit slid. In the dynamics (``revert_to_prior``, with
    constant velocity) each joint it names follows a critically damped mean-reverting model
    whose stationary spread is ``std_deg`` (:func:`batbench.tracker.dynamics.reversion_frequency`):
    a joint the cameras barely see drifts back to its typical range instead of wandering, and
    one they see well is decided by the data as before (the pull is weak against them). The
    rate's spread is the prior of the joint's rate at initialisation, in place of
    ``initial_velocity_std`` (a single click frame says nothing about how fast joints move).

    The shipped prior of ``bat52`` was estimated from simulated flights of training seeds (see
    ``benchmarks/estimate_motion_prior.py``); for real animals estimate one from your own tracked
    flights with :func:`batbench.tracker.estimate_pose_prior` (the paper estimated its motion
    model from 135 tracked flights the same way). ``PosePrior()`` (empty) is the paper's model.

    Attributes
    ----------
    per_dof : tuple of (str, float, float, float)
        ``(joint, mean_deg, std_deg, rate_std_deg_per_s)``; a name without side prefix applies
        to both sides.
    """

    per_dof: tuple[tuple[str, float, float, float], ...] = ()

    def __post_init__(self):
        for entry in self.per_dof:
            if len(entry) != 4 or not (np.isfinite(entry[1]) and entry[2] > 0 and entry[3] > 0):
                raise InputError(f"PosePrior entries are (joint, mean_deg, std_deg, "
                                 f"rate_std_deg_per_s) with a finite mean and positive spreads; "
                                 f"got {entry!r}")

    @classmethod
    def for_model(cls, name: str) -> PosePrior:
        """The prior shipped for a model (``pose_prior_<name>.toml``), or none (empty)."""
        data = _shipped_table("pose_prior", name)
        return cls() if data is None else cls.from_dict(data["per_dof"])

    @classmethod
    def from_dict(cls, table: dict) -> PosePrior:
        """From ``{joint: [mean_deg, std_deg, rate_std_deg_per_s]}`` (the TOML form)."""
        return cls(per_dof=tuple((k, *map(float, v)) for k, v in table.items()))

    def to_dict(self) -> dict:
        return {name: list(values) for name, *values in self.per_dof}

    def arrays(self, joint_names):
        """Mean, std (radians) and rate std (rad/s) of each joint, NaN where the prior names none.

        Raises
        ------
        InputError
            If an entry names no joint of ``joint_names`` (a typo would silently do nothing).
        """
        table = {name: values for name, *values in self.per_dof}
        known = set(joint_names) | {_side_free(n) for n in joint_names}
        unknown = sorted(set(table) - known)
        if unknown:
            raise InputError(f"the pose prior names joints the model does not have: "
                             f"{', '.join(unknown)}; joints are {', '.join(joint_names)}")
        found = [_lookup(table, n) or (np.nan,) * 3 for n in joint_names]
        return np.radians(np.array(found, dtype=float).reshape(-1, 3)).T


@dataclass(frozen=True)
class TrackerConfig:
    """Everything that decides what the tracker does; frozen, saved with every track.

    Attributes
    ----------
    dynamics : {"constant_velocity", "constant_acceleration"}
        State model of eq. 7 (the second adds accelerations to the state).
    process_noise : ProcessNoise, optional
        None (default) takes the one shipped for the tracker's model (``ProcessNoise()``'s
        group defaults for a model without one), and the tracker's ``config`` then holds it.
    estimate_scale : bool
        Estimate an overall size factor of the animal at initialisation and hold it as a
        near-constant state.
    marker_sigma_px : float
        Standard deviation of a measurement (px) where the source gives none; also a floor.
    click_sigma_px : float
        Standard deviation of an initialisation click without its own sigma (px).
    correction_sigma_px : float
        Standard deviation of a user correction without its own sigma (px).
    pose_prior : PosePrior, optional
        Typical posture (see :class:`PosePrior`); None (default) takes the one shipped for the
        tracker's model, and the tracker's ``config`` then holds it.
    revert_to_prior : bool
        Joints the pose prior names follow its mean-reverting model (constant velocity only;
        with constant acceleration only the initialisation uses the prior).
    joint_prior_std : float
        Prior standard deviation (rad) about the neutral pose at initialisation, for joints the
        pose prior does not name.
    initial_velocity_std : tuple of float
        Prior standard deviation of the velocities at initialisation: (body position m/s,
        quaternion 1/s, joint angles rad/s); joints the pose prior names take its rate spread.
    occlusion : {"drop", "keep"}
        ``"drop"``: markers the mesh predicts hidden are not measured (paper §3.4); in marker
        mode a custom marker's observations are measured whatever the mesh predicts (it sits
        on a surface the mesh only guesses at; the outlier gate judges them).
    outlier_gate : float
        A measurement whose Mahalanobis distance to its prediction exceeds this (chi-square with
        2 dof, as a probability threshold ``1 - p``) is rejected and counted.
    divergence_probability : float
        A frame whose NIS exceeds the chi-square quantile of this probability is flagged as
        diverged in the Dataset and reported.
    sigma_alpha, sigma_beta, sigma_kappa : float
        Scaled unscented transform parameters (see ``batbench.filtering``). The sigma points
        lie ``alpha * sqrt(n_state + kappa)`` standard deviations from the mean: with 107 states
        and alpha = 1 that is 10 sigma, far into the nonlinearity of the kinematics (a weakly
        determined joint with 10 degrees of spread would be sampled at 100 degrees). alpha = 0.3
        puts them at about 3 sigma. Its zeroth covariance weight is ``2 - 1/alpha**2 - alpha**2
        + beta``: with the Gaussian-optimal beta = 2 it is -7.2, a Cholesky downdate in every
        step and the filter's slower array-form update; beta = 9.3 makes it +0.1, which lets
        the update use the information form (marker mode 56 -> 72 frames/s on the sample) and
        changed no estimate by more than 0.01 degree on the sample and seed 11 (the centre
        point's spread is simply not subtracted, a slightly more cautious covariance).
    blas_threads : int
        BLAS threads while tracking (scoped with threadpoolctl, restored afterwards). The
        filter's matrices are about 100 x 100, too small for threads to pay: on a shared
        2-core machine one thread was 4.6 times faster. 0 leaves the setting alone.
    enforce_limits : bool
        Clip the posterior mean to the model's joint limits (counted per frame in
        ``n_limited``); without it a weakly observed joint can slide into a mirror solution.
    iterate_above_deg : float
        When some joint's predicted standard deviation exceeds this (degrees) the update
        iterates its linearisation about the posterior (``batbench.filtering.iterated_update``)
        instead of one unscented step: right after initialisation, or after markers were lost
        for a while. 0 disables it.
    max_iterations : int
        Most linearisations of such an update.
    min_markers_init : int
        ``initialize()`` without a frame takes the first frame with at least this many markers
        seen in two or more cameras, or 80% of the best frame's count where that is fewer.
    track_before_start : bool
        When the start frame is not the first frame with data, :meth:`Tracker.run` first
        tracks backward from the start to that frame (a time-reversed pass) and then the whole
        flight forward from it, so no frame with data is left out (marker mode, a start on the
        data's own points; a start on clicks keeps its frame as the first).
    restart_after : int
        After this many consecutive frames in which the filter has lost the animal (diverged,
        with three quarters of the points or more rejected by the gate) the filter
        re-initialises from the frame's own observations (recorded in ``restarted``); also
        after 20 diverged frames in a row of any kind
        (:data:`batbench.tracker.restart.LONG_DIVERGED_RUN`). 0 never does.
    noise_from_data : bool
        With personalisation, imported observations take each camera's 2D noise estimated
        from the recording (the bundle adjustment's residuals) instead of their own sigma.
    refine_calibration : bool
        With personalisation, also refine each camera of the calibration from the recording
        (rotation, translation, focal length, principal point; see
        :mod:`batbench.tracker.personalise`) and track through the refined rig: a calibration
        1 px off otherwise bends the animal's joints (simulated: legs 4-6 degrees). Off by
        default: the track's 3D then leaves the lab's own triangulation by about the
        calibration's error (measured on lab-like Brown flights: hidden points' median against
        the lab's 3D 0.4-0.6 mm -> 0.6-1.2 mm, against the truth 1.2-1.5 -> 0.9-1.2 mm). The
        refinement is recorded in the track (``calibration_shift``), the CLI writes it.
    noise_level_frames : int
        Where the noise is learnt from the data (``noise_from_data`` on a personalised or
        ``--animal`` track), the data's 2D sigmas are also scaled, frame by frame, by a level
        that follows the innovations: ``log level² += clip(log(NIS / n), -1, 1) / N`` after
        every update, never below 1 (the calibrated noise) nor above 100 (sigma x 10), so that
        over about ``N`` frames the NIS per measurement is held near 1. A real animal's model
        error (skin sliding, a calibration's error) changes over the flight and the wingbeat,
        where one calibrated level leaves stretches of frames failing the gate and good points
        rejected as outliers. Recorded in ``noise_scale``; 0 turns it off.
    allow_unobserved : bool
        Let the prior decide joints the initial clicks do not determine instead of raising.
    prior : MotionPrior or path, optional
        A motion prior estimated from your own flights (``batbench prior estimate``; a
        :class:`batbench.tracker.MotionPrior` or its TOML file): sets ``process_noise`` and
        ``pose_prior`` (give it instead of them). It is consumed: the config then holds its
        values and ``prior`` is None, so the track file's ``config`` is complete by itself.
    """

    dynamics: str = "constant_velocity"
    process_noise: ProcessNoise | None = None
    estimate_scale: bool = True
    marker_sigma_px: float = 0.5
    click_sigma_px: float = 1.5
    correction_sigma_px: float = 1.0
    pose_prior: PosePrior | None = None
    revert_to_prior: bool = True
    joint_prior_std: float = 1.0
    initial_velocity_std: tuple[float, float, float] = (3.0, 10.0, 30.0)
    occlusion: str = "drop"
    outlier_gate: float = 1e-6
    divergence_probability: float = 0.9999
    sigma_alpha: float = 0.3
    sigma_beta: float = 9.3
    sigma_kappa: float = 0.0
    blas_threads: int = 1
    enforce_limits: bool = True
    iterate_above_deg: float = 5.0
    max_iterations: int = 8
    min_markers_init: int = 20
    allow_unobserved: bool = False
    noise_from_data: bool = True
    refine_calibration: bool = False
    noise_level_frames: int = 30
    restart_after: int = 3
    track_before_start: bool = True
    prior: object = None

    def __post_init__(self):
        if self.prior is not None:
            from batbench.tracker.prior import MotionPrior, read_prior

            if self.process_noise is not None or self.pose_prior is not None:
                raise InputError("give TrackerConfig either prior= or process_noise=/"
                                 "pose_prior=, not both")
            prior = self.prior if isinstance(self.prior, MotionPrior) else read_prior(
                self.prior)
            object.__setattr__(self, "process_noise", prior.process_noise)
            object.__setattr__(self, "pose_prior", prior.pose_prior)
            object.__setattr__(self, "prior", None)
        if self.dynamics not in ("constant_velocity", "constant_acceleration"):
            raise InputError(f"TrackerConfig.dynamics must be 'constant_velocity' or "
                             f"'constant_acceleration', got {self.dynamics!r}")
        if self.occlusion not in ("drop", "keep"):
            raise InputError(f"TrackerConfig.occlusion must be 'drop' or 'keep', "
                             f"got {self.occlusion!r}")
        for name in ("marker_sigma_px", "click_sigma_px", "correction_sigma_px"):
            if not getattr(self, name) > 0:
                raise InputError(f"TrackerConfig.{name} must be positive pixels")
        if not (isinstance(self.noise_level_frames, int) and self.noise_level_frames >= 0):
            raise InputError(f"TrackerConfig.noise_level_frames must be a whole number of "
                             f"frames >= 0 (0: off), got {self.noise_level_frames!r}")

    def to_toml(self) -> str:
        """The configuration as TOML text (stored in the track file's ``config`` attribute)."""
        data = dataclasses.asdict(self)
        data["initial_velocity_std"] = list(self.initial_velocity_std)
        del data["prior"]                 # always consumed into the two fields below
        if self.process_noise is None:
            del data["process_noise"]     # absent means "the model's"
        else:
            data["process_noise"]["per_dof"] = dict(self.process_noise.per_dof)
            data["process_noise"]["correlation"] = [list(c)
                                                    for c in self.process_noise.correlation]
        if self.pose_prior is None:
            del data["pose_prior"]        # TOML has no None: absent means "the model's"
        else:
            data["pose_prior"] = {"per_dof": self.pose_prior.to_dict()}
        return tomli_w.dumps(data)

    @classmethod
    def from_toml(cls, text: str) -> TrackerConfig:
        data = tomllib.loads(text)
        noise = None
        if "process_noise" in data:
            noise = dict(data.pop("process_noise"))
            noise["per_dof"] = tuple(noise.get("per_dof", {}).items())
            noise["correlation"] = tuple(tuple(c) for c in noise.get("correlation", []))
            noise = ProcessNoise(**noise)
        if "pose_prior" in data:
            data["pose_prior"] = PosePrior.from_dict(data["pose_prior"].get("per_dof", {}))
        if "initial_velocity_std" in data:
            data["initial_velocity_std"] = tuple(data["initial_velocity_std"])
        return cls(process_noise=noise, **data)
