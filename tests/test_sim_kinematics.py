"""Wingbeat kinematics: shapes, joint limits, smoothness, frequency, timing of the folding,
wingbeat-to-wingbeat variation and the classic (pre-issue-11) flights."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from batbench.errors import InputError
from batbench.model import load
from batbench.sim import FlightConfig, JointWave, vary_config, wingbeat, wingbeat_phase
from batbench.sim.kinematics import DEFAULT_JOINT_WAVES, stroke_gain, wingbeat_cycles

MODEL = load("bat52")
SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"


def _angle(flight, name):
    return np.degrees(flight.q[:, MODEL.dof_index(name)])


@pytest.mark.parametrize("manoeuvres", [(), ("roll",), ("turn",), ("pitch_up",),
                                        ("roll", "turn", "pitch_up")])
@pytest.mark.parametrize("seed", [None, 0, 7, 123])
def test_within_joint_limits_and_unit_quaternion(manoeuvres, seed):
    flight = wingbeat(MODEL, 300, config=FlightConfig(manoeuvres=manoeuvres), rng=seed)
    assert flight.q.shape == (300, MODEL.n_q)
    lo, hi = MODEL.limits[7:, 0], MODEL.limits[7:, 1]
    assert np.all(flight.q[:, 7:] >= lo) and np.all(flight.q[:, 7:] <= hi)
    np.testing.assert_allclose(np.linalg.norm(flight.q[:, 3:7], axis=1), 1.0, atol=1e-12)
    assert np.all(np.isfinite(flight.q))


def test_leaving_a_limit_is_an_error_naming_the_joint():
    big = FlightConfig(amplitude_scale=3.0)
    with pytest.raises(InputError, match="shoulder_elevation"):
        wingbeat(MODEL, 200, config=big)


def test_flapping_frequency_and_amplitude():
    flight = wingbeat(MODEL, 2000)                    # 2 s at 1000 fps
    elev = _angle(flight, "left_shoulder_elevation")
    spectrum = np.abs(np.fft.rfft(elev - elev.mean()))
    freq = np.fft.rfftfreq(elev.size, 1 / flight.config.fps)
    assert freq[np.argmax(spectrum)] == pytest.approx(flight.config.frequency, abs=0.5)
    # half the peak-to-peak is the table's first two harmonics, give or take the per-wingbeat
    # gain (amplitude_cv 0.10: the draws are clipped at 3 sd, a gain of at most 1.33)
    a1, a2 = dict(DEFAULT_JOINT_WAVES)["shoulder_elevation"].amplitude
    amplitude = 0.5 * (elev.max() - elev.min())
    assert (a1 + a2) * 0.9 <= amplitude <= (a1 + a2) * 1.33


def test_classic_flights_are_exact_sinusoids():
    flight = wingbeat(MODEL, 1000, config=FlightConfig.classic())   # 10 Hz, no variation
    # 100 frames per wingbeat: one top of the stroke every 100 frames
    np.testing.assert_allclose(flight.phase[100::100] - flight.phase[:-100:100], 2 * np.pi)
    elev = _angle(flight, "left_shoulder_elevation")
    np.testing.assert_allclose(elev[100:], elev[:-100], atol=1e-9)
    assert 40 <= 0.5 * (elev.max() - elev.min()) <= 60


def test_classic_config_gives_the_flights_of_before_issue_11():
    """The bundled sample was simulated before the variation existed (seed 7)."""
    import xarray as xr

    from batbench.sim import SimulationConfig, prepare

    plan = prepare(SimulationConfig(seed=7, flight=FlightConfig.classic()))
    with xr.open_dataset(SAMPLE / "truth.nc") as truth:
        np.testing.assert_array_equal(plan.flight.q, truth.q.values)
    assert prepare(SimulationConfig(seed=7)).flight.config.cycle_seed != 0


def _periods(config, n_wingbeats):
    """Periods (s) of successive wingbeats: times at which the cycle count passes integers."""
    time = np.arange(int(1.2 * n_wingbeats * config.fps / config.frequency)) / config.fps
    s = wingbeat_cycles(time, config)
    assert np.all(np.diff(s) > 0)                     # time never runs backwards
    tops = np.interp(np.arange(np.ceil(s[0]), np.floor(s[-1]) + 1), s, time)
    return np.diff(tops), time, s


@pytest.mark.parametrize("cv", [0.03, 0.05, 0.1])
def test_successive_wingbeat_periods_vary_with_the_documented_cv(cv):
    config = FlightConfig(period_cv=cv, cycle_seed=11)
    periods, _, _ = _periods(config, 400)
    # 400 periods: the sample CV's standard error is about cv / sqrt(800), 4% of cv
    assert np.std(periods, ddof=1) / np.mean(periods) == pytest.approx(cv, rel=0.15)
    assert np.mean(periods) == pytest.approx(1 / config.frequency, rel=0.01)
    # each wingbeat its own draw: neighbours barely correlated (only the blend links them)
    assert abs(np.corrcoef(periods[1:], periods[:-1])[0, 1]) < 0.2


def test_tops_of_the_shoulder_elevation_follow_the_varied_periods():
    config = FlightConfig(cycle_seed=4)
    periods, time, s = _periods(config, 30)
    flight = wingbeat(MODEL, time.size, config=config)
    elev = _angle(flight, "left_shoulder_elevation")
    inner = np.flatnonzero((elev[1:-1] > elev[:-2]) & (elev[1:-1] >= elev[2:])) + 1
    # the gain changes across the top of the stroke, which moves its maximum by a frame or two
    np.testing.assert_allclose(np.diff(inner) / config.fps, periods[:inner.size - 1],
                               atol=4 / config.fps)
    assert np.ptp(np.diff(inner)) >= 5               # not one period repeated


def test_wingbeat_amplitudes_vary_with_the_documented_cv():
    config = FlightConfig(amplitude_cv=0.08, cycle_seed=5)
    _, time, s = _periods(config, 400)
    gain = stroke_gain(time, config)
    k = np.floor(s).astype(int)
    k -= k.min()
    mean_gain = (np.bincount(k, weights=gain) / np.bincount(k))[1:-1]   # whole wingbeats
    assert np.std(mean_gain, ddof=1) == pytest.approx(0.08, rel=0.15)
    assert np.mean(mean_gain) == pytest.approx(1.0, abs=0.01)
    # the wing joints' stroke follows the gain; the legs' does not
    flight = wingbeat(MODEL, 1000, config=config)
    classic = wingbeat(MODEL, 1000, config=replace(config, amplitude_cv=0.0))
    for joint, varies in (("elbow_flexion", True), ("knee_flexion", False)):
        ratio = _angle(flight, f"left_{joint}") - dict(config.joint_waves)[joint].mean
        base = _angle(classic, f"left_{joint}") - dict(config.joint_waves)[joint].mean
        assert np.allclose(ratio, base) != varies, joint


def test_variation_is_reproducible_and_starts_longer_flights_alike():
    config = FlightConfig(cycle_seed=9)
    a = wingbeat(MODEL, 300, config=config)
    b = wingbeat(MODEL, 600, config=config)
    # the body path is centred on the middle frame; attitude and joints must agree
    np.testing.assert_allclose(a.q[:, 3:], b.q[:300, 3:], rtol=0, atol=1e-12)
    c = wingbeat(MODEL, 300, config=FlightConfig(cycle_seed=10))
    assert not np.allclose(a.q, c.q)
    # vary_config draws a new cycle seed, so seeds give different wingbeat sequences
    assert vary_config(config, 1).cycle_seed != vary_config(config, 2).cycle_seed


def test_downstroke_fraction_from_the_time_warp():
    config = FlightConfig.classic(downstroke_fraction=0.6)     # the warp alone
    s = np.linspace(0, 1, 100001)
    theta = wingbeat_phase(s / config.frequency, config)
    assert s[np.argmin(np.abs(theta - np.pi))] == pytest.approx(0.6, abs=1e-3)
    assert np.all(np.diff(theta) > 0)                 # monotonic: time never runs backwards


def test_smooth_trajectories():
    flight = wingbeat(MODEL, 400, config=FlightConfig(manoeuvres=("roll", "turn", "pitch_up")),
                      rng=3)
    # sampled 100 frames per wingbeat, each difference order of a smooth signal shrinks by about
    # 2 pi / 100 (times the harmonic number); a jump or a kink would keep it near 1
    series = np.concatenate([flight.q[:, :3], flight.q[:, 7:]], axis=1)
    d1 = np.abs(np.diff(series, 1, axis=0)).max(axis=0)
    d3 = np.abs(np.diff(series, 3, axis=0)).max(axis=0)
    moving = d1 > 1e-6
    assert np.all(d3[moving] < 0.02 * d1[moving])


def test_wing_folds_on_the_upstroke_with_a_proximal_to_distal_lag():
    flight = wingbeat(MODEL, 400)
    theta = np.mod(flight.phase, 2 * np.pi)
    up = theta > np.pi
    for joint in ("elbow_flexion", "wrist_flexion", "d3_pip_flexion"):
        a = _angle(flight, f"left_{joint}")
        assert a[up].mean() > a[~up].mean() + 5, joint

    def peak_phase(name):
        a = _angle(flight, name)
        z = np.sum((a - a.mean()) * np.exp(1j * flight.phase))
        return np.angle(z)

    elbow, wrist, tip = (peak_phase(f"left_{j}") for j in ("elbow_flexion", "wrist_flexion",
                                                             "d3_pip_flexion"))
    assert 0 < np.mod(wrist - elbow, 2 * np.pi) < 1.0
    assert 0 < np.mod(tip - wrist, 2 * np.pi) < 1.5


def test_forward_flight_speed_and_body_oscillation():
    flight = wingbeat(MODEL, 300, rng=5)
    v = np.diff(flight.q[:, :3], axis=0) * flight.config.fps
    speed = np.linalg.norm(v[:, :2], axis=1).mean()
    assert 2.0 <= speed <= 5.0
    assert np.all(v[:, 0] > 0)                      # along the corridor, +x
    heave = flight.q[:, 2].max() - flight.q[:, 2].min()
    assert 0.002 < heave < 0.03


def test_rng_varies_and_is_reproducible():
    a = wingbeat(MODEL, 100, rng=1)
    b = wingbeat(MODEL, 100, rng=1)
    c = wingbeat(MODEL, 100, rng=2)
    np.testing.assert_array_equal(a.q, b.q)
    assert not np.allclose(a.q, c.q)
    assert a.config == vary_config(FlightConfig(), 1)
    assert 8 <= a.config.frequency <= 12


def test_joint_wave_and_config_validation():
    wave = JointWave(10.0, (5.0,), (0.0,))
    np.testing.assert_allclose(wave(np.array([0.0, np.pi])), [15.0, 5.0])
    with pytest.raises(InputError):
        JointWave(1.0, (1.0, 2.0), (0.0,))
    with pytest.raises(InputError, match="manoeuvre"):
        FlightConfig(manoeuvres=("loop",))
    with pytest.raises(InputError):
        FlightConfig(frequency=200.0)
    with pytest.raises(InputError, match="period_cv"):
        FlightConfig(period_cv=0.5)
    with pytest.raises(InputError, match="amplitude_cv"):
        FlightConfig(amplitude_cv=-0.1)
