"""A wingbeat generator for articulated bat models: smooth joint trajectories ``q(t)``.

Every joint angle is a short Fourier series (two or three harmonics) of one *wingbeat phase*
``theta(t)``, the same for all joints, so the motion is periodic, smooth (C-infinity) and keeps
the proximal-to-distal timing of real bats. Phase 0 is the top of the stroke (wings up, start of
the downstroke); ``theta = pi`` is the bottom. The downstroke takes a fraction
:attr:`FlightConfig.downstroke_fraction` of the cycle through a smooth periodic time warp.

Sources of the figures (all APPROXIMATE; round numbers, not fits to one animal):

* wingbeat frequency about 8–11 Hz and flight speeds 2–5 m/s for *Cynopterus brachyotis* in a
  flight corridor or wind tunnel: Riskin et al. (2008, J. R. Soc. Interface), Hubel et al.
  (2010, J. Exp. Biol.; 2012, J. Exp. Biol.).
* shoulder (humeral) elevation amplitude of roughly ±40–60° with the downstroke a little longer
  than half the cycle (0.5–0.6): Hubel et al. (2010), Riskin et al. (2008).
* the wing flexes on the upstroke (elbow, then wrist, then the digits, each lagging its parent by
  a few percent of the cycle) and extends late in the upstroke / early in the downstroke; the
  digits camber the hand-wing ventrally: Swartz et al. (1996, 2006), Riskin et al. (2008).
* body heave of a few millimetres, body pitched nose-up 10–25° in slow forward flight, and the
  hind limbs moving with the plagiopatagium: Hubel et al. (2010), Riskin et al. (2008),
  Cheney et al. (2014, J. R. Soc. Interface) for the legs.

Wingbeat-to-wingbeat variation (issue 11): real bats do not flap as exact sinusoids. Each
wingbeat ``k`` (from one top of the stroke to the next) has its own period ``P0 (1 + c z_k)``
and its own gain ``1 + c_a y_k`` on the oscillation of the wing joints, with ``z_k, y_k``
independent standard normal draws (clipped at +-3) from :attr:`FlightConfig.cycle_seed`. The
values are blended across each top of the stroke with a C2 smoothstep over +-:data:`_BLEND` of
a wingbeat, so the motion stays smooth (C2); the blending is compensated so that the periods and
the mean gains of successive wingbeats have the coefficients of variation
:attr:`FlightConfig.period_cv` and :attr:`FlightConfig.amplitude_cv`. The defaults are measured
on real *C. brachyotis* flights (``benchmarks/sim_realism.py``; the README's "Simulator
realism"). :meth:`FlightConfig.classic` gives the simulator as it was before issue 11: exact
sinusoids, the former joint table, the same seeds giving the same flights as then.

Body attitude uses the model's Euler angles (``batbench.model.rotations``: intrinsic yaw, pitch,
roll; world z up). With z up a positive pitch tips the nose *down*, so a nose-up attitude is a
negative ``body_pitch``; :class:`FlightConfig` speaks of ``pitch_up_deg`` (nose-up positive) to
avoid that trap.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from batbench.errors import InputError
from batbench.model.rotations import euler_to_quat

__all__ = [
    "JointWave",
    "FlightConfig",
    "Flight",
    "MANOEUVRES",
    "DEFAULT_JOINT_WAVES",
    "wingbeat",
    "vary_config",
    "wingbeat_phase",
    "wingbeat_cycles",
    "stroke_gain",
    "CLASSIC_JOINT_WAVES",
]

MANOEUVRES = ("roll", "turn", "pitch_up")
_FOLD = 1.5 * np.pi          # phase of maximum wing folding: mid-upstroke
_LAG = 2 * np.pi * 0.05      # proximal -> distal lag per level of the chain: 5% of a cycle
_BLEND = 0.25                # half-width (wingbeats) of the blend between successive wingbeats
# Integral of the quintic smoothstep over [0, 1/2]; a wingbeat's mean of the blended per-wingbeat
# values leaks this share (times 2 _BLEND) to each neighbour (see _cycle_spread).
_SMOOTHSTEP_HALF_INTEGRAL = 0.078125


@dataclass(frozen=True)
class JointWave:
    """One joint angle as a Fourier series of the wingbeat phase.

    ``angle(theta) = mean + sum_h amplitude[h] * cos((h + 1) * (theta - peak[h]))`` (degrees).

    Attributes
    ----------
    mean : float
        Mean angle over a wingbeat, degrees.
    amplitude : tuple of float
        Amplitude of harmonic 1, 2, ..., degrees.
    peak : tuple of float
        Phase (radians of the wingbeat phase) at which each harmonic peaks.
    """

    mean: float
    amplitude: tuple[float, ...] = ()
    peak: tuple[float, ...] = ()

    def __post_init__(self):
        if len(self.amplitude) != len(self.peak):
            raise InputError(f"JointWave needs one peak phase per amplitude; got "
                             f"{len(self.amplitude)} amplitudes and {len(self.peak)} peaks")

    def __call__(self, theta) -> np.ndarray:
        """Angle in degrees at wingbeat phases ``theta (...)`` (radians)."""
        theta = np.asarray(theta, dtype=float)
        out = np.full(theta.shape, float(self.mean))
        for h, (a, p) in enumerate(zip(self.amplitude, self.peak, strict=True)):
            out = out + a * np.cos((h + 1) * (theta - p))
        return out


def _fold(mean, amp, level, *, second=0.0):
    """A joint that flexes towards mid-upstroke, ``level`` steps down the chain (lagged)."""
    peak = _FOLD + level * _LAG
    if second:
        return JointWave(mean, (amp, second), (peak, peak / 2))
    return JointWave(mean, (amp,), (peak,))


# The wing and leg motion of one side before issue 11 (degrees; APPROXIMATE, see the module
# docstring): FlightConfig.classic() uses it.
# Names are the side joint names of bat52 (bat52.toml documents every sign convention).
CLASSIC_JOINT_WAVES: tuple[tuple[str, JointWave], ...] = (
    # humerus: up at theta=0, down at pi; forward at the bottom; leading edge down mid-downstroke
    ("shoulder_elevation", JointWave(8.0, (50.0, 5.0), (0.0, 0.0))),
    ("shoulder_protraction", JointWave(5.0, (18.0,), (np.pi,))),
    ("shoulder_pronation", JointWave(5.0, (18.0,), (0.5 * np.pi,))),
    # wing folding on the upstroke, proximal -> distal lag
    ("elbow_flexion", _fold(22.0, 22.0, 0)),
    ("wrist_flexion", _fold(28.0, 28.0, 1, second=4.0)),
    ("wrist_abduction", _fold(8.0, 6.0, 1)),
    ("thumb_flexion", JointWave(15.0, (5.0,), (_FOLD,))),
    ("thumb_abduction", JointWave(0.0)),
    ("d3_mcp_flexion", _fold(10.0, 9.0, 2)),
    ("d3_mcp_abduction", JointWave(0.0, (3.0,), (_FOLD + 2 * _LAG,))),
    ("d3_pip_flexion", _fold(12.0, 10.0, 3)),
    ("d4_cmc_abduction", JointWave(-4.0, (8.0,), (_FOLD + _LAG - np.pi,))),
    ("d4_cmc_flexion", _fold(8.0, 6.0, 2)),
    ("d4_mcp_flexion", _fold(12.0, 9.0, 3)),
    ("d4_pip_flexion", _fold(10.0, 8.0, 4)),
    ("d5_cmc_abduction", JointWave(-4.0, (10.0,), (_FOLD + _LAG - np.pi,))),
    ("d5_cmc_flexion", _fold(10.0, 8.0, 2)),
    ("d5_mcp_flexion", _fold(12.0, 9.0, 3)),
    ("d5_pip_flexion", _fold(10.0, 8.0, 4)),
    # hind limb, moved by the plagiopatagium: ventral in the downstroke
    ("hip_flexion", JointWave(10.0, (12.0,), (0.5 * np.pi + _LAG,))),
    ("hip_abduction", JointWave(10.0, (5.0,), (np.pi,))),
    ("hip_rotation", JointWave(0.0, (5.0,), (0.5 * np.pi,))),
    ("knee_flexion", JointWave(20.0, (10.0,), (_FOLD,))),
)



# Default wing and leg motion of one side (degrees): CLASSIC_JOINT_WAVES with the shoulder,
# elbow and wrist fitted to four real C. brachyotis flights (`python benchmarks/sim_realism.py
# --fit classic`: least squares on the ranges, means and lags of the humerus, wrist and
# wingtip elevations and of the elbow, wrist and hand angles, measured from 3D markers;
# README, "Simulator realism"; the optimum is a flat valley and this is one point of it,
# rounded). Against the classic table the humerus swings half as far (the real
# humerus-marker elevation spans 43 degrees, the classic one 92) with more pronation, so that
# the wrist still spans the real 75 degrees; the elbow and wrist are 40 degrees more flexed on
# average (real elbow angle 83 degrees, classic 124) and the elbow extends earlier (lag 0.16
# wingbeat behind the humerus, classic 0.25). The digits' table was left as it was: bat52's
# hand is 1.6 times the real one's relative to the forearm, so fitting the digits to the
# wingtip would bend them to make up for the model's proportions.
# The legs (hip flexion and abduction, knee flexion) are fitted the same way to the legs'
# spans over a flight and their timing (`python benchmarks/sim_realism.py --fit-legs`; the
# real data has no hip marker, so the means stay but the knee's, raised so that it never
# reaches its 0 limit): the classic legs swung 6-13 degrees (rear-knee-ankle angle, knee,
# shank and ankle elevations) where the real ones swing 17-57, and 0.2 wingbeat early; a leg
# that barely moves also hides its own geometry from personalisation (the hip's centre and
# the femur's length are seen through the arc of the knee and ankle markers).
_ELBOW_FOLD = 4.19           # phase of maximum elbow flexion (classic: _FOLD = 4.71)
_WRIST_FOLD = 5.00           # phase of maximum wrist flexion (classic: _FOLD + _LAG = 5.03)
DEFAULT_JOINT_WAVES: tuple[tuple[str, JointWave], ...] = tuple(
    (name, {"shoulder_elevation": JointWave(29.0, (24.0, 2.4), (0.0, 0.0)),
            "shoulder_protraction": JointWave(-4.0, (24.5,), (1.96,)),
            "shoulder_pronation": JointWave(-5.0, (30.0,), (3.32,)),
            "elbow_flexion": JointWave(66.0, (24.0,), (_ELBOW_FOLD,)),
            "wrist_flexion": JointWave(63.0, (30.0, 4.0), (_WRIST_FOLD, _WRIST_FOLD / 2)),
            "hip_flexion": JointWave(10.0, (24.0,), (2.8,)),
            "hip_abduction": JointWave(10.0, (24.0,), (2.1,)),
            "knee_flexion": JointWave(40.0, (26.0,), (4.57,)),
            }.get(name, wave))
    for name, wave in CLASSIC_JOINT_WAVES)

@dataclass(frozen=True)
class FlightConfig:
    """Parameters of a simulated flight (frozen; vary it with :func:`vary_config`).

    Attributes
    ----------
    fps : float
        Frame rate, frames per second.
    frequency : float
        Mean wingbeat frequency, Hz (default 9 Hz: 111 frames per wingbeat at 1000 fps, as in
        the real flights of ``brown_bat_3d`` if those were filmed at 1000 fps; classic 10 Hz).
    downstroke_fraction : float
        Fraction of the cycle spent in the downstroke of the shoulder elevation (0.35–0.65;
        default 0.51, which puts the wrist's lowest point at 0.56 of the wingbeat as in the
        real flights; classic 0.55).
    start_phase : float
        Wingbeat phase at frame 0, radians (0 = top of the stroke).
    speed : float
        Forward flight speed along the corridor (world +x), m/s.
    center : tuple of float
        World position (m) of the body at the middle frame of a straight flight.
    heading_deg : float
        Initial heading in the horizontal plane, degrees from world +x towards +y.
    pitch_up_deg : float
        Mean nose-up body pitch, degrees (stored as a negative model ``body_pitch``).
    pitch_oscillation_deg : float
        Wingbeat-synchronous body pitch amplitude, degrees (nose-up in the upstroke).
    heave : float
        Vertical body oscillation amplitude, m (highest at the end of the downstroke).
    surge : float
        Fore-aft body oscillation amplitude, m.
    amplitude_scale : float
        Factor on every wing joint's oscillation (1 = the table of
        :data:`DEFAULT_JOINT_WAVES`).
    asymmetry_deg : float
        Right-minus-left shoulder elevation amplitude, degrees (a small natural asymmetry).
    manoeuvres : tuple of str
        Any of :data:`MANOEUVRES`: ``"roll"`` (a roll of ``roll_deg`` and back, with the wings
        beating asymmetrically), ``"turn"`` (a banked turn of ``turn_deg``), ``"pitch_up"``
        (nose-up by ``pitch_up_manoeuvre_deg``, braking, wings raised, as before landing).
    roll_deg, turn_deg, pitch_up_manoeuvre_deg : float
        Sizes of the manoeuvres, degrees.
    period_cv : float
        Coefficient of variation of the wingbeat period from one wingbeat to the next (0 =
        every wingbeat lasts ``1 / frequency``). Default 0.05: in four real flights of
        *C. brachyotis* the periods between tops of the stroke vary by 0.03-0.08 (mean 0.066,
        3-4 periods a flight, ``benchmarks/sim_realism.py``), and simulated flights with 0.05
        measure 0.067 the same way (locating a top costs a frame or two).
    amplitude_cv : float
        Coefficient of variation, from one wingbeat to the next, of a gain on the oscillation
        of the wing joints (shoulder, elbow, wrist), the same on both sides. Default 0.10: the
        range of the hand's (d5 mcp's) elevation varies from wingbeat to wingbeat by 0.07-0.16
        (mean 0.11) in three real flights of three to four wingbeats; measured the same way,
        simulated flights with 0.10 vary by about 0.08 (a range straddles the gains of two
        wingbeats).
    cycle_seed : int
        Seed of the per-wingbeat draws (:func:`vary_config` draws a new one).
    joint_waves : tuple of (str, JointWave)
        Motion of every side joint angle of the model.
    """

    fps: float = 1000.0
    frequency: float = 9.0
    downstroke_fraction: float = 0.51
    start_phase: float = 0.0
    speed: float = 3.0
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    pitch_up_deg: float = 15.0
    pitch_oscillation_deg: float = 4.0
    heave: float = 0.004
    surge: float = 0.002
    amplitude_scale: float = 1.0
    asymmetry_deg: float = 0.0
    manoeuvres: tuple[str, ...] = ()
    roll_deg: float = 35.0
    turn_deg: float = 40.0
    pitch_up_manoeuvre_deg: float = 30.0
    period_cv: float = 0.05
    amplitude_cv: float = 0.10
    cycle_seed: int = 0
    joint_waves: tuple[tuple[str, JointWave], ...] = field(default=DEFAULT_JOINT_WAVES,
                                                           repr=False)

    def __post_init__(self):
        object.__setattr__(self, "manoeuvres", tuple(self.manoeuvres))
        unknown = [m for m in self.manoeuvres if m not in MANOEUVRES]
        if unknown:
            raise InputError(f"unknown manoeuvre(s) {unknown}; choose from {MANOEUVRES}")
        if not 0.35 <= self.downstroke_fraction <= 0.65:
            raise InputError(f"downstroke_fraction must lie in [0.35, 0.65]; got "
                             f"{self.downstroke_fraction}")
        if not (self.fps > 0 and self.frequency > 0):
            raise InputError(f"fps and frequency must be positive; got {self.fps}, "
                             f"{self.frequency}")
        if self.frequency > self.fps / 8:
            raise InputError(f"a wingbeat of {self.frequency} Hz at {self.fps} fps has fewer "
                             "than 8 frames: raise fps or lower the frequency")
        if not (0 <= self.period_cv <= 0.2 and 0 <= self.amplitude_cv <= 0.2):
            raise InputError(f"period_cv and amplitude_cv must lie in [0, 0.2]; got "
                             f"{self.period_cv}, {self.amplitude_cv}")
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "cycle_seed", int(self.cycle_seed))

    @classmethod
    def classic(cls, **changes) -> FlightConfig:
        """The simulator's flight before issue 11: exact sinusoids, the former joint table.

        With :func:`vary_config` (any seed) it gives the very poses it gave then, e.g. the
        bundled ``data_samples/sample_flight`` (seed 7). ``changes`` override fields.
        """
        old = dict(frequency=10.0, downstroke_fraction=0.55, period_cv=0.0, amplitude_cv=0.0,
                   joint_waves=CLASSIC_JOINT_WAVES)
        return cls(**{**old, **changes})


@dataclass(frozen=True)
class Flight:
    """A simulated flight.

    Attributes
    ----------
    q : (n_frame, n_q) ndarray
        Poses (body position m, unit quaternion, joint angles rad) in the model's ``dof_names``.
    time : (n_frame,) ndarray
        Seconds since frame 0.
    phase : (n_frame,) ndarray
        Wingbeat phase, radians, unwrapped (0 = top of the first stroke).
    config : FlightConfig
        The configuration that produced it (after :func:`vary_config`).
    """

    q: np.ndarray
    time: np.ndarray
    phase: np.ndarray
    config: FlightConfig


def _smoothstep_integral(u):
    """Integral of :func:`_smoothstep` from 0 to ``u`` (``u - 1/2`` beyond 1, 0 below 0)."""
    v = np.clip(u, 0.0, 1.0)
    return v ** 4 * (v * (v - 3) + 2.5) + np.maximum(u - 1.0, 0.0)


def _cycle_spread(cv: float) -> float:
    """Spread of the per-wingbeat draws that gives wingbeat means of coefficient ``cv``.

    A wingbeat's mean of the blended values is ``(1 - 2 L) z_k + L (z_(k-1) + z_(k+1))`` with
    ``L = 2 _BLEND * 0.078125`` (the smoothstep's share on each side of a top), so its standard
    deviation is ``sqrt((1 - 2 L)^2 + 2 L^2)`` times that of the draws.
    """
    leak = 2 * _BLEND * _SMOOTHSTEP_HALF_INTEGRAL
    return cv / np.sqrt((1 - 2 * leak) ** 2 + 2 * leak ** 2)


class _PerWingbeat:
    """A value per wingbeat, blended across the tops of the stroke (C2): ``g(s)`` and its
    integral ``G(s)`` from ``first`` over the cycle count ``s`` (wingbeat ``j`` spans
    ``[j, j + 1)``).

    Parameters
    ----------
    values : (n,) ndarray
        Values of wingbeats ``first, first + 1, ...``.
    first : int
    """

    def __init__(self, values, first):
        self.values = np.asarray(values, dtype=float)
        self.first = int(first)

    def _parts(self, s):
        # Only the nearest top of the stroke blends (_BLEND < 1/2): O(n) in the frames
        rel = np.asarray(s, dtype=float) - self.first
        n = self.values.size
        index = np.clip(np.floor(rel), 0, n - 1).astype(int)
        top = np.clip(np.round(rel), 1, max(n - 1, 1)).astype(int)
        step = np.diff(self.values, prepend=self.values[:1])[top] if n > 1 else 0.0 * rel
        u = (rel - top + _BLEND) / (2 * _BLEND)
        return rel, index, top, step, u

    def __call__(self, s):
        """``g(s)``: the blended value at cycle counts ``s (...)``."""
        rel, index, top, step, u = self._parts(s)
        return self.values[index] + step * (_smoothstep(u) - (rel >= top))

    def integral(self, s):
        """``G(s) = integral of g from first to s`` (closed form), at ``s (...)``."""
        rel, index, top, step, u = self._parts(s)
        before = np.concatenate([[0.0], np.cumsum(self.values)])[index]
        whole = before + self.values[index] * (rel - index)
        return whole + step * (2 * _BLEND * _smoothstep_integral(u) - np.maximum(rel - top, 0.0))


def _per_wingbeat_draws(config: FlightConfig, time):
    """Per-wingbeat period and gain draws covering ``time (n,)``: two :class:`_PerWingbeat`.

    Wingbeat ``j`` always gets the same draws, however long the flight (a longer flight
    starts as a shorter one does).
    """
    s0 = config.start_phase / (2 * np.pi)
    first = int(np.floor(s0)) - 1
    span = float(np.max(time, initial=0.0)) * config.frequency
    n = int(np.ceil(span / (1 - 3 * _cycle_spread(config.period_cv)))) + 4
    draws = np.clip(np.random.default_rng(config.cycle_seed).standard_normal((n, 2)), -3, 3)
    period = _PerWingbeat(_cycle_spread(config.period_cv) * draws[:, 0], first)
    gain = _PerWingbeat(_cycle_spread(config.amplitude_cv) * draws[:, 1], first)
    return period, gain


def wingbeat_cycles(time, config: FlightConfig) -> np.ndarray:
    """Cycle count ``s (...)`` (wingbeats since phase 0; integers are tops of the stroke).

    Without variation ``s = frequency t + start_phase / 2 pi``. With
    :attr:`~FlightConfig.period_cv`, ``dt/ds = (1 + p(s)) / frequency`` with ``p`` the blended
    per-wingbeat period deviation, so ``t(s)`` has a closed form; it is inverted by Newton's
    method (``t`` is increasing: ``1 + p >= 0.25``), which leaves ``s(t)`` smooth.
    """
    time = np.asarray(time, dtype=float)
    s0 = config.start_phase / (2 * np.pi)
    if config.period_cv == 0:
        return time * config.frequency + s0
    period, _ = _per_wingbeat_draws(config, time)
    p0 = 1.0 / config.frequency
    g0 = period.integral(s0)

    def t_of(s):
        return p0 * ((s - s0) + period.integral(s) - g0)

    s = time * config.frequency + s0
    for _ in range(60):
        step = (t_of(s) - time) / (p0 * (1.0 + period(s)))
        s = s - step
        if np.max(np.abs(step), initial=0.0) < 1e-13:
            break
    return s


def wingbeat_phase(time, config: FlightConfig) -> np.ndarray:
    """Wingbeat phase ``theta (...)`` (rad, unwrapped) at times ``time (...)`` (s).

    A smooth periodic warp ``theta = 2 pi s + b (1 - cos 2 pi s)`` of the cycle count ``s``
    (:func:`wingbeat_cycles`) puts the bottom of the stroke (``theta = pi``) at a fraction
    ``downstroke_fraction`` of each wingbeat.
    """
    s = wingbeat_cycles(time, config)
    d = config.downstroke_fraction
    b = 0.0 if abs(d - 0.5) < 1e-12 else (np.pi - 2 * np.pi * d) / (1 - np.cos(2 * np.pi * d))
    return 2 * np.pi * s + b * (1 - np.cos(2 * np.pi * s))


def stroke_gain(time, config: FlightConfig) -> np.ndarray:
    """Gain ``(...)`` on the wing joints' oscillation at times ``time (...)`` (1 = none).

    One value per wingbeat of coefficient of variation :attr:`~FlightConfig.amplitude_cv`,
    blended across the tops of the stroke.
    """
    time = np.asarray(time, dtype=float)
    if config.amplitude_cv == 0:
        return np.ones(time.shape)
    _, gain = _per_wingbeat_draws(config, time)
    return 1.0 + gain(wingbeat_cycles(time, config))


def vary_config(config: FlightConfig, rng) -> FlightConfig:
    """A copy of ``config`` with natural variation drawn from ``rng`` (Generator or seed).

    Varies frequency (±8%), speed (±15%), downstroke fraction (±0.03), start phase (uniform),
    amplitude (±8%), mean pitch (±3°), heave (±25%) and a left/right asymmetry (±3°), and
    draws a new :attr:`~FlightConfig.cycle_seed` for the wingbeat-to-wingbeat variation. The
    spreads are approximate ones between flights of one species, not measured ones. The cycle
    seed is drawn after everything else, so that the other fields are those of before it
    existed (:meth:`FlightConfig.classic` flights are unchanged).
    """
    rng = np.random.default_rng(rng)
    u = rng.uniform(-1.0, 1.0, size=7)
    return replace(
        config,
        frequency=config.frequency * (1 + 0.08 * u[0]),
        speed=config.speed * (1 + 0.15 * u[1]),
        downstroke_fraction=float(np.clip(config.downstroke_fraction + 0.03 * u[2], 0.35, 0.65)),
        start_phase=float(rng.uniform(0, 2 * np.pi)),
        amplitude_scale=config.amplitude_scale * (1 + 0.08 * u[3]),
        pitch_up_deg=config.pitch_up_deg + 3.0 * u[4],
        heave=config.heave * (1 + 0.25 * u[5]),
        asymmetry_deg=config.asymmetry_deg + 3.0 * u[6],
        cycle_seed=int(rng.integers(2**31)),
    )


def _smoothstep(x):
    """C2 ramp from 0 (x <= 0) to 1 (x >= 1): 6x^5 - 15x^4 + 10x^3."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6 * x - 15) + 10)


def _bump(x):
    """C2 bump: 0 outside (0, 1), 1 at x = 0.5."""
    return _smoothstep(2 * x) - _smoothstep(2 * x - 1)


def wingbeat(model, n_frames: int, *, config: FlightConfig | None = None, rng=None) -> Flight:
    """Simulate ``n_frames`` of flapping forward flight of ``model`` (bat52 joint names).

    Parameters
    ----------
    model : ArticulatedModel
        The articulated model; every joint named in ``config.joint_waves`` must exist on both
        sides, other joints stay at 0.
    n_frames : int
        Number of frames (at ``config.fps``).
    config : FlightConfig, keyword-only
        Flight parameters (default ``FlightConfig()``).
    rng : numpy.random.Generator or int, keyword-only
        When given, ``config`` is first varied with :func:`vary_config`; ``None`` keeps it as is.

    Returns
    -------
    Flight
        ``q (n_frames, n_q)`` and the phase, times and the configuration used.

    Raises
    ------
    InputError
        When a joint of ``joint_waves`` is not in the model or the motion leaves a joint limit
        (naming the joint, the range reached and the limits).

    Examples
    --------
    >>> from batbench.model import load
    >>> flight = wingbeat(load("bat52"), 200)
    >>> flight.q.shape, round(1 / flight.config.frequency * flight.config.fps)
    ((200, 53), 111)
    """
    config = FlightConfig() if config is None else config
    if rng is not None:
        config = vary_config(config, rng)
    n_frames = int(n_frames)
    if n_frames < 1:
        raise InputError(f"n_frames must be at least 1; got {n_frames}")
    time = np.arange(n_frames) / config.fps
    duration = max(time[-1], 1.0 / config.fps)
    x = time / duration                                # 0 .. 1 over the sequence
    theta = wingbeat_phase(time, config)
    stroke = stroke_gain(time, config)                 # per-wingbeat amplitude of the wing
    q = np.zeros((n_frames, model.n_q))

    # ---- manoeuvre profiles (all smooth) ----
    roll = np.zeros(n_frames)
    yaw = np.full(n_frames, np.radians(config.heading_deg))
    pitch_extra = np.zeros(n_frames)
    speed = np.full(n_frames, config.speed)
    elevation_bias = np.zeros((2, n_frames))           # left, right, degrees
    amplitude_bias = np.zeros((2, n_frames))
    if "roll" in config.manoeuvres:
        b = _bump((x - 0.15) / 0.7)
        roll += np.radians(config.roll_deg) * b
        # rolling to the right (positive roll about the forward axis, right wing down):
        # the left wing beats harder and higher, the right wing less
        amplitude_bias += np.array([[8.0], [-8.0]]) * b
        elevation_bias += np.array([[4.0], [-4.0]]) * b
    if "turn" in config.manoeuvres:
        ramp = _smoothstep((x - 0.1) / 0.8)
        yaw += np.radians(config.turn_deg) * ramp
        bank = _bump((x - 0.1) / 0.8)
        # a left turn (positive yaw) banks left: negative roll about the forward axis
        roll -= np.radians(0.5 * config.turn_deg) * bank
        amplitude_bias += np.array([[-5.0], [5.0]]) * bank
    if "pitch_up" in config.manoeuvres:
        ramp = _smoothstep((x - 0.5) / 0.5)
        pitch_extra += np.radians(config.pitch_up_manoeuvre_deg) * ramp
        speed *= 1 - 0.5 * ramp
        elevation_bias += 10.0 * ramp
        amplitude_bias -= 10.0 * ramp

    # ---- body attitude and path ----
    pitch_up = (np.radians(config.pitch_up_deg) + pitch_extra
                + np.radians(config.pitch_oscillation_deg) * np.cos(theta - _FOLD))
    q[:, 3:7] = euler_to_quat(np.stack([roll, -pitch_up, yaw], axis=-1))
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n_frames)], axis=-1)
    velocity = speed[:, None] * heading
    steps = 0.5 * (velocity[1:] + velocity[:-1]) / config.fps
    path = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    path -= path[(n_frames - 1) // 2] if n_frames % 2 else 0.5 * (path[n_frames // 2 - 1]
                                                                  + path[n_frames // 2])
    oscillation = (config.heave * np.cos(theta - np.pi))[:, None] * np.array([0.0, 0, 1.0])
    oscillation += (config.surge * np.cos(theta - 0.5 * np.pi))[:, None] * heading
    q[:, :3] = np.asarray(config.center) + path + oscillation

    # ---- joints ----
    n_body = 7
    side_names = model.side_dof_names
    wing = {"shoulder_elevation", "shoulder_protraction", "shoulder_pronation", "elbow_flexion",
            "wrist_flexion"}
    for si in range(len(model.sides)):
        sign = -0.5 if si == 0 else 0.5
        for name, wave in config.joint_waves:
            if name not in side_names:
                raise InputError(f"joint {name!r} of the flight configuration is not a joint of "
                                 f"model {model.name!r}; joints are {side_names}")
            scale = config.amplitude_scale
            mean = wave.mean
            amplitude = np.asarray(wave.amplitude, dtype=float)
            if name in wing:
                amplitude = amplitude * scale
            oscillating = JointWave(0.0, tuple(amplitude), wave.peak)(theta)
            if name in wing and config.amplitude_cv:
                oscillating = stroke * oscillating
            angle = mean + oscillating
            if name == "shoulder_elevation":
                gain = 1 + (sign * config.asymmetry_deg + amplitude_bias[si]) / max(
                    amplitude[0], 1e-9)
                angle = mean + elevation_bias[si] + gain * oscillating
            q[:, n_body + si * len(side_names) + side_names.index(name)] = np.radians(angle)

    _check_limits(model, q)
    return Flight(q=q, time=time, phase=theta, config=config)


def _check_limits(model, q) -> None:
    lo, hi = model.limits[7:, 0], model.limits[7:, 1]
    angles = q[:, 7:]
    bad = np.flatnonzero((angles.min(axis=0) < lo) | (angles.max(axis=0) > hi))
    if bad.size:
        k = bad[0]
        name = model.joint_names[k]
        raise InputError(
            f"the simulated {name} spans [{np.degrees(angles[:, k].min()):.1f}, "
            f"{np.degrees(angles[:, k].max()):.1f}] degrees, outside its limits "
            f"[{np.degrees(lo[k]):.0f}, {np.degrees(hi[k]):.0f}]: lower the amplitudes or the "
            "manoeuvre sizes of the FlightConfig")
