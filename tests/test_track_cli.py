"""``batbench track``/``info`` and the DLTdv import path, end to end (issue 5)."""

from __future__ import annotations

import numpy as np
import pytest

from batbench.cli import main
from batbench.io import (
    load_dltdv_recording,
    open_sequence,
    open_track,
    read_calibration,
    read_dltdv_xyz,
)
from batbench.sim import SimulationConfig, simulate
from batbench.tracker.baseline import triangulate_markers


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "seq"
    simulate(out, SimulationConfig(n_frames=40, seed=33), progress=False)
    return open_sequence(out)



def test_track_sequence_markers_and_info(sequence, tmp_path, capsys):
    out = tmp_path / "r.nc"
    xyz = tmp_path / "xyzpts.csv"
    assert main(["track", str(sequence.path), "--mode", "markers", "--out", str(out),
                 "--smooth", "--xyzpts", str(xyz), "--quiet"]) == 0
    ds = open_track(out)
    assert ds.attrs["smoothed"] == 1 and int(ds.q.notnull().all("dof").sum()) == 40
    back = read_dltdv_xyz(xyz)
    np.testing.assert_allclose(back.xyz, ds.marker_xyz.values, atol=1e-6)
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tracked frames: 40 of 40 (smoothed)" in text and "cameras: cam0" in text


def test_track_dltdv_recording_matches_the_sequence(sequence, dltdv_files, tmp_path):
    """Same 2D data through DLTdv files (bottom-left, 1-based, DLT) gives the same track."""
    d = dltdv_files
    out_points = tmp_path / "points.nc"
    assert main(["track", "--points", str(d / "xypts.csv"), "--calibration",
                 str(d / "dltCoefs.csv"), "--profile", str(d / "profile.txt"), "--marker-map",
                 str(d / "map.toml"), "--fps", "1000", "--out", str(out_points),
                 "--quiet", "--no-personalise"]) == 0
    out_seq = tmp_path / "seq.nc"
    assert main(["track", str(sequence.path), "--mode", "markers", "--out", str(out_seq),
                 "--quiet", "--no-personalise"]) == 0
    a, b = open_track(out_points), open_track(out_seq)
    assert list(a.marker.values) == list(b.marker.values)
    # the initialisations differ (clicks vs the first observed frame), so compare later frames
    diff = np.abs(a.joint_angle.values[20:, 3:] - b.joint_angle.values[20:, 3:])
    assert np.nanmedian(diff) < 0.3, np.nanmedian(diff)
    truth = sequence.truth.joint_angle.values[20:, 3:]
    assert np.sqrt(np.nanmean((a.joint_angle.values[20:, 3:] - truth) ** 2)) < 2.0


def test_recording_conventions_round_trip(sequence, dltdv_files):
    d = dltdv_files
    rec = load_dltdv_recording(d / "xypts.csv", d / "dltCoefs.csv", profile=d / "profile.txt",
                               marker_map=d / "map.toml", fps=1000)
    want = sequence.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    got = rec.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    np.testing.assert_allclose(got, want, atol=2e-6)          # %.6f in the CSV
    for cam, ref in zip(rec.rig, sequence.rig, strict=True):
        np.testing.assert_allclose(cam.P / cam.P[2, 3], ref.P / ref.P[2, 3], rtol=1e-6,
                                   atol=1e-6)


