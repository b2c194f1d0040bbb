"""Issue 15: nothing lost, nothing silently wrong.

One test (or a few) per finding of the issue: validation before state changes, checks of
outputs and frames before the work, strict parsing, named errors instead of tracebacks.
New error classes are imported inside the tests so that each test fails on its own against
the code before the fix (ad4adb0), rather than the whole module failing to import.
"""

from __future__ import annotations

import shutil
import stat
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from batbench.cameras import CameraRig, camera_to_dlt
from batbench.cli import main
from batbench.errors import BatbenchError, FormatError, InputError, SequenceError
from batbench.io import (
    open_sequence,
    open_track,
    read_calibration,
    read_dltdv_points,
    write_dlt_coefficients,
)
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import Tracker

N_FRAMES = 30


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust") / "seq"
    simulate(out, SimulationConfig(n_frames=N_FRAMES, seed=33), progress=False)
    return out


@pytest.fixture(scope="module")
def sequence(seq_path):
    return open_sequence(seq_path)


@pytest.fixture()
def tracker(sequence):
    t = Tracker(rig=sequence.rig, observations=sequence.observations, fps=sequence.fps)
    t.initialize()
    return t



def _points_args(d, *extra):
    w, h = 1024, 1024
    return ["track", "--points", str(d / "xypts.csv"), "--calibration", str(d / "dltCoefs.csv"),
            "--marker-map", str(d / "map.toml"), "--size", str(w), str(h), "--quiet", *extra]


# ------------------------------------------------------------------ data lost
@pytest.mark.parametrize("bad", [dict(marker=99), dict(sigma=-1.0), dict(camera=7),
                                 dict(marker="no_such_marker")])
def test_bad_correction_is_refused_and_not_stored(tracker, tmp_path, bad):
    tracker.step()
    args = dict(camera=0, marker=0, uv=(500.0, 500.0), sigma=2.0) | bad
    with pytest.raises(InputError):
        tracker.correct(args["camera"], args["marker"], args["uv"], args["sigma"])
    assert tracker.corrections == ()
    tracker.run(progress=False)            # the session goes on and can be saved
    back = open_track(tracker.save(tmp_path / "t.nc"))
    assert int(back.q.notnull().all("dof").sum()) == N_FRAMES


def test_out_cannot_overwrite_the_input(seq_path, capsys):
    obs = seq_path / "observations.nc"
    before = obs.read_bytes()
    code = main(["track", str(seq_path), "--mode", "markers", "--out", str(obs), "--quiet"])
    assert code == 2 and "input" in capsys.readouterr().err
    assert obs.read_bytes() == before
    assert open_sequence(seq_path).observations.sizes["frame"] == N_FRAMES


def test_out_to_a_special_file_is_refused(seq_path, tmp_path, capsys):
    """A FIFO stands in for /dev/full (which the code before the fix replaced by a regular
    file when run as root: a test must not risk that)."""
    import os

    fifo = tmp_path / "pipe.nc"
    os.mkfifo(fifo)
    code = main(["track", str(seq_path), "--mode", "markers", "--out", str(fifo), "--quiet"])
    assert code == 2 and "regular file" in capsys.readouterr().err
    assert stat.S_ISFIFO(fifo.stat().st_mode)


def test_bad_output_paths_fail_before_tracking(seq_path, tmp_path, capsys):
    for extra in (["--out", str(tmp_path / "missing" / "r.nc")],
                  ["--out", str(tmp_path / "r.nc"), "--xyzpts",
                   str(tmp_path / "missing" / "x.csv")],
                  ["--out", "/proc/r.nc"]):
        start = time.perf_counter()
        code = main(["track", str(seq_path), "--mode", "markers", "--quiet", *extra])
        captured = capsys.readouterr()
        assert code == 2, captured.err
        assert "initialised" not in captured.out          # failed before any work
        assert time.perf_counter() - start < 5
    assert not (tmp_path / "r.nc").exists()


