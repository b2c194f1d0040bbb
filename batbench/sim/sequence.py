"""Simulate a whole sequence folder: flight, rig, rendered videos, truth and observations.

``simulate(out, SimulationConfig(...))`` writes the folder of DESIGN.md's data contract:

* ``sequence.toml`` (with a ``[simulation]`` table: seed and every configuration used),
* ``calibration.toml`` (``batbench.io.write_calibration``),
* ``cam0/000000.png`` ... folders (default) or ``cam0.mkv`` ... lossless FFV1 videos,
* ``truth.nc`` (``q``, ``joint_angle`` in degrees, ``marker_xyz``, the true 2D ``uv`` of every
  marker, in or out of view, and ``visible`` as decided by the renderer's depth test),
* ``observations.nc``: the true 2D positions plus Gaussian noise (``observation_sigma`` px)
  where the marker is visible, with a fraction ``miss_rate`` of those views dropped at random
  (``source = Source.SIMULATED``, ``sigma`` per observation), and initialisation clicks
  ``click_uv(camera, marker, uv_axis)`` / ``click_sigma(camera, marker)`` at frame
  ``click_frame`` (noise ``click_sigma`` px, only for visible markers).

A true animal that differs from the model the tracker uses (all off by default, every one
recorded in ``truth.nc`` and in the ``[simulation]`` table):

* ``bone_length_sd``: bone lengths drawn around the model's (relative sd, both sides equal);
  truth ``segment_length(segment)`` m;
* ``marker_offset_sd``: skin markers off their skeleton points by a random offset fixed for
  the flight; truth ``marker_offset(marker, xyz_axis)`` m in the frame of each marker's
  segment; ``marker_drift_sd`` adds slow skin sliding, truth ``marker_drift(frame, marker,
  xyz_axis)`` (the offset at a frame is ``marker_offset + marker_drift``);
* ``calibration_error``: ``calibration.toml`` differs from the rig that rendered (written as
  ``calibration_true.toml``) by that reprojection RMS over the flight's markers, px
  (:func:`batbench.sim.rig.perturb_rig`); truth attribute ``calibration_rms_px``;
* ``outlier_rate``: that fraction of the 2D observations are gross errors; truth
  ``outlier(frame, camera, marker)`` (:class:`batbench.schema.Outlier` flags);
* ``markers``: the observations (and the painted dots) hold only these markers; the truth
  keeps every marker of the model.

The folder is assembled in a temporary sibling and renamed into place at the end, so an
interrupted run never leaves a half-written sequence. The same seed gives the same sequence.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from batbench.errors import InputError, SequenceError
from batbench.io.calibration import write_calibration
from batbench.io.sequence import write_netcdf, write_sequence_toml
from batbench.io.video import VideoWriter, write_image_folder
from batbench.model import load
from batbench.schema import (
    OUTLIER_MEANINGS,
    SEGMENT,
    Outlier,
    Source,
    annotate,
    observations_dataset,
    truth_dataset,
)
from batbench.sim.kinematics import FlightConfig, wingbeat
from batbench.sim.render import RenderConfig, make_appearance, render_frames
from batbench.sim.rig import CalibrationPerturbation, corridor_rig, perturb_rig

__all__ = ["SimulationConfig", "SimulationConfigError", "SimulationPlan", "TrueAnimal",
           "draw_animal", "add_outliers", "prepare", "simulate", "simulate_observations"]

# Bounds of the mismatch options, beyond which the animal or the data stop making sense: a
# relative bone sd of 0.3 already reaches 0.1 of the model's length at the 3-sigma truncation
# of the draw; skin markers centimetres off their bones are not skin markers (a value in mm
# given as metres is the likely mistake); hundreds of px of calibration error is no calibration.
MAX_BONE_LENGTH_SD = 0.3
MAX_MARKER_OFFSET_SD = 0.02
MAX_CALIBRATION_ERROR = 50.0
MAX_OUTLIER_RATE = 0.5
#: outliers displaced (not swapped) move by a log-uniform distance in this range, px
OUTLIER_DISPLACEMENT_PX = (3.0, 30.0)


class SimulationConfigError(InputError):
    """A simulation setting out of range (checked before any rendering starts)."""


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that defines a simulated sequence (frozen).

    Attributes
    ----------
    n_frames : int
    n_camera : int
    size : (int, int)
        Image (width, height), px.
    seed : int
        Root seed: flight variation, camera placement, sensor noise, observation noise and
        clicks each draw from their own child of ``numpy.random.SeedSequence(seed)``.
    model : str
        Articulated model name or path.
    distortion : bool
        Mild barrel + tangential lens distortion on every camera.
    camera_distance : float
        Distance of the cameras from the centre of the flight volume, m.
    vary : bool
        Vary the flight configuration with the seed (:func:`batbench.sim.vary_config`).
    flight : FlightConfig
        Flight parameters (frame rate and manoeuvres included).
    render : RenderConfig
    observation_sigma : float
        Standard deviation of the noise of the simulated 2D observations, px.
    miss_rate : float
        Fraction of visible marker views dropped at random from the observations.
    click_sigma : float
        Standard deviation of the initialisation clicks, px.
    click_frame : int
        Frame of the clicks.
    video : str
        ``"png"`` (one folder of PNG images per camera, the default: fast random access) or
        ``"mkv"`` (one lossless FFV1 video per camera, about 20% smaller); see
        :mod:`batbench.io.video` for the measurements.
    name : str
        Sequence name (default: the output folder's name).
    animal_scale : float
        Size of the simulated animal relative to the model's default (1 = the model's bone
        lengths); the tracker must estimate it.
    bone_length_sd : float
        Relative standard deviation of the true bone lengths around the model's (times
        ``animal_scale``); one draw per segment, both sides equal as in the model. 0 = the
        model's proportions. Below :data:`MAX_BONE_LENGTH_SD`.
    marker_offset_sd : float
        Standard deviation per axis of each skin marker's offset from its skeleton point, m
        (segment frame), fixed for the flight. Below :data:`MAX_MARKER_OFFSET_SD`.
    marker_drift_sd : float
        Standard deviation per axis of slow skin sliding, m: a smooth random change of each
        offset within the flight (0 = off). Real bats show millimetres (the shoulder-to-
        shoulder marker distance of ``brown_bat_3d`` varies by 5 mm sd, the forearm's 1.5 mm).
    marker_drift_time : float
        Correlation time of the sliding, s (Gaussian kernel sd; 0.05 s is half a wingbeat).
    calibration_error : float
        Reprojection RMS, px, by which the written ``calibration.toml`` differs from the rig
        that rendered, over the flight's true marker projections (0 = perfect calibration).
    outlier_rate : float
        Fraction of the 2D observations that are gross errors.
    outlier_swap_fraction : float
        Of the outliers, the fraction placed on a neighbouring marker's observed position (the
        nearest other marker observed in that view); the others are displaced by a
        log-uniform :data:`OUTLIER_DISPLACEMENT_PX` in a random direction.
    markers : tuple of str
        Model markers in the observations and painted on the animal (default: all of them).
    """

    n_frames: int = 240
    n_camera: int = 4
    size: tuple[int, int] = (1024, 1024)
    seed: int = 7
    model: str = "bat52"
    distortion: bool = False
    camera_distance: float = 1.6
    vary: bool = True
    flight: FlightConfig = field(default_factory=FlightConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    observation_sigma: float = 0.5
    miss_rate: float = 0.1
    click_sigma: float = 1.5
    click_frame: int = 0
    video: str = "png"
    name: str = ""
    animal_scale: float = 1.0
    bone_length_sd: float = 0.0
    marker_offset_sd: float = 0.0
    marker_drift_sd: float = 0.0
    marker_drift_time: float = 0.05
    calibration_error: float = 0.0
    outlier_rate: float = 0.0
    outlier_swap_fraction: float = 0.3
    markers: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        if isinstance(self.markers, str):
            raise SimulationConfigError("markers is a tuple of marker names, not one string; "
                                        "split 'a,b,c' at the commas")
        object.__setattr__(self, "markers", tuple(str(m) for m in self.markers))
        self._check_range("animal_scale", self.animal_scale, 0.0, None, low_open=True)
        self._check_range("bone_length_sd", self.bone_length_sd, 0.0, MAX_BONE_LENGTH_SD,
                          hint="a relative standard deviation (0.05 = 5%)")
        self._check_range("marker_offset_sd", self.marker_offset_sd, 0.0, MAX_MARKER_OFFSET_SD,
                          hint="metres (3 mm is 0.003)")
        self._check_range("marker_drift_sd", self.marker_drift_sd, 0.0, MAX_MARKER_OFFSET_SD,
                          hint="metres (1 mm is 0.001)")
        self._check_range("marker_drift_time", self.marker_drift_time, 0.0, None,
                          low_open=True, hint="seconds")
        self._check_range("calibration_error", self.calibration_error, 0.0,
                          MAX_CALIBRATION_ERROR, hint="px of reprojection RMS")
        self._check_range("outlier_rate", self.outlier_rate, 0.0, MAX_OUTLIER_RATE,
                          hint="a fraction of the observations (0.01 = 1%)")
        self._check_range("outlier_swap_fraction", self.outlier_swap_fraction, 0.0, 1.0,
                          high_closed=True)
        self._check_range("observation_sigma", self.observation_sigma, 0.0, None)
        if len(set(self.markers)) != len(self.markers):
            raise SimulationConfigError(f"markers are listed twice: {list(self.markers)}")
        if self.n_frames < 1:
            raise InputError(f"n_frames must be at least 1; got {self.n_frames}")
        if self.video not in ("mkv", "png"):
            raise InputError(f"video must be 'mkv' or 'png'; got {self.video!r}")
        if not 0 <= self.miss_rate < 1:
            raise InputError(f"miss_rate must lie in [0, 1); got {self.miss_rate}")
        if not 0 <= self.click_frame < self.n_frames:
            raise InputError(f"click_frame {self.click_frame} is not a frame of a "
                             f"{self.n_frames}-frame sequence")


    @staticmethod
    def _check_range(name, value, low, high, *, low_open=False, high_closed=False, hint=""):
        """Raise :class:`SimulationConfigError` unless ``low <= value < high`` (finite)."""
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise SimulationConfigError(f"{name} must be a number; got {value!r}") from None
        why = f" ({hint})" if hint else ""
        if not np.isfinite(value):
            raise SimulationConfigError(f"{name} must be finite; got {value}{why}")
        if value < low or (low_open and value == low):
            raise SimulationConfigError(f"{name} must be {'>' if low_open else '>='} {low}; "
                                        f"got {value}{why}")
        if high is not None and (value > high or (value == high and not high_closed)):
            raise SimulationConfigError(f"{name} must be {'<=' if high_closed else 'below'} "
                                        f"{high}; got {value}{why}")


def _config_toml(config: SimulationConfig, realised_flight: FlightConfig) -> dict:
    """The [simulation] table: TOML-safe description of every setting used."""

    def plain(obj):
        out = {}
        for f in dataclasses.fields(obj):
            if f.name == "joint_waves":
                continue
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                continue
            if isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    table = plain(config)
    table["flight"] = plain(realised_flight)
    table["flight"]["joint_waves"] = {
        name: {"mean_deg": w.mean, "amplitude_deg": list(w.amplitude), "peak_rad": list(w.peak)}
        for name, w in realised_flight.joint_waves}
    table["render"] = plain(config.render)
    return table


def simulate_observations(uv, visible, *, sigma: float, miss_rate: float, rng):
    """Noisy 2D observations of the true ``uv (F, C, M, 2)`` where ``visible (F, C, M)``.

    Returns
    -------
    observed_uv : (F, C, M, 2) ndarray
        NaN where not observed (hidden, out of view or missed).
    observed_sigma : (F, C, M) ndarray
        ``sigma`` where observed, NaN elsewhere.
    source : (F, C, M) int8 ndarray
        ``Source.SIMULATED`` where observed, ``Source.NONE`` elsewhere.
    """
    rng = np.random.default_rng(rng)
    uv = np.asarray(uv, dtype=float)
    keep = np.asarray(visible, dtype=bool) & (rng.random(uv.shape[:-1]) >= miss_rate)
    noisy = uv + rng.normal(0.0, sigma, size=uv.shape)
    observed = np.where(keep[..., None], noisy, np.nan)
    obs_sigma = np.where(keep, float(sigma), np.nan)
    source = np.where(keep, int(Source.SIMULATED), int(Source.NONE)).astype(np.int8)
    return observed, obs_sigma, source


@dataclass(frozen=True)
class TrueAnimal:
    """The animal filmed, as it differs from the model the tracker uses.

    Attributes
    ----------
    model : ArticulatedModel
        The model with the true bone lengths and marker offsets
        (:meth:`~batbench.model.ArticulatedModel.personalised`; the model itself when neither
        varies). Render and evaluate it with ``scale=scale``.
    scale : float
        Overall size factor (``SimulationConfig.animal_scale``): the body (ellipsoid, shoulder
        and hip attachments) is the model's times ``scale``.
    lengths : (n_segment,) ndarray
        True bone lengths, m (``scale`` included), in ``model.segment_names`` order.
    offsets : (n_marker, 3) ndarray
        True skin-marker offsets, m (``scale`` included), segment frames.
    drift : (n_frame, n_marker, 3) ndarray or None
        Slow skin sliding, m, segment frames: the offset at frame ``f`` is
        ``offsets + drift[f]``. None when off.
    """

    model: object
    scale: float
    lengths: np.ndarray
    offsets: np.ndarray
    drift: np.ndarray | None

    def marker_positions(self, q) -> np.ndarray:
        """World marker positions ``(n_frame, n_marker, 3)`` m of poses ``q (n_frame, n_q)``,
        skin sliding included."""
        xyz = self.model.marker_positions(q, scale=self.scale)
        shift = self.marker_shift(q)
        return xyz if shift is None else xyz + shift

    def marker_shift(self, q) -> np.ndarray | None:
        """World displacement ``(n_frame, n_marker, 3)`` m of the markers by the skin sliding
        at poses ``q (n_frame, n_q)`` (None when off): ``R_segment @ drift``."""
        if self.drift is None:
            return None
        rotation = _marker_frames(self.model, q, self.scale)          # (F, M, 3, 3)
        return np.einsum("fmij,fmj->fmi", rotation, self.drift)


def _marker_frames(model, q, scale) -> np.ndarray:
    """Rotation ``(F, M, 3, 3)`` of each marker's segment frame at poses ``q (F, n_q)``.

    Marker positions are affine in the offsets (``anchor + R @ offset * factor``, see
    :meth:`ArticulatedModel.marker_positions`), so column ``k`` of ``R`` is the displacement
    that a unit offset along axis ``k`` causes, divided by the model's size factor.
    """
    factor = model.scale * scale
    base = model.marker_positions(q, scale=scale)
    columns = []
    for k in range(3):
        unit = model.offsets + np.eye(3)[k] / factor
        columns.append(model.personalised(marker_offsets=unit).marker_positions(q, scale=scale)
                       - base)
    return np.stack(columns, axis=-1)


def _smooth_noise(n_frames: int, shape, sigma_frames: float, rng) -> np.ndarray:
    """Stationary smooth Gaussian noise ``(n_frames, *shape)`` of unit standard deviation.

    White noise convolved with a Gaussian kernel of ``sigma_frames`` frames (padded by four
    kernel widths so the ends are as random as the middle), normalised by the kernel's norm,
    so each value is N(0, 1) and neighbours within about ``sigma_frames`` are correlated.
    """
    from scipy.ndimage import gaussian_filter1d

    pad = int(np.ceil(4 * sigma_frames)) + 1
    white = rng.standard_normal((n_frames + 2 * pad, *shape))
    smooth = gaussian_filter1d(white, sigma_frames, axis=0, mode="constant", truncate=4.0)
    radius = int(4.0 * sigma_frames + 0.5)
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / max(sigma_frames, 1e-12)) ** 2)
    kernel /= kernel.sum()
    return smooth[pad:pad + n_frames] / np.sqrt(np.sum(kernel ** 2))


