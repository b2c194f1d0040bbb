"""Calibrations of other tools (issue 13): OpenCV FileStorage written by cv2 itself, Argus DLT
fitted the way Argus fits it, format recognition by content, and aniposelib's load of our
calibration.toml."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from calibration_rigs import SIZE, make_rig

from batbench.cameras import Camera, CameraRig
from batbench.errors import CalibrationError, FormatError
from batbench.io import read_calibration, write_calibration, write_dlt_coefficients
from batbench.io.argus import read_argus_calibration
from batbench.io.calibration_formats import detect_calibration_format, read_any_calibration
from batbench.io.opencv_yaml import read_opencv_calibration, write_opencv_calibration


def cloud(n=200, seed=0):
    return np.random.default_rng(seed).uniform(-0.4, 0.4, (n, 3)) + [0, 0, 0.1]


def cv_project(cam, xyz):
    uv, _ = cv2.projectPoints(xyz, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)
    return uv[:, 0]


# ------------------------------------------------------------------------------ OpenCV
@pytest.mark.parametrize("ext", ["yml", "xml"])
def test_opencv_per_camera_files_written_by_cv2(tmp_path, ext):
    """Files in OpenCV's calibration-sample layout, written by cv2.FileStorage itself."""
    rig = make_rig(dist=[-0.12, 0.05, 0.001, -0.0005, 0.0])
    files = []
    for i, cam in enumerate(rig):
        path = tmp_path / f"cam{i}.{ext}"
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", SIZE[0])
        fs.write("image_height", SIZE[1])
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", cam.dist.reshape(1, -1))
        fs.write("rvec", cv2.Rodrigues(cam.R)[0])
        fs.write("tvec", cam.t.reshape(3, 1) * 1000)          # in mm, as boards often are
        fs.release()
        files.append(path)
    cal = read_opencv_calibration(files, translation_scale=0.001)
    assert cal.convention == "opencv" and "top-left" in cal.pixel_convention
    xyz = cloud()
    for cam, ref in zip(cal.rig, rig, strict=True):
        np.testing.assert_allclose(cam.project(xyz), cv_project(ref, xyz), atol=1e-6)
    assert cal.rig.names == ("cam0", "cam1", "cam2")


def test_opencv_multi_camera_round_trip_and_jarvis(tmp_path):
    rig = make_rig(dist=[-0.1, 0.02, 0.0, 0.0, 0.0])
    xyz = cloud()
    path = write_opencv_calibration(rig, tmp_path / "rig.yaml")
    back = read_any_calibration(path)
    assert back.format == "opencv-yaml" and back.rig.names == rig.names
    np.testing.assert_allclose(back.rig.project(xyz), rig.project(xyz), atol=1e-9)
    # JARVIS: MATLAB row-vector convention, intrinsicMatrix = K^T and R = R^T
    jpath = tmp_path / "jarvis.yaml"
    fs = cv2.FileStorage(str(jpath), cv2.FILE_STORAGE_WRITE)
    cam = rig[1]
    fs.write("intrinsicMatrix", cam.K.T.copy())
    fs.write("distortionCoefficients", cam.dist.reshape(1, -1))
    fs.write("R", cam.R.T.copy())
    fs.write("T", cam.t.reshape(1, 3))
    fs.write("size", np.array([[SIZE[0], SIZE[1]]], dtype=float))
    fs.release()
    j = read_opencv_calibration(jpath)
    assert j.convention.startswith("jarvis")
    np.testing.assert_allclose(j.rig.project(xyz), CameraRig([cam]).project(xyz), atol=1e-9)


def test_opencv_bad_files_are_named_errors(tmp_path):
    path = tmp_path / "nok.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.write("image_width", 10)
    fs.write("image_height", 10)
    fs.release()
    with pytest.raises(CalibrationError, match=r"nok\.yml.*rotation.*translation"):
        read_opencv_calibration(path)
    garbage = tmp_path / "garbage.yml"
    garbage.write_text("%YAML:1.0\n---\nK: [1, 2\n")
    with pytest.raises(FormatError, match="garbage.yml"):
        read_opencv_calibration(garbage)


# ------------------------------------------------------------------------------ Argus
def fit_dlt(xyz, uv):
    """The 11 DLT coefficients by linear least squares, as Argus (and easyWand) fit them."""
    x, y, z = xyz.T
    u, v = uv.T
    zeros, ones = np.zeros_like(x), np.ones_like(x)
    rows_u = np.column_stack([x, y, z, ones, zeros, zeros, zeros, zeros, -u * x, -u * y,
                              -u * z])
    rows_v = np.column_stack([zeros, zeros, zeros, zeros, x, y, z, ones, -v * x, -v * y,
                              -v * z])
    return np.linalg.lstsq(np.vstack([rows_u, rows_v]), np.concatenate([u, v]), rcond=None)[0]