def test_foreign_file_needs_force(seq_path, tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("my field notes\n")
    code = main(["track", str(seq_path), "--mode", "markers", "--out", str(notes), "--quiet"])
    assert code == 2 and "--force" in capsys.readouterr().err
    assert notes.read_text() == "my field notes\n"


def _copy_sequence(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_empty_frame_is_found_when_opening(seq_path, tmp_path):
    seq = _copy_sequence(seq_path, tmp_path / "s")
    (seq / "cam1" / "000020.png").write_bytes(b"")
    with pytest.raises(SequenceError, match="000020.png"):
        open_sequence(seq)


def test_truncated_frame_is_found_when_opening(seq_path, tmp_path):
    seq = _copy_sequence(seq_path, tmp_path / "s")
    f = seq / "cam2" / "000007.png"
    f.write_bytes(f.read_bytes()[:200])
    with pytest.raises(SequenceError, match="000007.png"):
        open_sequence(seq)


# ------------------------------------------------------------------ silently wrong
def test_gap_in_frame_numbering_is_an_error(seq_path, tmp_path):
    seq = _copy_sequence(seq_path, tmp_path / "s")
    for cam in ("cam0", "cam1", "cam2", "cam3"):
        (seq / cam / "000012.png").unlink()
    with pytest.raises(SequenceError, match="frame 12 is missing"):
        open_sequence(seq)


def test_observation_count_must_match_the_frames(seq_path, tmp_path):
    seq = _copy_sequence(seq_path, tmp_path / "s")
    for cam in ("cam0", "cam1", "cam2", "cam3"):
        (seq / cam / f"{N_FRAMES - 1:06d}.png").unlink()
    text = (seq / "sequence.toml").read_text().replace(f"n_frames = {N_FRAMES}",
                                                       f"n_frames = {N_FRAMES - 1}")
    (seq / "sequence.toml").write_text(text)
    with pytest.raises(SequenceError, match="observations.nc"):
        open_sequence(seq)


def test_text_in_a_numeric_cell_names_row_and_column(dltdv_files, tmp_path):
    lines = (dltdv_files / "xypts.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[3] = "abc"
    lines[5] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"line 6, column 4 \(pt1_cam2_Y\).*'abc'"):
        read_dltdv_points(bad, n_cameras=4, origin="top-left")


def test_hash_row_among_data_is_an_error_not_dropped(dltdv_files, tmp_path):
    lines = (dltdv_files / "xypts.csv").read_text().splitlines()
    lines[4] = "#" + lines[4]
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match="line 5"):
        read_dltdv_points(bad, n_cameras=4, origin="top-left")
    # before the header, '#' lines are comments (documented rule): same frames as without them
    good = tmp_path / "preamble.csv"
    good.write_text("# exported by a lab script\n"
                    + (dltdv_files / "xypts.csv").read_text())
    a = read_dltdv_points(good, n_cameras=4, origin="top-left")
    b = read_dltdv_points(dltdv_files / "xypts.csv", n_cameras=4, origin="top-left")
    np.testing.assert_array_equal(a.uv, b.uv)


def test_wrong_origin_fails_loudly(dltdv_files, capsys, tmp_path):
    code = main(_points_args(dltdv_files, "--fps", "1000", "--origin", "top-left",
                             "--no-personalise", "--out", str(tmp_path / "r.nc")))
    err = capsys.readouterr().err
    assert code == 2 and "--origin" in err
    assert not (tmp_path / "r.nc").exists()


@pytest.mark.parametrize("fps", ["0", "-5", "nan", "inf"])
def test_bad_fps_is_refused(dltdv_files, capsys, tmp_path, fps):
    code = main(_points_args(dltdv_files, "--fps", fps, "--out", str(tmp_path / "r.nc")))
    assert code == 2 and "fps" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [dict(camera=-1), dict(marker=-1), dict(camera=True)])