def draw_animal(model, n_frames: int, *, fps: float, config: SimulationConfig,
                rng) -> TrueAnimal:
    """Draw the true animal of a simulation: bone lengths, marker offsets, skin sliding.

    Lengths are ``default_lengths * animal_scale * (1 + bone_length_sd * z)`` with ``z``
    standard normal truncated at +-3 (redrawn beyond: no bone shorter than 10% of the
    model's); offsets ``marker_offset_sd * N(0, 1)`` per marker and axis, every marker
    independent (a lab places each marker by hand, left and right alike), except that a marker
    is never under the skin (:func:`_on_the_skin`). The standard
    normals are drawn whatever the settings, so a flight with offsets has the same lengths as
    one without. Sliding: :func:`_smooth_noise` with ``marker_drift_time * fps`` frames,
    times ``marker_drift_sd``.

    Parameters
    ----------
    model : ArticulatedModel
    n_frames : int
    fps : float, keyword-only
        Frame rate, Hz (converts the drift's correlation time to frames).
    config : SimulationConfig, keyword-only
    rng : numpy.random.Generator or int, keyword-only

    Returns
    -------
    TrueAnimal
    """
    gen = np.random.default_rng(rng)
    z = gen.standard_normal(len(model.segment_names))
    while np.any(np.abs(z) > 3):
        bad = np.abs(z) > 3
        z[bad] = gen.standard_normal(int(bad.sum()))
    offset_z = gen.standard_normal((model.n_marker, 3))
    scale = float(config.animal_scale)
    relative = model.default_lengths * (1 + config.bone_length_sd * z)
    offsets = _on_the_skin(model, relative, scale, config.marker_offset_sd * offset_z)
    drift = None
    if config.marker_drift_sd > 0:
        drift = config.marker_drift_sd * _smooth_noise(
            n_frames, (model.n_marker, 3), config.marker_drift_time * fps, gen)
    true_model = model
    if config.bone_length_sd > 0 or config.marker_offset_sd > 0 or drift is not None:
        # the model multiplies offsets by its own scale and by the size factor
        true_model = model.personalised(lengths=relative,
                                        marker_offsets=offsets / (model.scale * scale))
    return TrueAnimal(model=true_model, scale=scale, lengths=relative * scale,
                      offsets=offsets, drift=drift)


