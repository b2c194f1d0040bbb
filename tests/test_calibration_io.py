"""calibration.toml: real aniposelib files, round trip, camera order, named errors."""

from __future__ import annotations

import tomllib

import cv2
import numpy as np
import pytest

from batbench.cameras import Camera, CameraRig
from batbench.errors import CalibrationError, FormatError
from batbench.io import (
    check_camera_count,
    read_calibration,
    read_calibration_metadata,
    write_calibration,
)

GOOD = """\
[cam_0]
name = "A"
size = [640, 480]
matrix = [[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.01, 0.0, 0.0, 0.0]
rotation = [0.1, -0.2, 0.3]
translation = [0.1, 0.2, 2.0]

[cam_1]
name = "B"
size = [640, 480]
matrix = [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 1.5, 0.0]
translation = [0.0, 0.0, 2.5]

[metadata]
adjusted = true
error = 1.5
"""


def _rig(n=12) -> CameraRig:
    rng = np.random.default_rng(0)
    cams = []
    for i in range(n):
        pos = rng.normal(size=3)
        pos *= 3 / np.linalg.norm(pos)
        c = Camera.look_at(f"cam_{i}", (1440, 1080), 1800.0, pos, (0, 0, 0))
        cams.append(c.replace(dist=rng.normal(scale=0.05, size=(4, 5, 8)[i % 3])))
    return CameraRig(cams)


def test_reads_twelve_camera_file_in_file_order(realdata_dir):
    path = realdata_dir / "aniposelib_calibrations" / "12cam-allen-mouse" / "calibration.toml"
    rig = read_calibration(path)
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    sections = [k for k in doc if k != "metadata"]
    assert sections[9:] == ["cam_9", "cam_10", "cam_11"]
    assert rig.names == tuple(doc[s]["name"] for s in sections)
    assert len(rig) == 12
    # field values survive, and our projection agrees with OpenCV on them
    for s, cam in zip(sections, rig, strict=True):
        np.testing.assert_allclose(cam.K, doc[s]["matrix"])
        np.testing.assert_allclose(cam.rvec, doc[s]["rotation"], atol=1e-12)
        np.testing.assert_allclose(cam.t, doc[s]["translation"])
        assert cam.size == tuple(doc[s]["size"])
    xyz = np.random.default_rng(1).normal(scale=20.0, size=(10, 3))
    cam = rig[10]
    ref, _ = cv2.projectPoints(xyz, cam.rvec, cam.t, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(xyz), ref.reshape(-1, 2), atol=1e-9)


def test_reads_other_real_files(realdata_dir):
    base = realdata_dir / "aniposelib_calibrations"
    rig7 = read_calibration(base / "7cam-allen-mouse" / "calibration.toml")
    assert len(rig7) == 7
    outdoor = read_calibration(base / "calibration_right_4_10_2026_adjusted.toml")
    assert len(outdoor) == 12 and outdoor[0].size == (640, 512)
    assert isinstance(read_calibration_metadata(base / "7cam-allen-mouse" / "calibration.toml"),
                      dict)


def test_round_trip(tmp_path):
    rig = _rig()
    path = tmp_path / "calibration.toml"
    write_calibration(rig, path, metadata={"adjusted": True, "error": 0.25})
    back = read_calibration(path)
    assert back.names == rig.names
    for a, b in zip(rig, back, strict=True):
        assert a.size == b.size
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.dist, b.dist)
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_allclose(a.R, b.R, atol=1e-13)
    assert read_calibration_metadata(path) == {"adjusted": True, "error": 0.25}
    # nothing but the file is left behind (atomic write goes through a temporary file)
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.toml"]
    # write -> read -> write is byte-identical
    write_calibration(back, tmp_path / "again.toml", metadata={"adjusted": True, "error": 0.25})
    assert (tmp_path / "again.toml").read_bytes() == path.read_bytes()


def test_file_order_is_kept_even_when_unsorted(tmp_path):
    text = GOOD.replace("[cam_0]", "[cam_10]").replace("[cam_1]", "[cam_9]")
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert read_calibration(path).names == ("A", "B")


def test_rotation_matrix_accepted_and_translation_scale(tmp_path):
    R, _ = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))
    text = GOOD.replace("rotation = [0.1, -0.2, 0.3]",
                        f"rotation = {[[float(x) for x in r] for r in R]}")
    path = tmp_path / "c.toml"
    path.write_text(text)
    rig = read_calibration(path, translation_scale=0.001)
    np.testing.assert_allclose(rig[0].R, R, atol=1e-15)
    np.testing.assert_allclose(rig[0].t, [1e-4, 2e-4, 2e-3])


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("translation = [0.1, 0.2, 2.0]", "translation = [0.1, nan, 2.0]",
         r"\[cam_0\].*'translation'.*non-finite"),
        ("distortions = [0.0, 0.0, 0.0, 0.0]", "distortions = [0.0, 0.0, 0.0]",
         r"\[cam_1\].*'distortions'.*4, 5 or 8"),
        ("rotation = [0.1, -0.2, 0.3]", "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]",
         r"\[cam_0\].*'R'.*not a rotation"),
        ('name = "B"\n', "", r"\[cam_1\].*missing.*'name'"),
        ("rotation = [0.0, 1.5, 0.0]", "rotation = [0.0, 1.5]", r"\[cam_1\].*'rotation'"),
        ("matrix = [[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]]",
         "matrix = [[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 1.0, 1.0]]",
         r"\[cam_0\].*'K'.*upper triangular"),
        ('name = "B"', 'name = "A"', r"unique"),
        ('name = "B"', 'name = "B"\nfisheye = true', r"\[cam_1\].*fisheye"),
    ],
)
def test_bad_input_errors_name_file_camera_field(tmp_path, old, new, pattern):
    assert old in GOOD
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(CalibrationError, match=pattern) as info:
        read_calibration(path)
    assert "bad.toml" in str(info.value)


def test_not_toml_and_missing_and_empty(tmp_path):
    (tmp_path / "x.toml").write_text("[cam_0\nname=")
    with pytest.raises(FormatError, match="x.toml"):
        read_calibration(tmp_path / "x.toml")
    with pytest.raises(CalibrationError, match="not found"):
        read_calibration(tmp_path / "nope.toml")
    (tmp_path / "e.toml").write_text("[metadata]\nerror = 1.0\n")
    with pytest.raises(CalibrationError, match="no camera"):
        read_calibration(tmp_path / "e.toml")


def test_check_camera_count(tmp_path):
    a = tmp_path / "calibration.toml"
    a.write_text(GOOD)
    dlt = tmp_path / "dltCoefs.csv"
    dlt.write_text("\n".join(",".join(["1.0"] * 3) for _ in range(11)) + "\n")
    with pytest.raises(CalibrationError, match=r"calibration\.toml.*2.*dltCoefs\.csv.*3"):
        check_camera_count(a, dlt)
    assert check_camera_count(a, read_calibration(a)) == 2
    assert check_camera_count(dlt, np.zeros((5, 3, 4, 2))) == 3