def argus_pixels(uv_cv, height):
    """OpenCV pixels to Argus' (reference §2.9: y = H - y, x unchanged)."""
    return np.stack([uv_cv[..., 0], height - uv_cv[..., 1]], axis=-1)


def test_argus_dlt_recognised_and_read_in_its_convention(tmp_path):
    rig = make_rig()
    xyz = cloud(400, seed=1)
    uv = rig.project(xyz)                                          # (C, N, 2)
    coefs = np.stack([fit_dlt(xyz, argus_pixels(uv[c], SIZE[1])) for c in range(len(rig))])
    path = tmp_path / "wand-dlt-coefficients.csv"
    write_dlt_coefficients(path, coefs)
    assert detect_calibration_format(path) == "argus-dlt"
    cal = read_any_calibration(path, size=SIZE)
    assert "bottom-left" in cal.pixel_convention
    test = cloud(100, seed=2)
    np.testing.assert_allclose(cal.rig.project(test), rig.project(test), atol=1e-6)
    # the same numbers read as easyWand (1-based in x too) land one pixel off in u, not in v
    other = tmp_path / "wand_dltCoefs.csv"
    write_dlt_coefficients(other, coefs)
    ew = read_any_calibration(other, size=SIZE)
    assert ew.format == "easywand-dlt"
    d = ew.rig.project(test) - rig.project(test)
    np.testing.assert_allclose(d[..., 0], -1.0, atol=1e-6)
    np.testing.assert_allclose(d[..., 1], 0.0, atol=1e-6)


def test_argus_profile_distortion(tmp_path):
    dist = [-0.15, 0.06, 0.0008, -0.0004, 0.0]
    rig = make_rig(dist=dist)
    xyz = cloud(400, seed=3)
    # Argus' DLT maps to undistorted pixels; its profile holds K and the distortion (OpenCV)
    undist = CameraRig([Camera(c.name, c.size, c.K, np.zeros(5), c.R, c.t) for c in rig])
    uv = undist.project(xyz)
    coefs = np.stack([fit_dlt(xyz, argus_pixels(uv[c], SIZE[1])) for c in range(len(rig))])
    path = tmp_path / "x-dlt-coefficients.csv"
    write_dlt_coefficients(path, coefs)

    def profile(cams, scale=1.0):
        lines = []
        for i, c in enumerate(cams):
            row = [c.K[0, 0] * scale, SIZE[0], SIZE[1], c.K[0, 2], c.K[1, 2],
                   c.K[1, 1] / c.K[0, 0], *c.dist]
            lines.append(f"{i + 1} " + " ".join(repr(float(v)) for v in row) + "\n")
        return "".join(lines)

    (tmp_path / "profile.txt").write_text(profile(rig))
    cal = read_argus_calibration(path, profile=tmp_path / "profile.txt")
    test = cloud(100, seed=4)
    np.testing.assert_allclose(cal.rig.project(test), rig.project(test), atol=1e-4)
    (tmp_path / "wrong.txt").write_text(profile(rig, scale=1.05))
    with pytest.raises(CalibrationError, match=r"camera 1.*disagree.*px"):
        read_argus_calibration(path, profile=tmp_path / "wrong.txt")
    with pytest.raises(CalibrationError, match="image size"):
        read_argus_calibration(path)


def test_detection_of_other_files(tmp_path):
    rig = make_rig()
    write_calibration(rig, tmp_path / "calibration.toml")
    assert detect_calibration_format(tmp_path / "calibration.toml") == "calibration.toml"
    (tmp_path / "profile.txt").write_text("1 1000 1920 1080 959.5 539.5 1 0 0 0 0 0\n")
    with pytest.raises(CalibrationError, match="camera profile.*--profile"):
        read_any_calibration(tmp_path / "profile.txt")
    (tmp_path / "notes.txt").write_text("hello\n")
    with pytest.raises(CalibrationError, match="notes.txt.*not a calibration"):
        read_any_calibration(tmp_path / "notes.txt")
    with pytest.raises(CalibrationError, match="not found"):
        read_any_calibration(tmp_path / "absent.toml")