def _on_the_skin(model, lengths, scale: float, offsets: np.ndarray) -> np.ndarray:
    """Offsets ``(n_marker, 3)`` m with every marker kept out of the body's ellipsoid.

    A skin marker sits on the skin. A random offset of a marker at the body's surface (the
    body's dorsal markers, the shoulders) points inwards half of the time, and a marker 1–3 mm
    under the skin is hidden from every camera by the body mesh for the whole flight (seed 42
    of the mismatched flights lost ``body_front`` and ``right_shoulder`` that way). Where the
    offset marker lies inside the ellipsoid in the neutral pose, the offset's component along
    the surface's outward normal (at the marker's skeleton point) is reflected outwards; the
    tangential components stay, and on a convex body such a marker is outside. Other markers'
    offsets are returned unchanged.
    """
    if not np.any(offsets):
        return offsets
    q0 = model.neutral()                         # identity body pose: body frame = world
    unit = model.scale * scale

    def positions(o):
        return model.marker_positions(q0, lengths=lengths, scale=scale, offsets=o / unit)

    axes = np.asarray(model.body_semi_axes, float) * unit

    def inside(p):
        return np.sum((p / axes) ** 2, axis=-1) < 1.0

    at = positions(offsets)
    bad = inside(at)
    if not bad.any():
        return offsets
    base = positions(np.zeros_like(offsets))
    frame = model.marker_rotations(q0, scale=scale)               # segment -> body frame
    normal_body = base / axes**2
    normal = np.einsum("mji,mj->mi", frame, normal_body)          # into segment frames
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    along = np.sum(offsets * normal, axis=-1)
    out = offsets.copy()
    flip = bad & (along < 0)
    out[flip] -= 2 * along[flip, None] * normal[flip]
    return out


