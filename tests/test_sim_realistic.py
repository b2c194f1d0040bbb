"""Realistic images: lit textured backdrop, varied dots, motion blur, sensor noise at 12 bits."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest

from batbench.errors import InputError
from batbench.io import open_sequence
from batbench.model import load
from batbench.sim import (
    RenderConfig,
    SimulationConfig,
    corridor_rig,
    exposure_poses,
    interpolate_poses,
    make_appearance,
    render_frame,
    simulate,
    wingbeat,
)
from batbench.sim.render import _sensor

MODEL = load("bat52")
REAL = RenderConfig.realistic()


@pytest.fixture(scope="module")
def flight():
    return wingbeat(MODEL, 40, rng=5)


@pytest.fixture(scope="module")
def rig(flight):
    return corridor_rig(MODEL.marker_positions(flight.q), n_camera=2, size=(384, 384), rng=5)


@pytest.fixture(scope="module")
def appearance(rig):
    return make_appearance(rig, MODEL.n_marker, config=REAL, rng=2)


def test_plain_is_the_default_and_realistic_is_not():
    assert RenderConfig().plain
    assert not REAL.plain
    assert REAL.bit_depth == 12 and REAL.exposure == 0.5


@pytest.mark.parametrize(("changes", "match"), [
    ({"bit_depth": 6}, "bit_depth must be 8 to 16"),
    ({"exposure": 1.5}, "at most 1"),
    ({"exposure_samples": 0}, "exposure_samples must be >= 1"),
    ({"background_level": -1.0}, "background_level must be finite and >= 0"),
    ({"marker_size_range": (1.5, 1.0)}, "0 < low <= high"),
    ({"read_noise": float("nan")}, "read_noise must be finite"),
])
def test_bad_render_settings_are_specific_errors(changes, match):
    with pytest.raises(InputError, match=match):
        RenderConfig(**changes)


def test_interpolated_poses_pass_through_the_frames_and_follow_a_wingbeat(flight):
    q = flight.q
    np.testing.assert_allclose(interpolate_poses(q, np.arange(len(q))), q, atol=1e-12)
    # against the flight sampled twice as densely: the cubic between frames is within 1e-4 rad
    dense = wingbeat(MODEL, 2 * len(q) - 1,
                     config=replace(flight.config, fps=2 * flight.config.fps))
    half = interpolate_poses(q, np.arange(len(q) - 1) + 0.5)
    np.testing.assert_allclose(half[:, 7:], dense.q[1::2, 7:], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(half[:, 3:7], axis=-1), 1.0, atol=1e-12)
    sub = exposure_poses(q, REAL)
    assert sub.shape == (len(q), REAL.exposure_samples, MODEL.n_q)
    np.testing.assert_allclose(sub[:, REAL.exposure_samples // 2], q, atol=1e-12)
    assert exposure_poses(q, RenderConfig()) is None


def test_backdrop_is_lit_and_textured_and_dots_vary(appearance):
    back = appearance.background
    assert back.shape == (2, 384, 384)
    assert 0.6 * REAL.background_level < back.mean() < 1.3 * REAL.background_level
    assert back.std() > 0.15 * REAL.background_level
    low, high = REAL.marker_size_range
    sigma = appearance.marker_sigma / REAL.marker_sigma
    assert sigma.min() >= low and sigma.max() <= high and sigma.std() > 0.1
    contrast = appearance.marker_amplitude / REAL.marker_amplitude
    assert contrast.min() >= REAL.marker_contrast_range[0] and contrast.std() > 0.1


def test_sensor_noise_is_shot_plus_read_noise_and_unbiased():
    signal = np.full((200, 200), 80.0, dtype=np.float32)
    image = _sensor(signal, np.random.default_rng(0), REAL)
    assert image.dtype == np.uint8
    expected = np.sqrt(REAL.read_noise ** 2 + 80.0 / REAL.gain)
    assert image.std() == pytest.approx(np.sqrt(expected ** 2 + 1 / 12), rel=0.05)
    assert image.mean() == pytest.approx(80.0, abs=0.05)
    quiet = _sensor(signal + 0.3, None, replace(REAL, noise=False))
    np.testing.assert_array_equal(quiet, 80)


def _dot(model, q, rig, config, appearance, sub, m):
    """Noise-free image of marker ``m`` alone (dots minus the bare frame) in camera 0."""
    quiet = replace(config, noise=False)
    drawn = np.zeros(model.n_marker, bool)
    drawn[m] = True
    dots = render_frame(model, q, rig, config=quiet, appearance=appearance, exposure_q=sub,
                        drawn=drawn)
    bare = render_frame(model, q, rig, config=replace(quiet, markers=False),
                        appearance=appearance, exposure_q=sub)
    return dots, dots.images[0].astype(float) - bare.images[0]


def test_motion_blur_smears_a_fast_dot_along_its_path_around_the_true_position(
        flight, rig, appearance):
    m = MODEL.marker_names.index("left_d3_tip")
    f = int(np.argmax(np.linalg.norm(np.diff(MODEL.marker_positions(flight.q)[:, m], axis=0),
                                     axis=-1)[1:-1])) + 1          # the fastest frame
    sub = exposure_poses(flight.q, REAL)[f]
    sharp, still = _dot(MODEL, flight.q[f], rig, REAL, appearance, None, m)
    blurred, moving = _dot(MODEL, flight.q[f], rig, REAL, appearance, sub, m)
    assert sharp.visible[0, m] and blurred.visible[0, m]
    path = rig[0].project(MODEL.marker_positions(sub)[:, m])
    length = np.linalg.norm(path[-1] - path[0])
    assert length > 3                                          # px travelled in the exposure
    direction = (path[-1] - path[0]) / length

    def moments(image):
        v, u = np.mgrid[0:image.shape[0], 0:image.shape[1]]
        weight = np.clip(image, 0, None)
        centre = np.array([np.sum(weight * u), np.sum(weight * v)]) / weight.sum()
        along = (u - centre[0]) * direction[0] + (v - centre[1]) * direction[1]
        return centre, np.sqrt(np.sum(weight * along ** 2) / weight.sum())

    c_still, spread_still = moments(still)
    c_moving, spread_moving = moments(moving)
    true_uv = sharp.uv[0, m]
    assert np.linalg.norm(c_still - true_uv) < 0.3
    assert np.linalg.norm(c_moving - true_uv) < 0.1 * length + 0.3
    # the blurred dot is the mean of the dots at the exposure's sub-frame poses, so its variance
    # along the path grows by the variance of those positions along it (L^2 / 12 for a uniform
    # sweep; the wingtip accelerates, so the positions themselves are the oracle)
    along = (path - path.mean(0)) @ direction
    assert spread_moving ** 2 - spread_still ** 2 == pytest.approx(np.mean(along**2), rel=0.2)
    np.testing.assert_allclose(blurred.uv, sharp.uv)            # truth at the frame time


def test_realistic_flight_is_readable_and_records_its_settings(tmp_path):
    config = SimulationConfig(n_frames=3, n_camera=2, size=(256, 224), seed=6,
                              render=REAL)
    seq = open_sequence(simulate(tmp_path / "real", config))
    image = seq.frames("cam0", 1)
    assert image.dtype == np.uint8 and image.shape == (224, 256)
    assert np.mean(image) > 0.5 * REAL.background_level        # a lit backdrop, not black
    render = tomllib.loads((tmp_path / "real" / "sequence.toml").read_text())
    render = render["simulation"]["render"]
    assert render["bit_depth"] == 12 and render["exposure"] == 0.5
    assert render["marker_size_range"] == [0.7, 1.7]
    # the same seed gives the same images
    again = open_sequence(simulate(tmp_path / "again", config))
    np.testing.assert_array_equal(again.frames("cam1", 2), seq.frames("cam1", 2))


def test_image_realism_benchmark_fast_version(benchmarks, capsys):
    """The benchmark tracks both kinds of image; realistic dots are measured less precisely."""
    import json

    bench = benchmarks("image_realism")
    bench.main(["--seeds", "21", "--frames", "6", "--size", "512", "512", "--json"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    by = {r["kind"]: r for r in report["results"]}
    assert set(by) == {"plain", "realistic"}
    for r in by.values():
        assert r["frames"] == 6 and r["seed"] == 21
        assert 0 < r["filtered"]["rms"] < 5
        assert 0 < r["marker_mm"]["median"] <= r["marker_mm"]["p95"]
    assert by["realistic"]["corner_median_px"] > by["plain"]["corner_median_px"]
