"""The simulator against real bats (``benchmarks/sim_realism.py``): the measures checked on
synthetic truth, on the facts of the real data's README, and the simulator's defaults against
the real flights.

The real flights are read from ``../shared/realdata/brown_bat_3d`` (never copied into the
repository); those tests skip, saying why, where the folder is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from batbench.model import load
from batbench.sim import FlightConfig, wingbeat

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "brown_bat_3d"
MODEL = load("bat52")


@pytest.fixture(scope="module")
def sr(benchmarks):
    return benchmarks("sim_realism")


@pytest.fixture(scope="module")
def real(sr):
    if not REAL.is_dir():
        pytest.skip(f"real data not here: {REAL} is absent (it sits beside the repository)")
    flights = sr.real_flights(REAL)
    return flights, [sr.measure(f) for f in flights]


def _sim_flight(sr, config, n_frames=600):
    flight = wingbeat(MODEL, n_frames, config=config)
    xyz = MODEL.marker_positions(flight.q)
    names = list(MODEL.marker_names)
    return sr.Flight3D("test", config.fps,
                       {k: xyz[:, names.index(v)] for k, v in sr.SIM_NAMES.items()}), flight


# ------------------------------------------------------------------ the measures, on known truth
def test_lag_of_shifted_waves(sr):
    x = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    for shift in (-0.3, -0.05, 0.0, 0.12, 0.41):
        later = np.cos(x - 2 * np.pi * shift) + 0.3 * np.cos(2 * (x - 2 * np.pi * shift))
        assert sr._lag(np.cos(x) + 0.3 * np.cos(2 * x), later) == pytest.approx(shift, abs=2e-3)


def test_measures_of_a_classic_flight_are_its_settings(sr):
    """A classic flight: exactly 100 frames per wingbeat, no variation, rigid bones at the
    model's lengths."""
    flight3d, _ = _sim_flight(sr, FlightConfig.classic())
    m = sr.measure(flight3d)
    assert m["n_wingbeats"] == 4             # tops at frames 100 ... 500 (frame 0 is an edge)
    assert m["frequency_hz"] == pytest.approx(10.0, abs=0.01)
    assert m["period_cv"] < 1e-3 and m["amplitude_cv"] < 1e-3
    lengths = dict(zip(MODEL.segment_names, MODEL.default_lengths, strict=True))
    for bone, (_, _, segment) in sr.BONES.items():
        assert m["bone_cm"][bone] == pytest.approx(100 * lengths[segment], rel=1e-6), bone
        assert m["bone_sd_cm"][bone] < 1e-6, bone
    assert m["proportion"] == pytest.approx(sr.model_proportions(), rel=1e-6)


def test_span_of_a_sinusoid(sr):
    """The 5th-95th percentile span of ``A cos`` over whole cycles is ``2 A cos(0.05 pi)``."""
    t = np.arange(1000)
    assert sr._span(12.0 * np.cos(2 * np.pi * t / 100)) == pytest.approx(
        24.0 * np.cos(0.05 * np.pi), rel=1e-2)
    assert np.isnan(sr._span(np.full(1000, np.nan)))          # never seen: no span


def test_leg_measures_follow_the_knee(sr):
    """With the hip still, the knee's wave alone moves the rear-knee-ankle angle and the
    shank, not the knee's elevation (the femur does not move), and twice the knee amplitude
    moves the angle about twice as far."""
    def legs(knee_amplitude):
        waves = tuple((n, w if n != "knee_flexion" else w.__class__(40.0, (knee_amplitude,),
                                                                     w.peak))
                      for n, w in FlightConfig.classic().joint_waves)
        waves = tuple((n, w.__class__(w.mean) if n.startswith("hip") else w) for n, w in waves)
        flight3d, _ = _sim_flight(sr, FlightConfig.classic(joint_waves=waves), 300)
        return sr.measure(flight3d)["span_deg"]
    small, large = legs(8.0), legs(16.0)
    assert small["knee_elevation"] < 0.5 and large["knee_elevation"] < 0.5
    assert small["knee"] > 5.0 and small["shank_elevation"] > 5.0
    assert large["knee"] == pytest.approx(2 * small["knee"], rel=0.15)
    assert large["shank_elevation"] == pytest.approx(2 * small["shank_elevation"], rel=0.15)


def test_measured_variation_follows_the_config(sr):
    periods, amplitudes = [], []
    for seed in range(6):
        flight3d, _ = _sim_flight(sr, FlightConfig(period_cv=0.05, amplitude_cv=0.08,
                                                   cycle_seed=seed), 1500)
        m = sr.measure(flight3d)
        periods.append(m["period_cv"])
        amplitudes.append(m["amplitude_cv"])
    # about 13 wingbeats each: the CVs scatter, their mean is near the settings
    assert 0.035 < np.mean(periods) < 0.065
    assert 0.04 < np.mean(amplitudes) < 0.1


