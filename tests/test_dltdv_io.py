"""DLTdv / easyWand files: layouts, conventions, round trips, named errors."""

from __future__ import annotations

import numpy as np
import pytest

from batbench.errors import CalibrationError, FormatError, InputError
from batbench.io import (
    EasyWandProfile,
    distort_easywand,
    read_dlt_coefficients,
    read_dltdv_offsets,
    read_dltdv_points,
    read_dltdv_residuals,
    read_dltdv_xyz,
    read_easywand_profile,
    read_marker_map,
    undistort_easywand,
    write_dlt_coefficients,
    write_dltdv_points,
    write_dltdv_xyzpts,
    write_dltdv_xyzres,
)


def _xypts(tmp_path, header, rows, name="xypts.csv"):
    path = tmp_path / name
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    return path


# ---- coefficients ------------------------------------------------------------------------


def test_dlt_coefficients_layout_and_round_trip(tmp_path):
    c = np.arange(33, dtype=float).reshape(3, 11) + 0.125
    write_dlt_coefficients(tmp_path / "d.csv", c)
    rows = (tmp_path / "d.csv").read_text().splitlines()
    assert len(rows) == 11 and all(len(r.split(",")) == 3 for r in rows)
    np.testing.assert_array_equal(read_dlt_coefficients(tmp_path / "d.csv"), c)


def test_dlt_coefficients_errors(tmp_path):
    (tmp_path / "2d.csv").write_text("\n".join(["1,2"] * 8))
    with pytest.raises(CalibrationError, match=r"2d\.csv.*2D"):
        read_dlt_coefficients(tmp_path / "2d.csv")
    (tmp_path / "x.csv").write_text("\n".join(["1,2"] * 10))
    with pytest.raises(CalibrationError, match="11"):
        read_dlt_coefficients(tmp_path / "x.csv")
    (tmp_path / "h.csv").write_text("cam1,cam2\n" + "\n".join(["1,2"] * 11))
    with pytest.raises(CalibrationError, match="numbers only"):
        read_dlt_coefficients(tmp_path / "h.csv")
    (tmp_path / "n.csv").write_text("\n".join(["1,NaN"] * 11))
    with pytest.raises(CalibrationError, match="non-finite"):
        read_dlt_coefficients(tmp_path / "n.csv")


# ---- profiles ----------------------------------------------------------------------------


def test_profile_parse_and_distortion_round_trip(tmp_path):
    (tmp_path / "p.txt").write_text("1 526 640 512 320 256 1 -0.3 0.11 0.001 -0.002 0.01\n"
                                    "2 800 640 512 330 250 1 0 0 0 0 0\n")
    prof = read_easywand_profile(tmp_path / "p.txt")
    assert [p.camera_index for p in prof] == [1, 2]
    assert prof[0].has_distortion and not prof[1].has_distortion
    np.testing.assert_array_equal(prof[0].dist, [-0.3, 0.11, 0.001, -0.002, 0.01])
    rng = np.random.default_rng(0)
    uv = rng.uniform([20, 20], [620, 490], size=(2, 50, 2))
    und = undistort_easywand(uv, prof)
    np.testing.assert_allclose(distort_easywand(und, prof), uv, atol=1e-8)
    np.testing.assert_allclose(und[1], uv[1], atol=1e-12)  # zero distortion: identity
    # distortion is about the principal point: it stays fixed
    np.testing.assert_allclose(undistort_easywand([320.0, 256.0], prof[0]), [320, 256])
    # barrel (k1 < 0): undistorted points move outwards
    r_d = np.linalg.norm(uv[0] - [320, 256], axis=-1)
    r_u = np.linalg.norm(und[0] - [320, 256], axis=-1)
    assert np.all(r_u > r_d)
    # the MATLAB fixed point converges to the same answer
    np.testing.assert_allclose(undistort_easywand(uv, prof, n_iter=60), und, atol=1e-6)


def test_profile_errors(tmp_path):
    (tmp_path / "p.txt").write_text("1 526 640 512 320 256 1 0 0\n")
    with pytest.raises(CalibrationError, match=r"line 1.*12 columns"):
        read_easywand_profile(tmp_path / "p.txt")
    (tmp_path / "q.txt").write_text("1 -526 640 512 320 256 1 0 0 0 0 0\n")
    with pytest.raises(CalibrationError, match="focal"):
        read_easywand_profile(tmp_path / "q.txt")
    prof = EasyWandProfile(1, 500.0, 640, 480, 320, 240, 1.0, 0, 0, 0, 0, 0)
    with pytest.raises(InputError, match="profiles"):
        undistort_easywand(np.zeros((3, 4, 2)), [prof, prof])


