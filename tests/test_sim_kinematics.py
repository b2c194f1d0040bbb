"""Wingbeat kinematics: shapes, joint limits, smoothness, frequency, timing of the folding."""

from __future__ import annotations

import numpy as np
import pytest

from batbench.errors import InputError
from batbench.model import load
from batbench.sim import FlightConfig, JointWave, vary_config, wingbeat, wingbeat_phase

MODEL = load("bat52")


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
    flight = wingbeat(MODEL, 1000)                    # 1 s at 1000 fps, 10 Hz
    elev = _angle(flight, "left_shoulder_elevation")
    spectrum = np.abs(np.fft.rfft(elev - elev.mean()))
    freq = np.fft.rfftfreq(elev.size, 1 / flight.config.fps)
    assert freq[np.argmax(spectrum)] == pytest.approx(10.0, abs=0.5)
    amplitude = 0.5 * (elev.max() - elev.min())
    assert 40 <= amplitude <= 60
    # 100 frames per wingbeat: one top of the stroke every 100 frames
    assert np.allclose(flight.phase[100] - flight.phase[0], 2 * np.pi)


def test_downstroke_fraction_from_the_time_warp():
    config = FlightConfig(downstroke_fraction=0.6)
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