def test_negative_positions_are_not_from_the_end(tracker, bad):
    tracker.step()
    args = dict(camera=0, marker=0) | bad
    with pytest.raises(InputError, match="position|name"):
        tracker.correct(args["camera"], args["marker"], (500.0, 500.0), 2.0)
    assert tracker.corrections == ()


@pytest.mark.parametrize("sigma", [0.0, 0.01, float("nan"), float("inf")])
def test_correction_sigma_must_be_a_real_spread(tracker, sigma):
    tracker.step()
    with pytest.raises(InputError, match="sigma"):
        tracker.correct(0, 0, (500.0, 500.0), sigma)


@pytest.mark.parametrize("scale", ["0", "-1"])
def test_simulate_animal_scale_must_be_positive(tmp_path, capsys, scale):
    code = main(["simulate", "--out", str(tmp_path / "s"), "--frames", "2",
                 "--animal-scale", scale, "--quiet"])
    assert code == 2 and "animal_scale" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("factor", [4.0, 0.2])
def test_animal_far_from_the_model_size_fails(sequence, dltdv_files, tmp_path, capsys, factor):
    """A rig whose translations are scaled by k sees the same pixels as an animal k times as
    large: the initial fit hits its size bound, and the run stops before tracking."""
    rig = CameraRig([c.replace(t=c.t * factor) for c in sequence.rig])
    coefs = np.stack([camera_to_dlt(c, origin="bottom-left", index_base=1) for c in rig])
    d = tmp_path / "d"
    shutil.copytree(dltdv_files, d)
    write_dlt_coefficients(d / "dltCoefs.csv", coefs)
    code = main(_points_args(d, "--fps", "1000", "--no-personalise", "--out",
                             str(tmp_path / "r.nc")))
    err = capsys.readouterr().err
    assert code == 2 and "bound" in err, err
    assert not (tmp_path / "r.nc").exists()
    # --force goes on and records the warning in the track
    code = main(_points_args(d, "--fps", "1000", "--no-personalise", "--force", "--stop", "3",
                             "--out", str(tmp_path / "r.nc")))
    assert code == 0
    assert "bound" in open_track(tmp_path / "r.nc").attrs["warnings"]


def test_save_before_initialize_is_an_error(sequence, tmp_path):
    t = Tracker(rig=sequence.rig, observations=sequence.observations, fps=sequence.fps)
    with pytest.raises(InputError, match="initialize"):
        t.save(tmp_path / "t.nc")
    assert not (tmp_path / "t.nc").exists()


def test_initialize_sigma_applies_to_stored_clicks(sequence):
    assert "click_uv" in sequence.observations       # the simulated clicks of frame 0
    t = Tracker(rig=sequence.rig, observations=sequence.observations, fps=sequence.fps)
    t.initialize(sigma=7.0)
    s = t.ds["observed_sigma"].isel(frame=0).values
    assert np.nanmin(s) == np.nanmax(s) == 7.0
    with pytest.raises(InputError, match="sigma"):
        t.initialize(sigma=0.0)


# ------------------------------------------------------------------ tracebacks -> errors
def test_latin1_calibration_is_a_named_error(seq_path, tmp_path):
    from batbench.errors import EncodingError

    text = (seq_path / "calibration.toml").read_text()
    bad = tmp_path / "calibration.toml"
    bad.write_bytes(("# calibrée le 3 mai\n" + text).encode("latin-1"))
    with pytest.raises(EncodingError, match="UTF-8"):
        read_calibration(bad)


@pytest.mark.parametrize("encoding", ["utf-16", "utf-8-sig"])
def test_points_in_utf16_and_bom_are_read(dltdv_files, tmp_path, encoding):
    text = (dltdv_files / "xypts.csv").read_text()
    f = tmp_path / "pts.csv"
    f.write_bytes(text.replace("\n", "\r\n").encode(encoding))   # Excel: BOM and CRLF
    a = read_dltdv_points(f, n_cameras=4, origin="top-left")
    b = read_dltdv_points(dltdv_files / "xypts.csv", n_cameras=4, origin="top-left")
    assert a.names == b.names
    np.testing.assert_array_equal(a.uv, b.uv)


