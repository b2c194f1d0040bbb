"""Simulated animals unlike the model (issue 11): lengths, skin markers, calibration, outliers.

The truth variables are checked against what produced the observations: the animal rebuilt
from ``segment_length``, ``marker_offset`` and ``marker_drift`` alone gives the true markers;
those project through the true rig onto the true 2D; the written calibration misses them by the
requested RMS; the observations are the true 2D plus their noise except where ``outlier`` says.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest

from batbench.cli import main
from batbench.io import open_sequence, read_calibration
from batbench.model import load
from batbench.schema import Outlier
from batbench.sim import (
    RenderConfig,
    SimulationConfig,
    SimulationConfigError,
    perturb_rig,
    prepare,
    render_frame,
    simulate,
)
from batbench.sim.sequence import OUTLIER_DISPLACEMENT_PX, _smooth_noise

MODEL = load("bat52")
SIGMA = 0.5
MISMATCH = SimulationConfig(n_frames=30, n_camera=3, size=(384, 320), seed=19,
                            observation_sigma=SIGMA, bone_length_sd=0.08,
                            marker_offset_sd=0.003, marker_drift_sd=0.001,
                            calibration_error=1.5, outlier_rate=0.05, animal_scale=1.05)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    return open_sequence(simulate(tmp_path_factory.mktemp("mismatch") / "flight", MISMATCH))


@pytest.fixture(scope="module")
def truth(flight):
    return flight.truth


def _true_rig(flight):
    return read_calibration(flight.path / "calibration_true.toml")


# ------------------------------------------------------------------------------ truth
def test_truth_variables_have_units_names_and_dimensions(truth):
    expected = {"segment_length": (("segment",), "m"),
                "marker_offset": (("marker", "xyz_axis"), "m"),
                "marker_drift": (("frame", "marker", "xyz_axis"), "m"),
                "outlier": (("frame", "camera", "marker"), "1")}
    for name, (dims, units) in expected.items():
        assert truth[name].dims == dims
        assert truth[name].attrs["units"] == units
        assert truth[name].attrs["long_name"]
    assert list(truth.segment.values) == list(MODEL.segment_names)
    assert list(truth.outlier.attrs["flag_values"]) == [int(o) for o in Outlier]
    for key in ("bone_length_sd", "marker_offset_sd", "marker_drift_sd", "calibration_error",
                "calibration_rms_px", "outlier_rate", "outlier_fraction"):
        assert key in truth.attrs, key


def test_the_animal_rebuilt_from_the_truth_gives_the_true_markers(truth):
    """Oracle: lengths + offsets + drift of truth.nc, through the model, = truth marker_xyz.

    The body (ellipsoid, shoulder and hip attachments) is the model's times ``animal_scale``;
    the limbs' bones are ``segment_length`` and the offsets ``marker_offset`` (metres, the
    scale included in both).
    """
    q = truth.q.values
    scale = truth.attrs["animal_scale"]
    lengths = truth.segment_length.values
    offsets = truth.marker_offset.values + truth.marker_drift.values          # (F, M, 3)
    for f in (0, 13, len(q) - 1):
        animal = MODEL.personalised(lengths=lengths / scale, marker_offsets=offsets[f] / scale)
        np.testing.assert_allclose(animal.marker_positions(q[f], scale=scale),
                                   truth.marker_xyz.values[f], atol=1e-12)
    # and the bones of that animal have those lengths, the same on both sides
    animal = MODEL.personalised(lengths=lengths / scale)
    _, origins, tips = animal.forward_kinematics(q[5], scale=scale)
    measured = np.linalg.norm(tips - origins, axis=-1)                         # (side, seg)
    np.testing.assert_allclose(measured, np.broadcast_to(lengths, measured.shape), rtol=1e-10)


def test_lengths_and_offsets_are_drawn_with_the_requested_spread(truth):
    relative = truth.segment_length.values / (MODEL.default_lengths * MISMATCH.animal_scale) - 1
    assert 0.5 * MISMATCH.bone_length_sd < relative.std() < 1.6 * MISMATCH.bone_length_sd
    assert np.abs(relative).max() <= 3 * MISMATCH.bone_length_sd
    offsets = truth.marker_offset.values
    assert 0.75 * MISMATCH.marker_offset_sd < offsets.std() < 1.25 * MISMATCH.marker_offset_sd
    assert abs(offsets.mean()) < 0.3 * MISMATCH.marker_offset_sd


def test_no_skin_marker_is_drawn_under_the_skin():
    """Offsets that would put a marker inside the body (half of those of the body's and the
    shoulders' markers) are turned outwards; every other offset is the one drawn."""
    from batbench.sim.sequence import _on_the_skin, draw_animal

    config = replace(MISMATCH, marker_offset_sd=0.003)
    axes = MODEL.body_semi_axes * MODEL.scale * config.animal_scale
    inside_before = 0
    for seed in range(20):
        animal = draw_animal(MODEL, 5, fps=500.0, config=config, rng=seed)
        p = animal.model.marker_positions(MODEL.neutral(), scale=animal.scale)
        assert np.all(np.sum((p / axes) ** 2, axis=-1) >= 1.0), seed
        # the same draw without the rule: only the buried markers differ, by their normal part
        gen = np.random.default_rng(seed)
        z = gen.standard_normal(len(MODEL.segment_names))
        while np.any(np.abs(z) > 3):
            z[np.abs(z) > 3] = gen.standard_normal(int((np.abs(z) > 3).sum()))
        raw = config.marker_offset_sd * gen.standard_normal((MODEL.n_marker, 3))
        lengths = MODEL.default_lengths * (1 + config.bone_length_sd * z)
        raw_p = MODEL.marker_positions(MODEL.neutral(), lengths=lengths,
                                       scale=config.animal_scale,
                                       offsets=raw / (MODEL.scale * config.animal_scale))
        buried = np.sum((raw_p / axes) ** 2, axis=-1) < 1.0
        inside_before += buried.sum()
        np.testing.assert_array_equal(animal.offsets[~buried], raw[~buried])
        np.testing.assert_allclose(np.linalg.norm(animal.offsets, axis=-1),
                                   np.linalg.norm(raw, axis=-1), rtol=1e-9)   # a reflection
        np.testing.assert_array_equal(
            _on_the_skin(MODEL, lengths, config.animal_scale, raw), animal.offsets)
    assert inside_before > 10          # the rule had work to do (54 of 960 markers in 30 seeds)


def test_true_markers_project_through_the_true_rig_onto_the_true_2d(flight, truth):
    rig = _true_rig(flight)
    uv = rig.project(truth.marker_xyz.values)                                  # (F, C, M, 2)
    np.testing.assert_allclose(uv, truth.uv.values, atol=1e-6)


def test_the_written_calibration_misses_by_the_requested_rms(flight, truth):
    written = flight.rig.project(truth.marker_xyz.values)
    rms = np.sqrt(np.mean(np.sum((written - truth.uv.values) ** 2, axis=-1)))
    assert rms == pytest.approx(MISMATCH.calibration_error, rel=1e-6)
    assert truth.attrs["calibration_rms_px"] == pytest.approx(rms, rel=1e-9)
    # every camera errs, not one alone
    per_camera = np.sqrt(np.mean(np.sum((written - truth.uv.values) ** 2, -1), axis=(0, 2)))
    assert np.all(per_camera > 0.2 * MISMATCH.calibration_error)


def test_observations_are_the_true_2d_plus_noise_except_the_flagged_outliers(flight, truth):
    obs = flight.observations.uv.values
    true_uv = truth.uv.values
    flag = truth.outlier.values
    seen = np.isfinite(obs).all(-1)
    error = np.linalg.norm(obs - true_uv, axis=-1)
    clean = seen & (flag == Outlier.NONE)
    assert error[clean].max() < 6 * SIGMA
    assert np.std(obs[clean] - true_uv[clean]) == pytest.approx(SIGMA, rel=0.1)
    # the fraction asked for, of the observations actually made
    fraction = (flag > 0).sum() / seen.sum()
    assert fraction == pytest.approx(MISMATCH.outlier_rate, abs=1 / seen.sum())
    assert truth.attrs["outlier_fraction"] == pytest.approx(fraction)
    assert np.all(seen[flag > 0])
    displaced = flag == Outlier.DISPLACED
    low, high = OUTLIER_DISPLACEMENT_PX
    assert np.all(error[displaced] > low - 6 * SIGMA)
    assert np.all(error[displaced] < high + 6 * SIGMA)
    # a swapped observation sits on another marker's true position in that view
    swapped = np.argwhere(flag == Outlier.SWAPPED)
    assert 0 < len(swapped) < (flag > 0).sum()
    for f, c, m in swapped:
        gap = np.linalg.norm(true_uv[f, c] - obs[f, c, m], axis=-1)
        gap[m] = np.inf
        assert gap.min() < 6 * SIGMA


def test_skin_sliding_is_smooth_with_the_requested_spread():
    noise = _smooth_noise(4000, (3,), 20.0, np.random.default_rng(0))
    assert noise.std() == pytest.approx(1.0, rel=0.15)
    lag = lambda k: np.mean(noise[k:] * noise[:-k]) / noise.var()            # noqa: E731
    assert lag(1) > 0.99
    assert lag(80) < 0.3


def test_options_off_leave_the_animal_the_model():
    plan = prepare(SimulationConfig(n_frames=8, n_camera=2, size=(256, 256), seed=4))
    assert plan.animal.model is plan.model
    np.testing.assert_array_equal(plan.marker_xyz, MODEL.marker_positions(plan.flight.q,
                                                                          scale=1.0))
    np.testing.assert_array_equal(plan.animal.offsets, 0.0)
    np.testing.assert_array_equal(plan.animal.lengths, MODEL.default_lengths)
    assert plan.animal.drift is None
    assert plan.calibration.rig is plan.rig


def test_the_mismatch_does_not_change_the_flight_or_the_rig_seeds():
    base = prepare(SimulationConfig(n_frames=8, n_camera=2, size=(256, 256), seed=4))
    other = prepare(SimulationConfig(n_frames=8, n_camera=2, size=(256, 256), seed=4,
                                     marker_offset_sd=0.002))
    np.testing.assert_array_equal(base.flight.q, other.flight.q)
    # offsets alone leave the lengths as a flight with lengths would draw them
    both = prepare(SimulationConfig(n_frames=8, n_camera=2, size=(256, 256), seed=4,
                                    marker_offset_sd=0.002, bone_length_sd=0.05))
    np.testing.assert_array_equal(both.animal.offsets, other.animal.offsets)


# ------------------------------------------------------------------------------ calibration
@pytest.mark.parametrize("rms", [0.3, 4.0])
def test_perturb_rig_realises_the_rms_and_keeps_names_and_sizes(rms):
    plan = prepare(SimulationConfig(n_frames=10, n_camera=4, size=(512, 512), seed=8))
    result = perturb_rig(plan.rig, plan.marker_xyz, rms, rng=1)
    assert result.rig.names == plan.rig.names
    assert [c.size for c in result.rig] == [c.size for c in plan.rig]
    moved = result.rig.project(plan.marker_xyz) - plan.rig.project(plan.marker_xyz)
    assert np.sqrt(np.mean(np.sum(moved ** 2, -1))) == pytest.approx(rms, rel=1e-6)
    assert result.rms_px == pytest.approx(rms, rel=1e-6)
    np.testing.assert_allclose(np.sqrt(np.mean(result.rms_px_per_camera ** 2)), rms, rtol=1e-6)


# ------------------------------------------------------------------------------ marker subset
def test_marker_subset_via_the_command_line(tmp_path):
    names = ["left_wrist", "right_wrist", "left_d3_tip", "right_elbow"]
    out = tmp_path / "subset"
    assert main(["simulate", "--out", str(out), "--frames", "3", "--cameras", "2",
                 "--size", "256", "256", "--quiet", "--markers", ",".join(names),
                 "--outlier-rate", "0.1"]) == 0
    seq = open_sequence(out)
    assert list(seq.observations.marker.values) == names
    assert list(seq.observations.click_uv.marker.values) == names
    assert list(seq.marker_names) == names
    assert seq.truth.sizes["marker"] == MODEL.n_marker           # the truth keeps every marker
    assert seq.truth.attrs["observed_markers"] == ",".join(names)
    unobserved = [m for m in MODEL.marker_names if m not in names]
    assert not seq.truth.outlier.sel(marker=unobserved).values.any()
    table = tomllib.loads((out / "sequence.toml").read_text())["simulation"]
    assert table["markers"] == names and table["outlier_rate"] == 0.1


def test_only_the_observed_markers_are_painted():
    plan = prepare(SimulationConfig(n_frames=2, n_camera=2, size=(320, 320), seed=3))
    drawn = np.zeros(MODEL.n_marker, dtype=bool)
    drawn[[MODEL.marker_names.index("left_wrist"), MODEL.marker_names.index("right_wrist")]] = 1
    quiet = RenderConfig(noise=False)
    dots = render_frame(MODEL, plan.flight.q[0], plan.rig, config=quiet, drawn=drawn)
    bare = render_frame(MODEL, plan.flight.q[0], plan.rig,
                        config=replace(quiet, markers=False))
    diff = dots.images.astype(int) - bare.images.astype(int)
    for c in range(2):
        for m in range(MODEL.n_marker):
            u, v = np.round(dots.uv[c, m]).astype(int)
            if not dots.visible[c, m]:
                continue
            near = diff[c, max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
            if drawn[m]:
                assert near.max() > 50
            elif np.min(np.linalg.norm(dots.uv[c, drawn] - dots.uv[c, m], axis=-1)) > 8:
                assert near.max() == 0


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(("field", "value", "match"), [
    ("bone_length_sd", -0.1, "bone_length_sd must be >= 0"),
    ("bone_length_sd", 0.5, "bone_length_sd must be below 0.3"),
    ("bone_length_sd", float("nan"), "bone_length_sd must be finite"),
    ("marker_offset_sd", 3.0, r"metres \(3 mm is 0.003\)"),
    ("marker_drift_sd", float("inf"), "marker_drift_sd must be finite"),
    ("marker_drift_time", 0.0, "marker_drift_time must be > 0"),
    ("calibration_error", -1.0, "calibration_error must be >= 0"),
    ("outlier_rate", 0.7, "outlier_rate must be below 0.5"),
    ("outlier_swap_fraction", 1.5, "outlier_swap_fraction must be <= 1"),
    ("animal_scale", 0.0, "animal_scale must be > 0"),
    ("markers", "left_wrist,right_wrist", "not one string"),
    ("markers", ("left_wrist", "left_wrist"), "listed twice"),
])
def test_bad_settings_are_specific_errors(field, value, match):
    with pytest.raises(SimulationConfigError, match=match):
        SimulationConfig(**{field: value})


def test_unknown_markers_fail_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "never"
    with pytest.raises(SimulationConfigError, match="valid names are body_front, body_rear"):
        simulate(out, SimulationConfig(n_frames=2, markers=("left_wrist", "wingtip")))
    assert not out.exists()
    assert not list(tmp_path.iterdir())
    assert main(["simulate", "--out", str(out), "--frames", "2", "--quiet",
                 "--markers", "wingtip"]) == 2
    assert "'wingtip'" in capsys.readouterr().err