# ------------------------------------------------------------------------------ aniposelib
def test_aniposelib_loads_our_calibration_in_order_and_projects_like_us(tmp_path):
    """Our calibration.toml through a re-statement of aniposelib's load, project and
    triangulate (tests/aniposelib_reference.py; aniposelib itself cannot be installed here)."""
    import aniposelib_reference as anipose

    from batbench.cameras import triangulate

    rig = make_rig(12, dist=[-0.05, 0.01, 0.0008, -0.0005, 0.002])
    path = tmp_path / "calibration.toml"
    write_calibration(rig, path)
    cams = anipose.load(path)
    assert [c.name for c in cams] == list(rig.names)   # 12 cameras: cam_10 not before cam_2
    xyz = cloud()
    ours = rig.project(xyz)                                               # (C, N, 2)
    for c, cam in enumerate(cams):
        np.testing.assert_allclose(cam.project(xyz), ours[c], atol=1e-6)
    np.testing.assert_allclose(read_calibration(path).project(xyz), ours, atol=1e-9)
    # aniposelib triangulates our (distorted) pixels back to the points, as we do; with
    # some views missing too
    uv = ours.copy()
    uv[np.random.default_rng(4).random(uv.shape[:2]) < 0.3] = np.nan
    theirs = anipose.triangulate(cams, uv)
    np.testing.assert_allclose(theirs, xyz, atol=1e-6)
    np.testing.assert_allclose(triangulate(rig, uv), theirs, atol=1e-6)


# ------------------------------------------------------------------------------ --points
@pytest.mark.parametrize("kind", ["calibration.toml", "opencv-yaml", "argus-dlt"])
def test_dltdv_points_with_any_calibration(tmp_path, kind):
    """DLTdv points (bottom-left, 1-based, as clicked on the distorted image) with each
    non-DLT calibration: the observations are the true OpenCV pixels and the rig projects
    like the cameras that made them."""
    from batbench.io import load_dltdv_recording, write_dltdv_points

    dist = None if kind == "argus-dlt" else [-0.08, 0.02, 0.0006, -0.0003, 0.0]
    rig = make_rig(dist=dist)
    xyz = cloud(60, seed=5).reshape(12, 5, 3)
    uv = rig.project(xyz)                                               # (F, C, M, 2)
    names = [f"pt{k + 1}" for k in range(5)]
    points = tmp_path / "xypts.csv"
    write_dltdv_points(points, names, uv, origin="bottom-left", index_base=1,
                       image_height=SIZE[1], axis_labels="XY")
    if kind == "calibration.toml":
        cal = tmp_path / "calibration.toml"
        write_calibration(rig, cal)
    elif kind == "opencv-yaml":
        cal = tmp_path / "rig.yml"
        write_opencv_calibration(rig, cal)
    else:
        fit = cloud(400, seed=6)
        fuv = rig.project(fit)
        coefs = np.stack([fit_dlt(fit, argus_pixels(fuv[c], SIZE[1])) for c in range(len(rig))])
        cal = tmp_path / "w-dlt-coefficients.csv"
        write_dlt_coefficients(cal, coefs)
    rec = load_dltdv_recording(points, cal, fps=500, size=SIZE if kind == "argus-dlt" else None)
    got = rec.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    np.testing.assert_allclose(got, uv, atol=2e-6)                      # %.6f in the CSV
    test = cloud(50, seed=7)
    np.testing.assert_allclose(rec.rig.project(test), rig.project(test), atol=1e-5)
    assert rec.observations.attrs["calibration_format"] == kind
    assert (rec.dlt_coefficients is None) == (dist is not None)


def test_dltdv_points_with_other_calibration_errors(tmp_path):
    from batbench.io import load_dltdv_recording, write_dltdv_points

    rig = make_rig()
    cal = tmp_path / "calibration.toml"
    write_calibration(rig, cal)
    points = tmp_path / "xypts.csv"
    write_dltdv_points(points, ["a"], np.full((3, 2, 1, 2), 100.0), origin="top-left")
    (tmp_path / "profile.txt").write_text("1 1000 1280 800 639.5 399.5 1 0 0 0 0 0\n")
    with pytest.raises(CalibrationError, match=r"calibration\.toml.*--profile profile\.txt"):
        load_dltdv_recording(points, cal, profile=tmp_path / "profile.txt",
                             origin="top-left")
    with pytest.raises(CalibrationError, match=r"calibration\.toml.*1280, 800.*--size 640 480"):
        load_dltdv_recording(points, cal, size=(640, 480), origin="top-left")
    # two cameras' columns for a three-camera calibration
    with pytest.raises(FormatError, match=r"xypts\.csv: 4 columns do not fit 3 camera"):
        load_dltdv_recording(points, cal, origin="top-left")