# ---- points ------------------------------------------------------------------------------


@pytest.mark.parametrize("axes", ["XY", "UV"])
def test_points_layout_and_conventions(tmp_path, axes):
    names = ["wrist", "tip"]
    header = [f"{n}_cam{j}_{a}" for n in names for j in (1, 2) for a in axes]
    # frame 0: wrist cam1 (11, 21), cam2 (12, 22); tip cam1 (13, 23), cam2 missing
    rows = [["11", "21", "12", "22", "13", "23", "NaN", "NaN"], ["NaN"] * 8]
    path = _xypts(tmp_path, header, rows)
    pts = read_dltdv_points(path, n_cameras=2, image_height=[100, 200])
    assert pts.names == ("wrist", "tip")
    assert pts.uv.shape == (2, 2, 2, 2)  # frame, camera, point, uv
    assert pts.origin_assumed == "bottom-left" and pts.index_base_assumed == 1
    # bottom-left 1-based -> OpenCV: u - 1, H - v
    np.testing.assert_allclose(pts.uv[0, 0, 0], [10, 100 - 21])
    np.testing.assert_allclose(pts.uv[0, 1, 0], [11, 200 - 22])
    np.testing.assert_allclose(pts.uv[0, 0, 1], [12, 100 - 23])
    assert np.isnan(pts.uv[0, 1, 1]).all() and np.isnan(pts.uv[1]).all()
    np.testing.assert_allclose(pts.file_uv()[0, 0, 0], [11, 21])
    top = read_dltdv_points(path, n_cameras=2, origin="top-left")
    np.testing.assert_allclose(top.uv[0, 1, 0], [11, 21])
    assert top.image_height is None


def test_points_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 500, size=(5, 3, 2, 2)).round(6)
    uv[1, 2, 0] = np.nan
    write_dltdv_points(tmp_path / "p.csv", ["a", "b"], uv, origin="bottom-left",
                       image_height=512, axis_labels="XY")
    back = read_dltdv_points(tmp_path / "p.csv", n_cameras=3, image_height=512)
    np.testing.assert_allclose(back.uv, uv, atol=1e-9)
    assert (tmp_path / "p.csv").read_text().splitlines()[0].startswith("a_cam1_X,a_cam1_Y,a_cam2")


def test_points_errors(tmp_path):
    header = [f"pt1_cam{j}_{a}" for j in (1, 2) for a in "XY"]
    path = _xypts(tmp_path, header, [["1"] * 4])
    with pytest.raises(FormatError, match=r"4 columns do not fit 3 camera"):
        read_dltdv_points(path, n_cameras=3, image_height=100)
    with pytest.raises(InputError, match="image_height"):
        read_dltdv_points(path, n_cameras=2)
    swapped = _xypts(tmp_path, [header[0], header[1], "pt1_cam2_Y", "pt1_cam2_X"], [["1"] * 4],
                     name="s.csv")
    with pytest.raises(FormatError, match=r"column 3 is 'pt1_cam2_Y'"):
        read_dltdv_points(swapped, n_cameras=2, origin="top-left")
    ragged = tmp_path / "r.csv"
    ragged.write_text(",".join(header) + "\n1,2,3\n")
    with pytest.raises(FormatError, match="columns"):
        read_dltdv_points(ragged, n_cameras=2, origin="top-left")


# ---- 3D, residuals, offsets --------------------------------------------------------------