def add_outliers(observed_uv, rate: float, *, swap_fraction: float, size, rng):
    """Turn a fraction ``rate`` of the observations into gross errors.

    ``round(rate * n)`` of the ``n`` observed (finite) entries are chosen at random. A fraction
    ``swap_fraction`` of them is placed on the observed position of the nearest other marker
    observed in the same view (a click on the wrong dot; an entry with no other marker in its
    view is displaced instead); the rest are displaced by a log-uniform distance in
    :data:`OUTLIER_DISPLACEMENT_PX` in a uniformly random direction, clipped to the image.

    Parameters
    ----------
    observed_uv : (F, C, M, 2) array_like
        Observations, px, NaN where none.
    rate : float
        Fraction of the observations to corrupt, in [0, 1].
    swap_fraction : float, keyword-only
    size : (int, int), keyword-only
        Image (width, height), px.
    rng : numpy.random.Generator or int, keyword-only

    Returns
    -------
    uv : (F, C, M, 2) ndarray
        The observations with the outliers.
    flag : (F, C, M) int8 ndarray
        :class:`batbench.schema.Outlier` of every entry.
    """
    gen = np.random.default_rng(rng)
    clean = np.asarray(observed_uv, dtype=float)
    uv = clean.copy()
    flag = np.zeros(clean.shape[:-1], dtype=np.int8)
    observed = np.flatnonzero(np.isfinite(clean).all(-1))
    n_out = int(round(rate * observed.size))
    if n_out == 0:
        return uv, flag
    chosen = np.sort(gen.choice(observed, size=n_out, replace=False))
    f, c, m = np.unravel_index(chosen, flag.shape)
    low, high = np.log(OUTLIER_DISPLACEMENT_PX)
    distance = np.exp(gen.uniform(low, high, n_out))
    angle = gen.uniform(0, 2 * np.pi, n_out)
    swap = gen.random(n_out) < swap_fraction
    # nearest other marker observed in the same view
    view = clean[f, c]                                           # (n_out, M, 2)
    gap = np.linalg.norm(view - clean[f, c, m][:, None, :], axis=-1)
    gap[np.arange(n_out), m] = np.inf
    gap = np.where(np.isfinite(gap), gap, np.inf)
    neighbour = np.argmin(gap, axis=1)
    swap &= np.isfinite(gap[np.arange(n_out), neighbour])
    moved = clean[f, c, m] + distance[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    w, h = size
    moved = np.clip(moved, -0.5, [w - 0.5, h - 0.5])
    uv[f, c, m] = np.where(swap[:, None], clean[f, c, neighbour], moved)
    flag[f, c, m] = np.where(swap, int(Outlier.SWAPPED), int(Outlier.DISPLACED))
    return uv, flag


@dataclass(frozen=True)
class SimulationPlan:
    """What :func:`simulate` renders, before rendering: model, flight, rig and noise seeds.

    Attributes
    ----------
    config : SimulationConfig
    model : ArticulatedModel
    flight : Flight
        Poses ``q (n_frames, n_q)`` and the realised flight configuration.
    rig : CameraRig
        The true rig, that renders; ``calibration.rig`` is the one written.
    render_seed, observation_seed, click_seed, outlier_seed : numpy.random.SeedSequence
        Seeds of the sensor noise (per frame: ``render_frames(..., rng=render_seed)``), of the
        observation noise and misses, of the clicks and of the outliers.
    animal : TrueAnimal
        The animal filmed (bone lengths, marker offsets, skin sliding).
    calibration : CalibrationPerturbation
        The calibration written and its realised reprojection RMS against ``rig``.
    marker_xyz : (n_frames, n_marker, 3) ndarray
        True world marker positions, m.
    observed : tuple of int
        Model-marker indices of the observed markers (``config.markers``; all by default).
    appearance_seed : numpy.random.SeedSequence
        Seed of the backdrops and dots of realistic images (:func:`make_appearance`).
    """

    config: SimulationConfig
    model: object
    flight: object
    rig: object
    render_seed: np.random.SeedSequence
    observation_seed: np.random.SeedSequence
    click_seed: np.random.SeedSequence
    outlier_seed: np.random.SeedSequence = None
    animal: TrueAnimal = None
    calibration: CalibrationPerturbation = None
    marker_xyz: np.ndarray = None
    observed: tuple = ()
    appearance_seed: np.random.SeedSequence = None


def _observed_markers(model, names) -> tuple[int, ...]:
    """Indices of the marker ``names`` in ``model`` (all when empty); unknown ones: an error."""
    if not names:
        return tuple(range(model.n_marker))
    unknown = [n for n in names if n not in model.marker_names]
    if unknown:
        raise SimulationConfigError(
            f"markers {unknown} are not markers of model {model.name!r}; valid names are "
            f"{', '.join(model.marker_names)}")
    return tuple(model.marker_names.index(n) for n in names)


def prepare(config: SimulationConfig | None = None) -> SimulationPlan:
    """Flight, true animal and rigs of a simulation, deterministic in ``config.seed`` (no
    rendering).

    ``SeedSequence(config.seed)`` has nine children: flight variation, camera placement, sensor
    noise, observation noise, clicks, the true animal, the calibration error, the outliers and
    the image appearance (the first five as before these options, so flights without them are
    unchanged). The rig frames every marker of every frame of the true animal.
    """
    config = SimulationConfig() if config is None else config
    model = load(config.model)
    observed = _observed_markers(model, config.markers)
    (s_flight, s_rig, s_render, s_obs, s_click, s_animal, s_calib, s_outlier,
     s_appearance) = np.random.SeedSequence(config.seed).spawn(9)
    flight = wingbeat(model, config.n_frames, config=config.flight,
                      rng=np.random.default_rng(s_flight) if config.vary else None)
    animal = draw_animal(model, config.n_frames, fps=flight.config.fps, config=config,
                         rng=np.random.default_rng(s_animal))
    marker_xyz = animal.marker_positions(flight.q)
    rig = corridor_rig(marker_xyz, n_camera=config.n_camera,
                       size=config.size, distance=config.camera_distance,
                       distortion=config.distortion, rng=np.random.default_rng(s_rig))
    calibration = perturb_rig(rig, marker_xyz, config.calibration_error,
                              rng=np.random.default_rng(s_calib))
    return SimulationPlan(config=config, model=model, flight=flight, rig=rig,
                          render_seed=s_render, observation_seed=s_obs, click_seed=s_click,
                          outlier_seed=s_outlier, animal=animal, calibration=calibration,
                          marker_xyz=marker_xyz, observed=observed,
                          appearance_seed=s_appearance)


def _truth_attrs(config, calibration, outlier_fraction, observed_names) -> dict:
    """Global attributes of truth.nc that describe the true animal and the data's errors."""
    return {
        "animal_scale": float(config.animal_scale),
        "bone_length_sd": float(config.bone_length_sd),
        "marker_offset_sd": float(config.marker_offset_sd),
        "marker_drift_sd": float(config.marker_drift_sd),
        "marker_drift_time": float(config.marker_drift_time),
        "calibration_error": float(config.calibration_error),
        "calibration_rms_px": float(calibration.rms_px),
        "calibration_rms_px_per_camera": np.asarray(calibration.rms_px_per_camera, float),
        "outlier_rate": float(config.outlier_rate),
        "outlier_swap_fraction": float(config.outlier_swap_fraction),
        "outlier_fraction": float(outlier_fraction),
        "observed_markers": ",".join(observed_names),
    }


def _add_animal_truth(truth, model, animal: TrueAnimal, outlier):
    """truth.nc's variables of the true animal: lengths, offsets, sliding and outlier flags."""
    truth = truth.assign_coords({SEGMENT: np.asarray(model.segment_names, dtype=str)})
    truth["segment_length"] = ((SEGMENT,), np.asarray(animal.lengths, dtype=float))
    truth["marker_offset"] = (("marker", "xyz_axis"), np.asarray(animal.offsets, dtype=float))
    if animal.drift is not None:
        truth["marker_drift"] = (("frame", "marker", "xyz_axis"), animal.drift)
    truth["outlier"] = (("frame", "camera", "marker"), outlier.astype(np.int8))
    truth["outlier"].attrs.update(flag_values=np.array([int(o) for o in Outlier], np.int8),
                                  flag_meanings=OUTLIER_MEANINGS)
    return annotate(truth)


def simulate(out, config: SimulationConfig | None = None, *, overwrite: bool = False,
             progress: bool = False) -> Path:
    """Simulate a flight and write it as a sequence folder.

    Parameters
    ----------
    out : str or Path
        Folder to create.
    config : SimulationConfig, optional
    overwrite : bool, keyword-only
        Replace an existing folder (otherwise an existing non-empty ``out`` is an error).
    progress : bool, keyword-only
        Show a tqdm progress bar over the frames.

    Returns
    -------
    Path
        ``out``; open it with :func:`batbench.io.open_sequence`.
    """
    from tqdm.auto import tqdm

    config = SimulationConfig() if config is None else config
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise SequenceError(f"{out}: folder exists and is not empty (remove it or pass "
                            "overwrite=True / --overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    plan = prepare(config)
    model, flight, rig, animal = plan.model, plan.flight, plan.rig, plan.animal
    fps = flight.config.fps
    marker_xyz = plan.marker_xyz
    observed = list(plan.observed)
    observed_names = [model.marker_names[k] for k in observed]
    drawn = None
    if len(observed) < model.n_marker:
        drawn = np.zeros(model.n_marker, dtype=bool)
        drawn[observed] = True
    gen_obs = np.random.default_rng(plan.observation_seed)
    gen_click = np.random.default_rng(plan.click_seed)
    n_frames, n_cam, n_marker = config.n_frames, len(rig), model.n_marker
    names = list(rig.names)
    video_names = [f"{c}.mkv" if config.video == "mkv" else c for c in names]

    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        visible = np.zeros((n_frames, n_cam, n_marker), dtype=bool)
        uv = np.zeros((n_frames, n_cam, n_marker, 2))
        appearance = None
        if not config.render.plain:
            appearance = make_appearance(rig, n_marker, config=config.render,
                                         rng=np.random.default_rng(plan.appearance_seed))
        frames = render_frames(animal.model, flight.q, rig, config=config.render,
                               rng=plan.render_seed, scale=animal.scale, drawn=drawn,
                               marker_shift=animal.marker_shift(flight.q),
                               appearance=appearance)
        bar = tqdm(frames, total=n_frames, desc=f"simulate {out.name}", unit="frame",
                   disable=not progress)
        if config.video == "mkv":
            writers = [VideoWriter(tmp / v, fps=fps) for v in video_names]
            try:
                for f, rendered in enumerate(bar):
                    for k, w in enumerate(writers):
                        w.write(rendered.images[k])
                    visible[f], uv[f] = rendered.visible, rendered.uv
                for w in writers:
                    w.close()
            except BaseException:
                for w in writers:
                    w.abort()
                raise
        else:
            # PNG encoding releases the GIL: one thread per camera
            with ThreadPoolExecutor(max_workers=n_cam) as pool:
                for f, rendered in enumerate(bar):
                    jobs = [pool.submit(write_image_folder, tmp / v, [rendered.images[k]],
                                        start=f) for k, v in enumerate(video_names)]
                    visible[f], uv[f] = rendered.visible, rendered.uv
                    for job in jobs:
                        job.result()
        bar.close()

        frame_index = np.arange(n_frames)
        sim_table = _config_toml(config, flight.config)
        # noise and misses are drawn for every marker, then the subset kept, so a marker's
        # observations do not depend on which others are observed
        observed_uv, obs_sigma, source = simulate_observations(
            uv, visible, sigma=config.observation_sigma, miss_rate=config.miss_rate,
            rng=gen_obs)
        observed_uv, obs_sigma, source = (a[:, :, observed] for a in
                                          (observed_uv, obs_sigma, source))
        outlier = np.zeros((n_frames, n_cam, n_marker), dtype=np.int8)
        if config.outlier_rate > 0:
            observed_uv, outlier[:, :, observed] = add_outliers(
                observed_uv, config.outlier_rate, swap_fraction=config.outlier_swap_fraction,
                size=config.size, rng=np.random.default_rng(plan.outlier_seed))
        n_observations = int(np.isfinite(observed_uv).all(-1).sum())
        outlier_fraction = float((outlier > 0).sum() / max(n_observations, 1))
        calibration = plan.calibration
        sim_table["realised"] = {"calibration_rms_px": calibration.rms_px,
                                 "outlier_fraction": outlier_fraction}
        config_text = tomli_w.dumps({"simulation": sim_table})
        common = dict(frames=frame_index, fps=fps, cameras=names, model=model.name,
                      seed=int(config.seed), config=config_text)
        truth = truth_dataset(flight.q, np.degrees(model.joint_angles(flight.q)), marker_xyz,
                              uv, visible, dof_names=model.dof_names,
                              angle_names=model.angle_names, markers=model.marker_names,
                              **common, **_truth_attrs(config, calibration, outlier_fraction,
                                                       observed_names))
        truth = _add_animal_truth(truth, model, animal, outlier)
        obs = observations_dataset(observed_uv, obs_sigma, source,
                                   click_frame=config.click_frame, markers=observed_names,
                                   **common)
        cf = config.click_frame
        click_vis = visible[cf][:, observed]
        clicks = uv[cf] + gen_click.normal(0.0, config.click_sigma, size=uv[cf].shape)
        obs["click_uv"] = (("camera", "marker", "uv_axis"),
                           np.where(click_vis[..., None], clicks[:, observed], np.nan))
        obs["click_sigma"] = (("camera", "marker"),
                              np.where(click_vis, float(config.click_sigma), np.nan))
        obs = annotate(obs)

        metadata = {"source": "batbench simulate", "seed": int(config.seed)}
        if config.calibration_error > 0:
            # the rig that rendered, for whoever wants to separate the calibration's error
            write_calibration(rig, tmp / "calibration_true.toml",
                              metadata={**metadata, "note": "the true rig; calibration.toml "
                                        "is perturbed by calibration_error"})
            metadata["calibration_rms_px"] = calibration.rms_px
        write_calibration(calibration.rig, tmp / "calibration.toml", metadata=metadata)
        write_netcdf(truth, tmp / "truth.nc")
        write_netcdf(obs, tmp / "observations.nc")
        write_sequence_toml(tmp, name=config.name or out.name, fps=fps, model=model.name,
                            n_frames=n_frames, cameras=names, videos=video_names,
                            markers=observed_names, observations="observations.nc",
                            truth="truth.nc", extra={"simulation": sim_table})
        if out.exists():
            if not overwrite and any(out.iterdir()):
                raise SequenceError(f"{out}: folder appeared while simulating; not replaced")
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        tmp.chmod(0o755)
        for item in tmp.iterdir():
            if item.is_file():
                item.chmod(0o644)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