def test_argus_sba_and_per_camera_profiles_are_named_with_what_to_give(tmp_path):
    """Argus' wand writes three camera files; the two batbench does not read say why and
    which one to give instead."""
    sba = tmp_path / "w-sba-profile.txt"
    sba.write_text("".join(f"1400 639.5 399.5 1 0 -0.1 0.02 0 0 0 1 0 0 0 {k} 0 0\n"
                           for k in range(3)))
    with pytest.raises(CalibrationError, match=r"w-sba-profile\.txt.*bundle adjustment.*"
                                                r"dlt-coefficients.*clicker_profile"):
        read_any_calibration(sba)
    rig = make_rig()
    xyz = cloud(400, seed=1)
    uv = rig.project(xyz)
    coefs = np.stack([fit_dlt(xyz, argus_pixels(uv[c], SIZE[1])) for c in range(len(rig))])
    write_dlt_coefficients(tmp_path / "w-dlt-coefficients.csv", coefs)
    with pytest.raises(CalibrationError, match=r"w-sba-profile\.txt, line 1.*got 17.*sba"):
        read_argus_calibration(tmp_path / "w-dlt-coefficients.csv", profile=sba)
    one = tmp_path / "w-camera-1-profile.txt"
    one.write_text("1 1400 639.5 399.5 1 -0.1 0.02 0 0 0\n")
    with pytest.raises(CalibrationError, match=r"camera-1-profile\.txt.*no image size"):
        read_any_calibration(one)
    with pytest.raises(CalibrationError, match=r"got 10.*no image size.*clicker_profile"):
        read_argus_calibration(tmp_path / "w-dlt-coefficients.csv", profile=one)


def write_argus_xypts(path, uv_cv, height, tracks):
    """``uv_cv (frame, camera, track, 2)`` OpenCV pixels as Argus Clicker writes them: columns
    ``{track}_cam_{n}_x/_y`` in ``sorted()`` order, x as is, y = H - y (formats.md §2.4)."""
    import pandas as pd

    cols = {}
    for t, name in enumerate(tracks):
        for c in range(uv_cv.shape[1]):
            cols[f"{name}_cam_{c + 1}_x"] = uv_cv[:, c, t, 0]
            cols[f"{name}_cam_{c + 1}_y"] = height - uv_cv[:, c, t, 1]
    pd.DataFrame({k: cols[k] for k in sorted(cols)}).to_csv(path, index=False, na_rep="NaN")


def test_argus_clicker_points_with_argus_dlt(tmp_path):
    """An Argus project of 11 cameras (cam_10 sorts before cam_2): its points and DLT read in
    Argus' convention give the true pixels and cameras."""
    from batbench.io import load_dltdv_recording, read_dltdv_points

    rig = make_rig(11)
    fit = cloud(400, seed=8)
    fuv = rig.project(fit)
    coefs = np.stack([fit_dlt(fit, argus_pixels(fuv[c], SIZE[1])) for c in range(len(rig))])
    write_dlt_coefficients(tmp_path / "p-dlt-coefficients.csv", coefs)
    xyz = cloud(30, seed=9).reshape(10, 3, 3)
    uv = rig.project(xyz)                                               # (F, C, M, 2)
    uv[2, 4, 1] = np.nan                                                # not clicked
    write_argus_xypts(tmp_path / "p-xypts.csv", uv, SIZE[1], ["wingtip", "body", "ankle"])
    assert (tmp_path / "p-xypts.csv").read_text().split(",")[0] == "ankle_cam_10_x"
    pts = read_dltdv_points(tmp_path / "p-xypts.csv", n_cameras=11, image_height=SIZE[1])
    assert pts.layout == "Argus" and pts.names == ("ankle", "body", "wingtip")
    order = [2, 1, 0]                                                   # sorted names
    np.testing.assert_allclose(pts.uv, uv[:, :, order], atol=1e-9, equal_nan=True)
    rec = load_dltdv_recording(tmp_path / "p-xypts.csv", tmp_path / "p-dlt-coefficients.csv",
                               size=SIZE, fps=100)
    got = rec.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    np.testing.assert_allclose(got, uv[:, :, order], atol=1e-9, equal_nan=True)
    assert rec.observations.attrs["pixel_convention_of_file"].startswith("Argus")
    test = cloud(50, seed=10)
    np.testing.assert_allclose(rec.rig.project(test), rig.project(test), atol=1e-5)
    # the Argus convention is fixed; a file missing a camera's column is named
    with pytest.raises(FormatError, match=r"p-xypts\.csv.*Argus.*origin"):
        read_dltdv_points(tmp_path / "p-xypts.csv", n_cameras=11, origin="top-left")
    with pytest.raises(FormatError, match=r"p-xypts\.csv.*without 'ankle_cam_12_x'"):
        read_dltdv_points(tmp_path / "p-xypts.csv", n_cameras=12, image_height=SIZE[1])