def test_xyz_and_residuals_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    xyz = rng.normal(size=(6, 2, 3))
    xyz[2, 1] = np.nan
    write_dltdv_xyzpts(tmp_path / "xyzpts.csv", ["pt1", "pt2"], xyz)
    text = (tmp_path / "xyzpts.csv").read_text().splitlines()
    assert text[0] == "pt1_X,pt1_Y,pt1_Z,pt2_X,pt2_Y,pt2_Z"
    assert text[3].split(",")[3:] == ["NaN"] * 3
    assert len(text[1].split(",")[0].split(".")[1]) == 6  # %.6f
    names, back = read_dltdv_xyz(tmp_path / "xyzpts.csv")
    assert names == ("pt1", "pt2")
    np.testing.assert_allclose(back, xyz, atol=5e-7)
    res = np.abs(rng.normal(size=(6, 2)))
    write_dltdv_xyzres(tmp_path / "xyzres.csv", names, res)
    rn, rb = read_dltdv_residuals(tmp_path / "xyzres.csv")
    assert rn == names
    np.testing.assert_allclose(rb, res, atol=5e-7)


def test_xyz_ci_and_filt_headers(tmp_path):
    ci = tmp_path / "xyzCI.csv"
    ci.write_text("pt1_X+-CI,pt1_Y+-CI,pt1_Z+-CI\n0.1,0.2,0.3\n")
    assert read_dltdv_xyz(ci).names == ("pt1",)
    filt = tmp_path / "xyzFilt.csv"
    filt.write_text("pt1filt_X,pt1filt_Y,pt1filt_Z\n0.1,0.2,0.3\n")
    assert read_dltdv_xyz(filt).names == ("pt1",)
    bad = tmp_path / "bad.csv"
    bad.write_text("pt1_X,pt1_Y,pt2_Z\n0.1,0.2,0.3\n")
    with pytest.raises(FormatError, match="_X, _Y, _Z"):
        read_dltdv_xyz(bad)


def test_offsets(tmp_path):
    path = tmp_path / "offsets.csv"
    path.write_text("cam1_offset,cam2_offset\n0.000000,0.500000\n0.000000,0.500000\n")
    np.testing.assert_array_equal(read_dltdv_offsets(path), [[0, 0.5], [0, 0.5]])


# ---- marker maps -------------------------------------------------------------------------


def test_marker_map(tmp_path):
    path = tmp_path / "map.toml"
    path.write_text('[markers]\npt1 = "left_wrist"\npt4 = "left_d3_tip"\n')
    assert read_marker_map(path) == {"pt1": "left_wrist", "pt4": "left_d3_tip"}
    valid = ["left_wrist", "left_d3_tip", "body_front"]
    assert read_marker_map(path, valid_markers=valid, point_names=["pt1", "pt4"])
    with pytest.raises(FormatError, match=r"unknown marker name\(s\) \['left_d3_tip'\]"):
        read_marker_map(path, valid_markers=["left_wrist"])
    with pytest.raises(FormatError, match=r"\['pt4'\] are not in the points file"):
        read_marker_map(path, point_names=["pt1"])
    path.write_text('[markers]\npt1 = "left_wrist"\npt2 = "left_wrist"\n')
    with pytest.raises(FormatError, match="both map"):
        read_marker_map(path)
    path.write_text('[points]\npt1 = "left_wrist"\n')
    with pytest.raises(FormatError, match=r"\[markers\]"):
        read_marker_map(path)


def test_marker_map_custom_markers(tmp_path):
    from batbench.io import CustomMarker
    from batbench.model import load

    model = load("bat52")
    path = tmp_path / "map.toml"
    path.write_text('[markers]\npt1 = "left_wrist"\n'
                    'pt7 = { segment = "body", name = "sternum" }\n'
                    'pt8 = { segment = "left_radius", name = "forearm", offset = [0.03, 0, 0] }\n')
    got = read_marker_map(path, valid_markers=model.marker_names,
                          segments=model.segment_labels)
    assert got == {"pt1": "left_wrist", "pt7": CustomMarker("sternum", "body"),
                   "pt8": CustomMarker("forearm", "left_radius", (0.03, 0.0, 0.0))}
    for text, message in [
        ('pt7 = { segment = "tail_fin", name = "x" }', "segment 'tail_fin'.*segments are body"),
        ("pt7 = 3", "neither a model marker name"),
        ('pt7 = { name = "x" }', "needs segment"),
        ('pt7 = { segment = "body", name = "x", offset = [1, 2] }', r"offset must be \[x, y, z\]"),
        ('pt7 = { segment = "body", name = "left_wrist" }', "the model's own markers"),
    ]:
        path.write_text("[markers]\n" + text + "\n")
        with pytest.raises(FormatError, match=message):
            read_marker_map(path, valid_markers=model.marker_names,
                            segments=model.segment_labels)