@pytest.mark.parametrize("fps", ['"fast"', "inf", "nan", "0", "true"])
def test_bad_fps_in_sequence_toml(seq_path, tmp_path, fps):
    seq = tmp_path / "s"
    seq.mkdir()
    for f in ("sequence.toml", "calibration.toml"):
        shutil.copy(seq_path / f, seq / f)
    text = (seq / "sequence.toml").read_text()
    import re

    (seq / "sequence.toml").write_text(re.sub(r"^fps = .*$", f"fps = {fps}", text, count=1,
                                              flags=re.M))
    with pytest.raises(SequenceError, match="fps must be"):   # not any error naming the path
        open_sequence(seq)


def test_fps_omitted_or_tiny_for_points(dltdv_files, capsys, tmp_path):
    code = main(_points_args(dltdv_files, "--out", str(tmp_path / "r.nc")))
    assert code == 2 and "--fps" in capsys.readouterr().err
    code = main(_points_args(dltdv_files, "--fps", "1", "--no-personalise", "--out",
                             str(tmp_path / "r.nc")))
    err = capsys.readouterr().err
    assert code == 2 and "frame rate" in err and "Traceback" not in err


def test_header_only_points_file(dltdv_files, tmp_path):
    f = tmp_path / "h.csv"
    f.write_text((dltdv_files / "xypts.csv").read_text().splitlines()[0] + "\n")
    with pytest.raises(FormatError, match="no rows"):
        read_dltdv_points(f, n_cameras=4, origin="top-left")


def test_correct_with_unknown_camera_name(tracker):
    tracker.step()
    with pytest.raises(InputError, match="unknown camera 'cam9'"):
        tracker.correct("cam9", 0, (500.0, 500.0), 2.0)


def test_read_calibration_on_netcdf(seq_path):
    with pytest.raises(FormatError, match="NetCDF"):
        read_calibration(seq_path / "observations.nc")


def test_write_under_proc_is_a_named_error(tracker):
    with pytest.raises(BatbenchError):
        tracker.save("/proc/track.nc")


def test_cli_unexpected_error_is_short_and_debug_shows_it(monkeypatch, capsys, seq_path,
                                                         tmp_path):
    import batbench.cli as cli

    def boom(args):
        raise ZeroDivisionError("boom")

    cmds = tuple(c if c.name != "info" else cli.Command("info", c.help, c.add_arguments, boom)
                 for c in cli.COMMANDS)
    monkeypatch.setattr(cli, "COMMANDS", cmds)
    monkeypatch.setattr(cli, "build_parser", lambda commands=cmds, f=cli.build_parser: f(cmds))
    code = cli.main(["info", str(seq_path / "observations.nc")])
    err = capsys.readouterr().err
    assert code == 3 and "ZeroDivisionError: boom" in err and "report" in err
    assert "Traceback" not in err
    with pytest.raises(ZeroDivisionError):
        cli.main(["--debug", "info", str(seq_path / "observations.nc")])


def test_info_on_a_non_netcdf_file_is_a_named_error(tmp_path, capsys):
    f = tmp_path / "x.nc"
    f.write_bytes(b"\x00\x01garbage")
    assert main(["info", str(f)]) == 2
    assert "error" in capsys.readouterr().err


# ------------------------------------------------------------------ safe writes
def test_writes_fsync_before_rename(monkeypatch, tmp_path):
    import os

    from batbench.io import save_track

    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append("replace"),
                                                     real_replace(a, b))[1])
    save_track(xr.Dataset({"q": ("frame", np.arange(3.0))}), tmp_path / "t.nc")
    assert "fsync" in calls and calls.index("fsync") < calls.index("replace")
    assert [p.name for p in tmp_path.iterdir()] == ["t.nc"]
