"""benchmarks/real_data.py: its hiding protocol and scoring on synthetic truth with known answers,
the DLTdv round trip it relies on, and one short end-to-end run on the shared real data.

The end-to-end run skips, saying why, where ../shared/realdata is absent. Its tracker rows may
be failure rows (today the tracker cannot initialise the body pose from one wing and trunk
markers, issue #11); the test asserts that such a failure is reported as a row with the error
message, and that the triangulation table is finite either way.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from batbench.cameras import camera_to_dlt, triangulate
from batbench.io import (
    load_dltdv_recording,
    save_track,
    write_dlt_coefficients,
    write_dltdv_points,
)
from batbench.sim import corridor_rig


@pytest.fixture(scope="module")
def real_data(benchmarks):
    return benchmarks("real_data")


def _runs(mask):
    """Lengths of the maximal runs of True in a 1D bool array."""
    padded = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return edges[1::2] - edges[::2]


# ------------------------------------------------------------------------------ protocol
def test_hiding_takes_a_quarter_in_separate_runs_of_5_to_30(real_data):
    available = np.ones((600, 3, 2), bool)
    available[100:140, 0, 0] = False                    # a real gap in one series
    hidden = real_data.hide_runs(available, rng=3)
    assert not np.any(hidden & ~available)
    fraction = hidden.sum(axis=0) / available.sum(axis=0)
    assert np.all(fraction >= 0.25) and np.all(fraction < 0.25 + 5 / 560), fraction
    for c in range(3):
        for m in range(2):
            if (c, m) == (0, 0):
                continue                                # runs there may be cut by the gap
            lengths = _runs(hidden[:, c, m])
            assert lengths.min() >= 5 and lengths.max() <= 30, lengths
    # reproducible, and another seed hides other frames
    np.testing.assert_array_equal(hidden, real_data.hide_runs(available, rng=3))
    assert not np.array_equal(hidden, real_data.hide_runs(available, rng=4))


def test_hiding_a_short_series_stops(real_data):
    available = np.zeros((40, 1), bool)
    available[:3] = True                                # 3 observations: hide at least 1
    hidden = real_data.hide_runs(available, rng=0)
    assert 1 <= hidden.sum() <= 3


def test_scores_have_known_answers(real_data):
    reference = np.zeros((5, 2, 3))
    reference[4, 1] = np.nan                            # no reference there: never scored
    estimate = reference.copy()
    estimate[:, 0, 0] = [0.001, 0.002, 0.003, np.nan, 0.004]   # marker a: errors 1 2 3 - 4 mm
    estimate[:, 1, 2] = -0.010                          # marker b: 10 mm everywhere
    hidden = np.zeros((5, 3, 2), bool)
    hidden[:, 1, 0] = True                              # a hidden in one view, every frame
    hidden[[0, 4], 2, 1] = True                         # b hidden at frames 0 and 4
    mask = real_data.hidden_points(hidden, reference)
    np.testing.assert_array_equal(mask, [[1, 1], [1, 0], [1, 0], [1, 0], [1, 0]])
    score = real_data.score_points(estimate, reference, mask, ["a", "b"])
    a, b = score["per_marker"]["a"], score["per_marker"]["b"]
    assert (a["n"], a["recovered"], a["median_mm"]) == (5, 0.8, pytest.approx(2.5))
    assert a["p95_mm"] == pytest.approx(np.percentile([1, 2, 3, 4], 95))
    assert (b["n"], b["recovered"], b["median_mm"]) == (1, 1.0, pytest.approx(10.0))
    assert score["overall"]["n"] == 6 and score["overall"]["recovered"] == pytest.approx(5 / 6)
    # coverage counts every reference point, hidden or not: 9 references, 8 estimated
    assert real_data.coverage(estimate, reference) == pytest.approx(8 / 9)
    empty = real_data.score_points(estimate, reference, np.zeros((5, 2), bool), ["a", "b"])
    assert empty["overall"] == {"n": 0, "recovered": None, "median_mm": None, "p95_mm": None}


def test_marker_distances_and_bone_rows(real_data):
    xyz = np.zeros((4, 2, 3))
    xyz[:, 1, 0] = [0.030, 0.032, 0.034, np.nan]
    d = real_data.marker_distances(xyz, ["shdR", "elbR"], real_data.BROWN_BONES)
    assert list(d) == ["humerus"] and d["humerus"]["n"] == 3
    assert d["humerus"]["mean_m"] == pytest.approx(0.032)
    from batbench.model import load
    model = load("bat52")
    note = real_data._bone_rows(None, d, model)
    assert "segment_length" in note["note"]
    rows = real_data._bone_rows({"right_humerus": 0.0336}, d, model)
    assert rows["humerus"]["relative_error"] == pytest.approx(0.05)
    assert rows["humerus"]["model_default_m"] == pytest.approx(0.036)


def test_a_track_file_is_scored_by_marker_name(real_data, tmp_path):
    """A track written to NetCDF comes back at the right frames and markers."""
    frames, markers = np.arange(2, 6), ["right_wrist", "sternum"]
    truth = np.random.default_rng(0).normal(size=(8, 2, 3))
    xyz = truth[frames] + [0.002, 0.0, 0.0]                    # 2 mm off, frames 2-5 only
    ds = xr.Dataset(
        {"q": (("frame", "dof"), np.zeros((4, 1))),
         "joint_angle": (("frame", "angle"), np.zeros((4, 1))),
         "marker_xyz": (("frame", "marker", "xyz_axis"), xyz),
         "diverged": (("frame",), np.array([0, 1, 0, 0], np.int8))},
        coords={"frame": frames, "marker": markers, "xyz_axis": ["x", "y", "z"]})
    save_track(ds, tmp_path / "t.nc")
    # landmark order differs from the track's marker order; one marker the track lacks
    est, extras, lengths = real_data.track_xyz(tmp_path / "t.nc",
                                               ["sternum", "right_wrist", "right_elbow"], 8)
    assert extras == {"frames_tracked": 4, "diverged": 1} and lengths is None
    np.testing.assert_allclose(est[frames, 0], xyz[:, 1])
    assert np.isnan(est[:2]).all() and np.isnan(est[:, 2]).all()
    run = real_data.TrackRun("ok", "batbench track ...", 0, 1.0, "wrote", tmp_path / "t.nc")
    reference = truth[:, ::-1]
    mask = np.ones((8, 2), bool)
    row, _ = real_data._tracker_rows(run, ["sternum", "right_wrist"], reference,
                                     {"hidden": mask}, 8, ["lmb", "wstR"])
    assert row["hidden"]["overall"]["recovered"] == 0.5
    assert row["hidden"]["overall"]["median_mm"] == pytest.approx(2.0)
    assert row["coverage"] == 0.5


def test_a_failing_track_command_is_a_row(real_data, tmp_path):
    run = real_data.run_track(["--points", tmp_path / "absent.csv", "--calibration",
                               tmp_path / "absent_dlt.csv", "--size", 64, 64, "--fps", 500],
                              tmp_path / "out.nc", timeout=120)
    assert run.status == "failed" and run.returncode == 2
    assert "error" in run.message and "absent" in run.message
    row, lengths = real_data._tracker_rows(run, [], None, {}, 0, [])
    assert row["status"] == "failed" and lengths is None


def test_the_dltdv_files_written_read_back_to_the_rig(tmp_path):
    """The convention the benchmark writes (DLTdv8: top-left, 1-based) is the one it reads."""
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-0.1, 0.1, size=(20, 3, 3)) + [0.0, 0.0, 1.0]
    rig = corridor_rig(xyz, n_camera=4, size=(1024, 1024), rng=2)
    uv = rig.project(xyz)                                       # (frame, camera, marker, 2)
    write_dltdv_points(tmp_path / "xy.csv", ["a", "b", "c"], uv, origin="top-left",
                       index_base=1)
    write_dlt_coefficients(tmp_path / "dlt.csv", np.stack(
        [camera_to_dlt(c, origin="top-left", index_base=1) for c in rig.cameras]))
    rec = load_dltdv_recording(tmp_path / "xy.csv", tmp_path / "dlt.csv", origin="top-left",
                               size=(1024, 1024))
    obs = rec.observations["uv"].transpose("frame", "camera", "marker", "uv_axis").values
    np.testing.assert_allclose(obs, uv, atol=1e-6)              # %.6f in the file
    np.testing.assert_allclose(triangulate(rec.rig, obs), xyz, atol=1e-6)



def test_a_calibration_error_is_in_the_coefficients_written_only(real_data, tmp_path):
    """--calibration-error: the same pixels and hiding, coefficients that many px RMS off."""
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-0.1, 0.1, size=(30, 3, 3)) + [0.0, 0.0, 1.0]
    mapping = {"a": "left_wrist", "b": "left_elbow", "c": "left_shoulder"}
    rows, recordings = {}, {}
    for px in (0.0, 1.5):
        work = tmp_path / str(px)
        # an unknown option: the track command fails at once, the files and rows remain
        rows[px] = real_data.markers_through_rig(
            xyz, mapping, np.random.default_rng([5, 0, 1]), smooth=False,
            track_args=["--no-such-option"], workdir=work, calibration_error=px)
        recordings[px] = load_dltdv_recording(work / "xypts.csv", work / "dltCoefs.csv",
                                              origin="top-left", size=real_data.IMAGE_SIZE)
    np.testing.assert_array_equal(recordings[0.0].observations["uv"].values,
                                  recordings[1.5].observations["uv"].values)
    assert rows[0.0]["hidden_2d"] == rows[1.5]["hidden_2d"] > 0
    assert rows[0.0]["calibration_error_px"] == 0.0
    assert rows[1.5]["calibration_error_px"] == pytest.approx(1.5, rel=1e-6)
    off = recordings[1.5].rig.project(xyz) - recordings[0.0].rig.project(xyz)
    assert np.sqrt(np.mean(np.sum(off ** 2, axis=-1))) == pytest.approx(1.5, rel=1e-3)
    assert rows[1.5]["tracker_filtered"]["status"] == "failed"
    # triangulating with the wrong calibration costs the baseline accuracy
    assert (rows[1.5]["triangulation"]["hidden"]["overall"]["median_mm"]
            > rows[0.0]["triangulation"]["hidden"]["overall"]["median_mm"])

def test_a_slower_camera_keeps_every_kth_frame_at_its_rate(real_data, realdata_dir, tmp_path):
    """--frame-step: every K-th row of the flight, tracked at the frame rate divided by K."""
    from batbench.io import BROWN_TO_BATBENCH_AXES, read_marker_table
    table = read_marker_table(realdata_dir / "brown_bat_3d" / "BatData_Riskin_Cynopterus_01.csv",
                              units="cm", axes=BROWN_TO_BATBENCH_AXES)
    row = real_data.brown_flight(1, 0, realdata=realdata_dir, frames=40, frame_step=2,
                                 smooth=False, track_args=["--no-such-option"],
                                 workdir=tmp_path)
    assert row["frames"] == 40 and row["frame_step"] == 2
    assert "--fps 500.0" in row["tracker_filtered"]["command"]
    rec = load_dltdv_recording(tmp_path / "xypts.csv", tmp_path / "dltCoefs.csv",
                               origin="top-left", size=real_data.IMAGE_SIZE)
    assert rec.observations.sizes["frame"] == 40
    # the 2D points written are those of rows 0, 2, 4, ...: their triangulation is within the
    # pixel noise of those rows' 3D and far from the rows in between
    obs = rec.observations["uv"].transpose("frame", "camera", "marker", "uv_axis").values
    tri = triangulate(rec.rig, obs)
    wrist = list(row["markers"]).index("wstR")
    truth = table["wstR"]
    seen = np.isfinite(tri[:, wrist]).all(-1) & np.isfinite(truth[:80:2]).all(-1)
    assert seen.sum() > 10
    on_rows = np.linalg.norm(tri[seen, wrist] - truth[:80:2][seen], axis=-1)
    between = np.linalg.norm(tri[seen, wrist] - truth[1:81:2][seen], axis=-1)
    assert np.median(on_rows) < 1e-3 < np.median(between)
    with pytest.raises(ValueError, match="frame_step"):
        real_data.brown_flight(1, 0, realdata=realdata_dir, frame_step=0, workdir=tmp_path)


# ------------------------------------------------------------------------------ end to end
def test_short_end_to_end_run_gives_a_finite_table(real_data, realdata_dir, capsys):
    report = real_data.main(["--fast", "--frames", "100", "--realdata", str(realdata_dir),
                             "--parts", "brown", "starling", "--json"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == json.loads(
        json.dumps(report))
    (brown,) = report["brown_bat_3d"]
    assert brown["frames"] == 100 and "str" in brown["markers"]
    (bird,) = report["starling"]
    for part in (brown, bird):
        assert 0.25 <= part["hidden_fraction"] < 0.30
        assert part["hidden_points"] > part["fully_hidden_points"] > 0
        tri = part["triangulation"]
        assert 0 < tri["coverage"] < 1
        hidden = tri["hidden"]["overall"]
        assert np.isfinite([hidden["recovered"], hidden["median_mm"], hidden["p95_mm"]]).all()
        assert tri["fully_hidden"]["overall"]["recovered"] == 0.0   # < 2 views: none
        # the like-for-like subset: the hidden points triangulation recovers, all of them
        subset = tri["triangulated"]["overall"]
        assert subset["recovered"] == 1.0 and subset["median_mm"] == hidden["median_mm"]
        track = part["tracker_filtered"]
        assert track["status"] in ("ok", "failed")
        if track["status"] == "failed":
            assert "error" in track["message"] or "timed out" in track["message"]
        else:
            assert np.isfinite(track["hidden"]["overall"]["recovered"])
    # the data's side of the bone comparison is there whether or not the tracker ran;
    # the README's shoulder-elbow distance of this species is 3.5-3.7 cm (flights 01-04)
    humerus = brown["bone_lengths_data"]["humerus"]
    assert 0.03 < humerus["mean_m"] < 0.04 and humerus["model_default_m"] == 0.036
    # 0.7 px of noise at these focal lengths: triangulation is well under a millimetre
    assert brown["triangulation"]["hidden"]["overall"]["median_mm"] < 1.0


def test_the_chain_works_where_the_tracker_can_start(real_data, capsys):
    """Positive control: the simulated sample's 32 true markers through the Brown chain.

    The tracker is given its own model's animal here (flattering); what is checked is the
    chain: rig, noise, hiding, DLTdv files, ``--origin top-left``, the CLI and the scoring.
    """
    report = real_data.main(["--fast", "--frames", "60", "--parts", "control", "--json"])
    capsys.readouterr()
    (row,) = report["control"]
    track = row["tracker_filtered"]
    assert track["status"] == "ok", track["message"]
    assert track["frames_tracked"] == 60 and track["coverage"] == 1.0
    hidden = track["hidden"]["overall"]
    assert hidden["recovered"] == 1.0 and hidden["median_mm"] < 1.0, hidden
    assert track["fully_hidden"]["overall"]["recovered"] == 1.0
    assert row["triangulation"]["fully_hidden"]["overall"]["recovered"] == 0.0


# ------------------------------------------------------------------------------ lab-like options
def test_the_wing_hides_its_markers_from_the_cameras_on_its_other_side(real_data):
    """Synthetic truth: a wing that flaps about the body's long axis, one camera above and
    one below; the dorsal markers are hidden from below on the downstroke's far side, the
    ventral ankle and chest from above, and a wider angle hides less."""
    t = np.linspace(0, 2 * np.pi, 40)
    flap = 0.9 * np.sin(t)                     # wing elevation about the x axis, rad
    span = np.stack([np.zeros_like(t), -np.cos(flap), np.sin(flap)], axis=1)   # (F, 3)
    forward = np.array([1.0, 0.0, 0.0])
    xyz = np.stack([0.0 * span, 0.05 * forward + 0.1 * span, 0.25 * span - 0.03 * forward,
                    0.15 * span - 0.08 * forward, np.broadcast_to([0.0, 0.0, -0.02],
                                                                   span.shape)], axis=1)
    names = ["shdR", "wstR", "t3R", "ankR", "str"]
    centres = np.array([[0.0, -0.1, 2.0], [0.0, -0.1, -2.0]])
    seen = real_data.facing_visibility(xyz, names, centres, angle_deg=10)
    assert seen.shape == (40, 2, 5)
    # the wing's dorsal markers: seen from above at every phase here (|flap| < 80 deg) and
    # never from below; the ankle (ventral) the other way round; the chest from below only
    assert seen[:, 0, :3].all() and not seen[:, 1, :3].any()
    assert not seen[:, 0, 3].any() and seen[:, 1, 3].all()
    assert not seen[:, 0, 4].any() and seen[:, 1, 4].all()
    # a camera level with the body, off to the right: sees the wingtip's dorsal side only
    # while the wing is below the horizontal, at some phases of the wingbeat, not all
    side = real_data.facing_visibility(xyz, names, np.array([[0.0, -3.0, 0.0]]), angle_deg=5)
    assert 0 < side[:, 0, 2].sum() < 40
    wider = real_data.facing_visibility(xyz, names, np.array([[0.0, -3.0, 0.0]]), angle_deg=40)
    assert (wider >= side).all() and wider.sum() > side.sum()
    assert real_data.facing_visibility(xyz, names, centres, angle_deg=90).all()


def test_a_wand_calibrated_dlt_leaves_the_distortion_as_residuals(real_data):
    rng = np.random.default_rng(4)
    xyz = rng.uniform(-0.15, 0.15, size=(50, 4, 3)) + [0.0, 0.0, 1.0]
    rig = corridor_rig(xyz, n_camera=4, size=real_data.IMAGE_SIZE, rng=1)
    medians = []
    for k1 in (0.0, -0.1, -0.3):
        lens, coefs, resid = real_data.lab_dlt(rig, xyz, distortion_k1=k1, wand_noise_px=0.0,
                                               rng=np.random.default_rng(2))
        assert coefs.shape == (4, 11) and len(lens) == 4
        assert np.all((np.abs(lens.dist8[:, :4]) > 0) == (k1 != 0))
        # the whole flight stays in every distorting camera's image
        assert lens.in_image(lens.project(xyz)).all()
        medians.append(float(np.median(resid)))
    assert medians[0] < 1e-6 < medians[1] < medians[2], medians


def test_misclicks_move_the_stated_fraction_by_the_stated_distance(real_data):
    uv = np.zeros((200, 4, 10, 2))
    uv[:20] = np.nan
    out, moved = real_data.misclick(uv, 0.05, (3.0, 15.0), np.random.default_rng(0))
    assert not moved[:20].any() and np.isnan(out[:20]).all()
    assert moved.sum() == pytest.approx(0.05 * 180 * 40, rel=0.15)
    d = np.linalg.norm(out - uv, axis=-1)
    assert np.all((d[moved] >= 3.0) & (d[moved] <= 15.0)) and np.all(d[~moved & ~np.isnan(d)]
                                                                      == 0)


def test_short_lab_like_run_with_the_issues_markers(real_data, realdata_dir, capsys):
    """A short slice of Brown flight 01, lab-like and with the issue's 8 markers, end to end:
    the conditions are those stated, and the lab's reference and its scores are there."""
    report = real_data.main(["--fast", "--frames", "80", "--realdata", str(realdata_dir),
                             "--parts", "brown", "--lab", "--marker-set", "issue", "--json"])
    capsys.readouterr()
    (row,) = report["brown_bat_3d"]
    assert row["markers"] == list(real_data.ISSUE_LANDMARKS)
    cond = row["conditions"]
    assert cond["noise_px"] == 1.0 and cond["misclicks"] > 0
    assert cond["occlusion_deg"] == real_data.LAB_OCCLUSION_DEG
    # the occlusion hides a share of the 2D, and the DLT does not fit the lenses exactly
    assert 0.5 < cond["seen_2d_fraction"] < 0.95
    assert cond["wand_residual_px"]["median"] > 0.3
    assert cond["dltres_px"]["p95"] > cond["dltres_px"]["median"] > 0.5
    lab = row["lab_reference"]
    assert 0 < lab["fully_hidden_points"] < lab["hidden_points"] <= row["hidden_points"]
    # the lab's triangulation is the per-frame triangulation where nothing was hidden: the
    # baseline recovers none of the fully hidden points and all the others
    tri = row["triangulation"]["vs_lab"]
    assert tri["fully_hidden"]["overall"]["recovered"] == 0.0
    assert tri["triangulated"]["overall"]["recovered"] == 1.0
    assert 0.5 < tri["hidden"]["overall"]["recovered"] < 1.0
    track = row["tracker_filtered"]
    assert track["status"] == "ok", track["message"]
    assert np.isfinite(track["vs_lab"]["hidden"]["overall"]["median_mm"])