def test_import_errors_are_specific(dltdv_files, tmp_path, capsys):
    d = dltdv_files
    bad_map = tmp_path / "bad.toml"
    bad_map.write_text('[markers]\npt1 = "left_wingtip"\n')
    code = main(["track", "--points", str(d / "xypts.csv"), "--calibration",
                 str(d / "dltCoefs.csv"), "--profile", str(d / "profile.txt"), "--marker-map",
                 str(bad_map), "--fps", "1000", "--out", str(tmp_path / "x.nc"), "--quiet"])
    assert code == 2 and "left_wingtip" in capsys.readouterr().err
    three = tmp_path / "three.csv"
    rows = (d / "dltCoefs.csv").read_text().splitlines()
    three.write_text("\n".join(",".join(r.split(",")[:3]) for r in rows) + "\n")
    code = main(["track", "--points", str(d / "xypts.csv"), "--calibration", str(three),
                 "--size", "1024", "1024", "--fps", "1000", "--out", str(tmp_path / "x.nc"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "3" in err and "column" in err
    code = main(["track", "--points", str(d / "xypts.csv"), "--calibration",
                 str(d / "dltCoefs.csv"), "--fps", "1000", "--out", str(tmp_path / "x.nc"),
                 "--quiet"])
    assert code == 2 and "image size is unknown" in capsys.readouterr().err


def test_starling_recording_reproduces_the_lab_3d(realdata_dir):
    """The importer reads the lab's DLTdv files; the baseline reproduces its xyzpts."""
    d = realdata_dir / "leojw_starling_windtunnel" / "original"
    run = d / "Bird3_25-06-2019"
    rec = load_dltdv_recording(run / "r07_xypts.csv", run / "calib_02_dltCoefs.csv",
                               profile=d / "camProfiles_profile.txt", fps=250)
    uv = rec.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    xyz = triangulate_markers(rec.rig, uv, dlt_coefficients=rec.dlt_coefficients)
    ref = read_dltdv_xyz(run / "r07_xyzpts.csv")
    np.testing.assert_array_equal(np.isnan(xyz), np.isnan(ref.xyz))
    assert np.nanmax(np.abs(xyz - ref.xyz)) < 1e-6
    # the linear triangulation of the decomposed cameras agrees to a fraction of a millimetre
    lin = triangulate_markers(rec.rig, uv)
    assert np.nanmedian(np.abs(lin - ref.xyz)) < 2e-4


def test_track_twelve_markers_and_a_custom_body_marker(sequence, dltdv_files, tmp_path,
                                                       capsys):
    """A real lab's kind of marker set: no body markers of the model, one landmark the model
    lacks (here the sim's body_front, declared as a custom marker whose position is unknown);
    it starts without options, personalises, and the animal file is reused."""
    d = dltdv_files
    markers = list(sequence.observations.marker.values)
    keep = [f"{s}_{m}" for s in ("left", "right")
            for m in ("d3_tip", "wrist", "d5_tip", "elbow", "shoulder", "ankle")]
    lines = ["[markers]"] + [f'pt{markers.index(m) + 1} = "{m}"' for m in keep]
    lines.append(f'pt{markers.index("body_front") + 1} = {{ segment = "body", name = "front" }}')
    (tmp_path / "map.toml").write_text("\n".join(lines) + "\n")
    out = tmp_path / "r.nc"
    args = ["track", "--points", str(d / "xypts.csv"), "--calibration", str(d / "dltCoefs.csv"),
            "--profile", str(d / "profile.txt"), "--marker-map", str(tmp_path / "map.toml"),
            "--fps", "1000", "--quiet"]
    assert main([*args, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "personalised on" in text and "starting at frame" in text
    ds = open_track(out)
    # every frame tracked; a few may fail the innovation gate (3 of 40 since the shipped prior
    # learned the realistic legs: the sample is a classic flight, knee at 20 +- 10 degrees,
    # where the prior now expects 40 +- 28, and no knee marker is in this set)
    assert int(ds.q.notnull().all("dof").sum()) == 40 and int(ds.diverged.sum()) <= 4
    assert "front" in ds.marker.values
    # the markers, the custom one too, follow the truth; (its offset in the body frame is not
    # compared: without body markers of the model, the body's pitch about the shoulders is
    # held by the pose prior alone, and the offset turns with it)
    truth = sequence.truth.marker_xyz.sel(marker=[*keep, "body_front"]).values
    err = np.linalg.norm(ds.marker_xyz.sel(marker=[*keep, "front"]).values - truth, axis=-1)
    assert np.median(err) < 0.0015
    assert np.median(err[:, -1]) < 0.0015
    animal = out.with_suffix(".animal.toml")
    assert animal.exists()
    assert ds.attrs["calibration_refined"] == 0                  # the calibration as given
    assert not out.with_suffix(".calibration.toml").exists()
    again = tmp_path / "again.nc"
    assert main([*args, "--out", str(again), "--animal", str(animal)]) == 0
    np.testing.assert_allclose(open_track(again).segment_length.values,
                               ds.segment_length.values)
    # asked, the personalisation refines the cameras; the track goes through them and the
    # refined calibration is written beside it
    refined_out = tmp_path / "refined.nc"
    assert main([*args, "--out", str(refined_out), "--refine-calibration"]) == 0
    assert "calibration refined from the recording" in capsys.readouterr().out
    r = open_track(refined_out)
    assert r.attrs["calibration_refined"] == 1
    assert (r.calibration_shift.values > 0).all() and np.isfinite(r.calibration_shift).all()
    refined = read_calibration(refined_out.with_suffix(".calibration.toml"))
    assert refined.names == tuple(r.camera.values)
    bad = tmp_path / "bad_map.toml"
    bad.write_text('[markers]\npt1 = { segment = "wing", name = "x" }\n')
    assert main([*args[:8], str(bad), *args[9:], "--out", str(again)]) == 2
    assert "segment 'wing'" in capsys.readouterr().err


def test_track_points_with_calibration_toml(sequence, dltdv_files, tmp_path, capsys):
    """--points takes the sequence's own calibration.toml (recognised by content): the same
    observations and the same track as the sequence in markers mode."""
    d = dltdv_files
    cal = sequence.path / "calibration.toml"
    rec = load_dltdv_recording(d / "xypts.csv", cal, marker_map=d / "map.toml", fps=1000)
    want = sequence.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    got = rec.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    np.testing.assert_allclose(got, want, atol=2e-6)          # %.6f in the CSV
    assert rec.observations.attrs["calibration_format"] == "calibration.toml"
    out = tmp_path / "toml.nc"
    assert main(["track", "--points", str(d / "xypts.csv"), "--calibration", str(cal),
                 "--marker-map", str(d / "map.toml"), "--fps", "1000", "--out", str(out),
                 "--quiet", "--no-personalise"]) == 0
    said = capsys.readouterr().out
    assert "calibration.toml: calibration.toml, 4 cameras; points read as origin bottom-left" \
        in said
    a = open_track(out)
    truth = sequence.truth.joint_angle.values[20:, 3:]
    assert np.sqrt(np.nanmean((a.joint_angle.values[20:, 3:] - truth) ** 2)) < 2.0
