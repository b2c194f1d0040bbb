"""``batbench demo`` on a tiny configuration (the bundled sample, first frames only)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.image import imread

from batbench.cli import main
from batbench.demo import SAMPLE, accuracy_summary, corner_errors, format_table, joint_group
from batbench.io import open_sequence, open_track

PICTURES = ("joint_angles", "joint_angles_smoothed", "overlay", "skeleton_3d", "accuracy",
            "accuracy_filtered")


def test_demo_writes_tracks_pictures_and_the_table(tmp_path, capsys):
    if not (SAMPLE / "sequence.toml").is_file():
        pytest.skip(f"{SAMPLE} absent")
    code = main(["demo", "--out", str(tmp_path), "--frames", "6", "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    for row in ("wing + leg RMS (deg)", "worst joint", "truth within 2 sigma", "legs RMS",
                "digits RMS", "corner measurements"):
        assert row in printed
    filtered = open_track(tmp_path / "result.nc")
    smoothed = open_track(tmp_path / "result_smoothed.nc")
    assert filtered.attrs["mode"] == "images" and filtered.attrs["smoothed"] == 0
    assert smoothed.attrs["smoothed"] == 1
    tracked = filtered.q.notnull().all("dof").values
    assert tracked[:6].all() and not tracked[6:].any()
    for name in PICTURES:
        image = imread(tmp_path / f"{name}.png")
        assert image.shape[0] > 300 and image.shape[1] > 300
        assert image[..., :3].std() > 0.05, f"{name}.png looks blank"
    summary = json.loads((tmp_path / "accuracy.json").read_text())
    assert summary["frames"] == 6
    # a few frames in: the filter is still settling but already within a few degrees
    assert summary["filtered"]["rms"] < 3 and summary["smoothed"]["rms"] < 2
    assert summary["corner_error_px"]["median"] < 0.3
    assert f"{summary['smoothed']['rms']:.2f}" in printed


def test_demo_errors_are_reported_without_traceback(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--sample", str(tmp_path / "none")]) == 2
    assert "sample sequence is missing" in capsys.readouterr().err
    if (SAMPLE / "sequence.toml").is_file():
        assert main(["demo", "--out", str(tmp_path), "--frames", "1", "--quiet"]) == 2
        assert "--frames must lie in 2..240" in capsys.readouterr().err


def test_accuracy_summary_against_a_known_error():
    seq = open_sequence(SAMPLE) if (SAMPLE / "sequence.toml").is_file() else None
    if seq is None:
        pytest.skip(f"{SAMPLE} absent")
    truth = seq.truth.isel(frame=slice(0, 20))
    track = truth[["joint_angle"]].copy(deep=True)
    names = [str(a) for a in truth.angle.values]
    offset = np.zeros(len(names))
    offset[names.index("left_knee_flexion")] = 3.0          # one leg joint off by 3 degrees
    offset[names.index("body_roll")] = 10.0                  # body angles are not joints
    track["joint_angle"] = track.joint_angle + offset
    track["joint_angle_std"] = track.joint_angle * 0 + 1.0
    s = accuracy_summary(track, truth)
    n_joint = sum(joint_group(a) != "body" for a in names)
    assert s["worst_joint"] == "left_knee_flexion" and s["worst"] == pytest.approx(3.0)
    assert s["rms"] == pytest.approx(3.0 / np.sqrt(n_joint))
    n_leg = sum(joint_group(a) == "legs" for a in names)
    assert s["groups"]["legs"] == pytest.approx(3.0 / np.sqrt(n_leg))
    assert s["groups"]["digits"] == 0 and s["groups"]["body"] > 5
    assert s["within_2sigma"] == pytest.approx(1 - 1 / n_joint)   # 3 > 2 * 1: one joint out
    assert "left_knee_flexion" in format_table({"filtered": s})


def test_corner_errors_count_only_corner_measurements():
    if not (SAMPLE / "sequence.toml").is_file():
        pytest.skip(f"{SAMPLE} absent")
    truth = open_sequence(SAMPLE).truth.isel(frame=slice(0, 3))
    uv = truth.uv.transpose("frame", "camera", "marker", "uv_axis").copy(deep=True)
    values = uv.values.copy()
    values[1, 0, 0] += [3.0, 4.0]                                     # 5 px off
    track = uv.copy(data=values).to_dataset(name="observed_uv")
    source = np.zeros(uv.shape[:-1], np.int8)
    source[1, 0, :4] = 1                                            # Source.CORNER
    source[2, 0, :4] = 3                                            # Source.USER: not counted
    track["observed_source"] = (("frame", "camera", "marker"), source)
    e = corner_errors(track, truth)
    assert e["n"] == 4 and e["beyond_3px"] == 1 and e["max"] == pytest.approx(5.0)
    assert e["median"] == pytest.approx(0.0)
