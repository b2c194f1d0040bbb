"""The tracker in image mode (optical flow + eq. 9 fusion + Harris corners) on rendered frames.

A 40-frame flight rendered at 512 x 512 px: accuracy against the simulated truth, provenance of
every measurement, the three prediction modes, corrections (snap, record, save, rewind) and the
errors. The 240-frame accuracy runs are ``benchmarks/ablation.py`` and ``batbench demo``.
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from batbench import schema
from batbench.errors import InputError
from batbench.features import CornerConfig, FusionSource
from batbench.io import open_sequence, open_track
from batbench.schema import Source
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import Tracker
from batbench.tracker.images import ImageConfig, ImageEvidence

WING_AND_LEG = slice(3, None)     # angle axis: body roll/pitch/yaw first, then the joints
N_FRAMES = 40


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("images") / "seq"
    simulate(out, SimulationConfig(n_frames=N_FRAMES, seed=21, size=(512, 512)), progress=False)
    return open_sequence(out)


@pytest.fixture(scope="module")
def tracked(sequence):
    tracker = Tracker(sequence, mode="images")
    tracker.initialize()
    tracker.run(progress=False)
    return tracker, tracker.smooth()


def rms_error(ds, truth, skip=1):
    err = (ds.joint_angle.values[skip:, WING_AND_LEG]
           - truth.joint_angle.values[skip:, WING_AND_LEG])
    return float(np.sqrt(np.nanmean(err**2))), err


def test_image_mode_tracks_the_rendered_flight(tracked, sequence):
    tracker, smoothed = tracked
    truth = sequence.truth
    ds = tracker.ds
    assert ds.attrs["mode"] == "images"
    assert tomllib.loads(ds.attrs["evidence_config"])["prediction"] == "fused"
    assert bool(ds.q.notnull().all()) and int(ds.diverged.sum()) == 0
    rms_filter, err = rms_error(ds, truth)
    rms_smooth, _ = rms_error(smoothed, truth)
    # measured: 0.38 and 0.27 degrees
    assert rms_filter < 0.8, rms_filter
    assert rms_smooth < rms_filter
    assert np.nanmax(np.sqrt(np.nanmean(err**2, axis=0))) < 2.0
    z = np.abs(err / ds.joint_angle_std.values[1:, WING_AND_LEG])
    assert np.mean(z < 2) > 0.9


def test_corner_measurements_are_subpixel_and_cover_the_visible_markers(tracked, sequence):
    tracker, _ = tracked
    ds, truth = tracker.ds, sequence.truth
    corner = ds.observed_source.values[1:] == Source.CORNER
    error = np.linalg.norm(ds.observed_uv.values[1:] - truth.uv.values[1:], axis=-1)
    # measured: median 0.08 px, 95 % 0.32 px, none beyond 1.5 px
    assert np.median(error[corner]) < 0.3
    assert np.percentile(error[corner], 95) < 0.6 and error[corner].max() < 3
    # nearly every marker visible in the truth is measured; none hidden in the truth is
    truth_visible = truth.visible.values[1:].astype(bool)
    assert corner[truth_visible].mean() > 0.9
    assert not (corner & ~truth_visible).any()
    assert not (corner & ~ds.visible.values[1:].astype(bool)).any()


def test_provenance_of_every_measurement(tracked):
    tracker, _ = tracked
    ds = tracker.ds
    source = ds.observed_source.values
    measured = ds.observed_uv.notnull().all(schema.UV_AXIS).values
    # the initial clicks are the user's; then corners only (no flow fallback by default)
    assert set(np.unique(source[0][measured[0]])) == {Source.USER}
    assert set(np.unique(source[1:][measured[1:]])) == {Source.CORNER}
    assert (source[~measured] == Source.NONE).all()
    sigma = ds.observed_sigma.values[1:][measured[1:]]
    np.testing.assert_allclose(sigma, tracker.evidence.config.corners.measurement_sigma)


def test_flow_fallback_measurements_are_flagged_flow(sequence):
    # corners switched off (no dot is 255 gray levels above its window): only flow measures
    no_corners = CornerConfig(subpixel="harris", min_contrast=255)
    with_flow = Tracker(sequence, evidence=ImageEvidence(ImageConfig(corners=no_corners,
                                                                     flow_fallback=True)))
    with_flow.initialize()
    with_flow.run(stop=4, progress=False)
    ds = with_flow.ds
    measured = ds.observed_uv.notnull().all(schema.UV_AXIS).values[1:4]
    assert measured.sum() > 100
    assert set(np.unique(ds.observed_source.values[1:4][measured])) == {Source.FLOW}
    assert (ds.observed_sigma.values[1:4][measured] >= 1.0).all()   # FlowConfig.sigma_flow
    without = Tracker(sequence, evidence=ImageEvidence(ImageConfig(corners=no_corners)))
    without.initialize()
    without.run(stop=3, progress=False)
    assert without.ds.observed_uv[1:3].isnull().all()


@pytest.mark.parametrize("prediction", ["kalman", "flow"])
def test_ablation_modes_use_their_prediction_only(sequence, tracked, prediction):
    evidence = ImageEvidence(prediction=prediction)
    tracker = Tracker(sequence, evidence=evidence)
    tracker.initialize()
    tracker.run(stop=6, progress=False)
    fused = evidence.last["fused"]
    if prediction == "kalman":
        assert all(f is None for f in evidence.last["flow"])
        assert set(np.unique(fused.source)) <= {FusionSource.KALMAN}
    else:
        assert set(np.unique(fused.source)) <= {FusionSource.FLOW, FusionSource.NONE}
    # still tracking (on the whole flight the three modes give 0.4-0.6 degrees RMS)
    first = {"frame": slice(0, 6)}
    rms, _ = rms_error(tracker.ds.isel(first), sequence.truth.isel(first))
    assert rms < 1.5, rms
    # the first frames' Kalman predictions are wide: their gates overlap and the corner search
    # gives up on more markers (ambiguous) than with the fused prediction
    visible = sequence.truth.visible.values[1:6].astype(bool)
    measured = (tracker.ds.observed_source.values[1:6] == Source.CORNER)[visible].mean()
    fused_measured = (tracked[0].ds.observed_source.values[1:6] == Source.CORNER)[visible].mean()
    assert measured > 0.5
    if prediction == "kalman":
        assert fused_measured > measured + 0.1


def test_rewind_then_run_reproduces_the_image_track(sequence, tracked):
    tracker, _ = tracked
    again = Tracker(sequence, mode="images")
    again.initialize()
    again.run(stop=16, progress=False)
    again.rewind(8)
    again.run(stop=16, progress=False)
    np.testing.assert_allclose(again.ds.q.values[:16], tracker.ds.q.values[:16], rtol=0,
                               atol=1e-12)


def test_flow_pyramids_are_reused_between_frame_pairs(sequence, tracked):
    """With crop_flow on (the default), a frame's pyramid is built once for the two frame pairs
    it is in, whenever their boxes agree (it was built twice: the box was in the cache key,
    and every box differed); the flow is that of the whole images, bit for bit."""
    tracker, _ = tracked
    built, reused = tracker.evidence.pyramid_counts
    lookups = 2 * len(sequence.rig) * (N_FRAMES - 1)     # two pyramids per pair and camera
    assert built + reused <= lookups
    assert reused >= 0.25 * lookups, (built, reused)
    whole = Tracker(sequence, evidence=ImageEvidence(ImageConfig(crop_flow=False)))
    whole.initialize()
    whole.run(stop=12, progress=False)
    np.testing.assert_array_equal(whole.ds.observed_uv.values[:12],
                                  tracker.ds.observed_uv.values[:12])


CORRECTED = 10        # the frame corrected (left_d3_tip is visible in cam1 there)


def test_correction_snaps_is_recorded_saved_and_survives_rewind(sequence, tmp_path):
    t = Tracker(sequence, mode="images")
    t.initialize()
    t.run(stop=CORRECTED + 1, progress=False)
    m, c = t.model.marker_names.index("left_d3_tip"), 1
    before = t.ds.q.values[CORRECTED].copy()
    before_others = t.ds.observed_uv.values[CORRECTED].copy()
    truth_uv = sequence.truth.uv.sel(frame=CORRECTED, camera="cam1",
                                     marker="left_d3_tip").values
    assert sequence.truth.visible.sel(frame=CORRECTED, camera="cam1", marker="left_d3_tip")

    # a click 2.5 px off the dot snaps onto it (refinement re-run on the frame's image)
    t.correct("cam1", "left_d3_tip", truth_uv + [2.0, -1.5])
    snapped = t.ds.correction_uv.values[0]
    assert t.ds.correction_snapped.values.tolist() == [1]
    assert np.linalg.norm(snapped - truth_uv) < 0.5
    # a deliberate offset, not snapped, moves the estimate
    t.correct("cam1", "left_d3_tip", truth_uv + [4.0, -3.0], sigma=0.3, snap=False)
    after = t.ds.q.values[CORRECTED].copy()
    assert not np.allclose(before, after)
    ds = t.ds
    np.testing.assert_allclose(ds.observed_uv.values[CORRECTED, c, m], truth_uv + [4.0, -3.0])
    assert ds.observed_source.values[CORRECTED, c, m] == Source.USER
    others = np.ones(before_others.shape[:2], bool)
    others[c, m] = False
    np.testing.assert_array_equal(ds.observed_uv.values[CORRECTED][others],
                                  before_others[others])
    assert ds.correction_frame.values.tolist() == [CORRECTED, CORRECTED]
    assert ds.correction_snapped.values.tolist() == [1, 0]

    path = t.save(tmp_path / "track.nc")
    back = open_track(path)
    assert back.correction_marker.values.tolist() == ["left_d3_tip"] * 2
    np.testing.assert_allclose(back.correction_uv.values[1], truth_uv + [4.0, -3.0])
    assert back.attrs["mode"] == "images"

    t.rewind(CORRECTED - 4)
    assert t.ds.correction_frame.values.tolist() == [CORRECTED, CORRECTED]
    t.run(stop=CORRECTED + 1, progress=False)
    np.testing.assert_allclose(t.ds.q.values[CORRECTED], after, atol=1e-12)
    assert t.ds.observed_source.values[CORRECTED, c, m] == Source.USER


def test_snap_without_a_feature_keeps_the_click(sequence):
    t = Tracker(sequence, mode="images")
    t.initialize()
    t.run(stop=3, progress=False)
    t.correct("cam0", "left_wrist", [5.0, 5.0])          # an empty image corner
    assert t.ds.correction_snapped.values.tolist() == [0]
    np.testing.assert_allclose(t.ds.correction_uv.values[0], [5.0, 5.0])


def test_errors(sequence):
    with pytest.raises(InputError, match="prediction"):
        ImageConfig(prediction="optical")
    with pytest.raises(InputError, match="cached_frames"):
        ImageConfig(cached_frames=1)
    with pytest.raises(InputError, match="mode"):
        Tracker(sequence, mode="pixels")
    no_frames = Tracker(rig=sequence.rig, observations=sequence.observations, fps=sequence.fps,
                        evidence=ImageEvidence())
    no_frames.initialize()
    with pytest.raises(InputError, match="needs a sequence with frames"):
        no_frames.step()


def _dots(centres, size=100):
    v, u = np.mgrid[0:size, 0:size]
    image = np.full((size, size), 30.0)
    for cu, cv in centres:
        image += 200 * np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * 1.2**2))
    return np.clip(image, 0, 255).astype(np.uint8)


def test_a_wide_prediction_neither_blocks_nor_steals_from_narrow_ones():
    from batbench.features import CornerReason, refine_markers

    image = _dots([(20.3, 30.6), (28.7, 30.2), (85.0, 85.0)])
    uv = np.array([[20.0, 31.0], [27.0, 28.0], [84.0, 86.0]])
    cov = np.stack([0.25 * np.eye(2), 100.0 * np.eye(2), 100.0 * np.eye(2)])
    # in one pass, the 10 px marker's gate makes its 8 px neighbour ambiguous
    one_pass = refine_markers(image, uv, cov, config=ImageConfig().corners)
    assert one_pass.reason[0] == CornerReason.AMBIGUOUS
    evidence = ImageEvidence()
    limit = evidence.config.corners.max_half_window / evidence.config.corners.window_scale
    # the default limit between narrow and wide: marker 0 (sd 0.5 px) narrow, 1 and 2 wide
    assert evidence.config.wide_sigma is None and 0.5 < limit < 10
    m = evidence.refine_corners(image, uv, cov)
    assert m.found.tolist() == [True, True, True]
    np.testing.assert_allclose(m.uv, [[20.3, 30.6], [28.7, 30.2], [85.0, 85.0]], atol=0.2)
    # a wide prediction centred on a dot a narrow marker measured does not take it
    uv_steal = uv.copy()
    uv_steal[1] = [20.5, 30.5]
    m = evidence.refine_corners(image, uv_steal, cov)
    assert m.found[0] and not m.found[1] and m.reason[1] == CornerReason.AMBIGUOUS


def test_ablation_benchmark_fast_version(benchmarks, sequence, capsys):
    ablation = benchmarks("ablation")
    assert ablation.main(["--no-sample", "--seeds", "--sequence", str(sequence.path),
                          "--frames", "10", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    report = json.loads(out[-1])
    rows = {r["mode"]: r for r in report["results"]}
    assert list(rows) == ["kalman", "flow", "fused", "fused+fallback"]
    for r in rows.values():
        assert r["frames"] == 10
        assert r["corrections"] == r["lost"] + r["wrong"]
        assert r["filtered"]["rms"] > 0 and r["smoothed"]["worst_joint"]
    assert rows["fused"]["filtered"]["rms"] < 1.5 and rows["fused"]["corrections"] == 0
    assert rows["fused"]["flow_measurements"] == 0
    assert len(out) == 2 + 4 + 1                         # header, one row each, the JSON


def test_interaction_counts_lost_and_wrong_by_their_definitions(benchmarks, sequence):
    ablation = benchmarks("ablation")
    truth = sequence.truth.isel(frame=slice(0, 3))
    dims = ("frame", "camera", "marker")
    uv = truth.uv.transpose(*dims, "uv_axis").values.copy()
    visible = truth.visible.transpose(*dims).values.astype(bool)
    uv[~visible] = np.nan
    source = np.where(visible, Source.CORNER, Source.NONE).astype(np.int8)
    m = int(np.flatnonzero(visible[1].any(axis=0))[0])
    uv[1, :, m] = np.nan                       # frame 1: marker m measured in no camera
    source[1, :, m] = Source.NONE
    c = int(np.flatnonzero(visible[2, :, m])[0])
    uv[2, c, m] += [2.0, 2.5]                  # frame 2: 3.2 px off, used: wrong
    track = truth.assign(observed_uv=((*dims, "uv_axis"), uv),
                         observed_source=(dims, source))
    counts = ablation.interaction(track, truth)
    assert counts["lost"] == 1 and counts["wrong"] == 1 and counts["corrections"] == 2
    assert counts["lost_frame_fraction"] == 0.5           # frames 1 and 2 (0 is the clicks)


def test_pipeline_speed_benchmark_runs(benchmarks, capsys):
    from batbench.demo import SAMPLE

    if not (SAMPLE / "sequence.toml").is_file():
        pytest.skip(f"{SAMPLE} absent")
    assert benchmarks("pipeline_speed").main(["--frames", "4", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames_per_second"] > 0 and report["cameras"] == 4
    stages = report["breakdown_ms_per_frame"]
    for stage in ("read frames", "optical flow", "corners", "visibility", "update"):
        assert stages[stage] > 0


def test_a_correction_reuses_its_frames_flow_and_corners_exactly(sequence):
    def corrected(reuse):
        t = Tracker(sequence, mode="images")
        ev, measured = t.evidence, []
        compute = ev._measure
        ev._measure = lambda context: (measured.append(context.index), compute(context))[1]
        if not reuse:                        # nothing kept: every call measures
            measure = ev.measure
            ev.measure = lambda context: (setattr(ev, "_memo", None), measure(context))[1]
        t.initialize()
        t.run(stop=11, progress=False)
        measured.clear()
        for name in ("left_d3_tip", "left_wrist"):
            uv = sequence.truth.uv.sel(frame=10, camera="cam1", marker=name).values
            t.correct("cam1", name, uv + [0.7, -0.4])
        t.run(stop=14, progress=False)
        return t.ds, measured

    ds, measured = corrected(True)
    # the corrections re-ran frame 10 from its prediction without measuring it again; the
    # next frames were measured, once each
    assert measured == [11, 12, 13]
    plain, measured_plain = corrected(False)
    assert measured_plain == [10, 10, 11, 12, 13]
    for name, var in plain.data_vars.items():
        np.testing.assert_array_equal(ds[name].values, var.values, err_msg=name)