# ------------------------------------------------------------------ the real data's facts
def test_real_bone_distances_are_the_readme_facts(real):
    """README: forearm 6.23 cm sd 0.15 cm (flight 01); mean distances over flights 01-04:
    shoulder-elbow 3.5-3.7, elbow-wrist 6.2-6.3, wrist-mcp3 3.75-3.80, mcp3-ip3 2.86-2.89,
    ip3-t3 3.20-3.23, wrist-mcp5 3.80-3.86, knee-ankle 2.94 (flight 03). To the README's
    rounding: flight 03's forearm is 6.32 cm (in both file versions), flight 01's humerus
    3.49-3.51 cm."""
    _, results = real
    first = results[0]
    assert first["bone_cm"]["forearm"] == pytest.approx(6.23, abs=0.01)
    assert first["bone_sd_cm"]["forearm"] == pytest.approx(0.15, abs=0.01)
    facts = {"humerus": (3.5, 3.7), "forearm": (6.2, 6.3), "d3_metacarpal": (3.75, 3.80),
             "d3_phalanx1": (2.86, 2.89), "d3_phalanx2": (3.20, 3.23),
             "d5_metacarpal": (3.80, 3.86)}
    for bone, (lo, hi) in facts.items():
        for r in results:
            # the Willis files have a few frames more or less per marker than the Riskin ones
            assert lo - 0.03 <= r["bone_cm"][bone] <= hi + 0.03, (bone, r["flight"])
    assert results[2]["bone_cm"]["tibia"] == pytest.approx(2.94, abs=0.02)


def test_real_files_have_y_up_not_down(sr, real):
    """The evidence for reading the files with y up (sim_realism.Y_UP_EVIDENCE)."""
    flights, results = real
    for f in sr.real_flights(REAL, y_up=False):
        # with the README's y-down the shoulder sits under the (ventral) sternum marker
        assert np.nanmean(f.xyz["shoulder"][:, 2] - f.xyz["front"][:, 2]) < -0.008, f.name
    for f, r in zip(flights, results, strict=True):
        assert np.nanmean(f.xyz["shoulder"][:, 2] - f.xyz["front"][:, 2]) > 0.008, f.name
        assert r["d5_downstroke_fraction"] > 0.5, f.name        # downstroke the longer
        # the wing folds in the upstroke: the elbow extends last after the top of the stroke
        if np.isfinite(r["lag_cycles"]["elbow"]):             # flight 03: wrist gaps
            assert 0.05 < r["lag_cycles"]["elbow"] < 0.3, f.name


# ------------------------------------------------------------------ the simulator's defaults
def _mean(results, *path):
    return float(np.nanmean([_pick(r, path) for r in results]))


def _pick(r, path):
    for key in path:
        r = r[key]
    return r


@pytest.fixture(scope="module")
def simulated(sr):
    return ([sr.measure(sr.simulated_flight(s, 600)) for s in (1, 2, 3)],
            [sr.measure(sr.simulated_flight(s, 600, classic=True)) for s in (1, 2, 3)])


@pytest.mark.parametrize("path, tolerance", [
    (("period_cv",), 0.025),
    (("amplitude_cv",), 0.05),
    (("downstroke_fraction",), 0.05),
    (("range_deg", "humerus_elevation"), 10.0),
    (("range_deg", "wrist_elevation"), 10.0),
    (("range_deg", "elbow"), 10.0),
    (("range_deg", "wrist"), 10.0),
    (("mean_deg", "elbow"), 10.0),
    (("mean_deg", "wrist"), 10.0),
    (("lag_cycles", "elbow"), 0.05),
    (("lag_cycles", "wrist"), 0.05),
    (("span_deg", "knee"), 8.0),
    (("span_deg", "knee_elevation"), 6.0),
    (("span_deg", "shank_elevation"), 8.0),
    (("span_deg", "ankle_elevation"), 8.0),
    (("lag_cycles", "knee_elevation"), 0.1),
    (("lag_cycles", "ankle_elevation"), 0.1),
])
def test_default_simulator_is_near_the_real_bats(real, simulated, path, tolerance):
    """Defaults within ``tolerance`` of the real flights' mean, on measures where the classic
    simulator was not, or was and still is (never further)."""
    _, results = real
    new, classic = simulated
    target = _mean(results, *path)
    assert abs(_mean(new, *path) - target) <= tolerance
    assert abs(_mean(new, *path) - target) <= abs(_mean(classic, *path) - target) + 0.5 * tolerance
