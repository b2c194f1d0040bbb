"""Real-data oracles: other labs' DLTdv reconstructions must come back from their own 2D points.

Data: ../shared/realdata (see its README.md); skipped, saying why, when absent. The labs' files
are read from there and never copied into the repository (no licence).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from batbench.cameras import (
    CameraRig,
    dlt_change_convention,
    dlt_project,
    dlt_to_camera,
    dlt_triangulate,
    triangulate,
)
from batbench.io import (
    check_camera_count,
    distort_easywand,
    read_dlt_coefficients,
    read_dltdv_offsets,
    read_dltdv_points,
    read_dltdv_residuals,
    read_dltdv_xyz,
    read_easywand_profile,
    undistort_easywand,
)

# DLTdv writes %.6f: 5e-7 of rounding in the 2D points, in its 3D and in its residuals
XYZ_TOL_M = 1e-6
RES_TOL_PX = 2e-6

STARLING_SIZES = [(1272, 1024), (1264, 1024), (1264, 1024), (1024, 1024)]  # dvProject movsizes
CAVE_SIZE = (640, 512)  # the profile's 320 is a typo (README); digitised v reaches 504


@pytest.fixture(scope="module")
def starling(realdata_dir):
    d = realdata_dir / "leojw_starling_windtunnel" / "original" / "Bird3_25-06-2019"
    coefs = read_dlt_coefficients(d / "calib_02_dltCoefs.csv")
    points = read_dltdv_points(d / "r07_xypts.csv", n_cameras=coefs.shape[0],
                               origin="bottom-left", index_base=1,
                               image_height=[h for _, h in STARLING_SIZES])
    return d, coefs, points


def cave_sets(realdata_dir):
    base = realdata_dir / "beleyur_ushichka_cave_bats"
    coefs = base / "2018-08-17_P03_1000_speaker_playback" / "2018-08-17_wand_dltCoefs_round4.csv"
    return [
        (base / "2018-08-17_P000_15000_bat_trajs" / "DLTdv7_data_20180817-P000-15000", coefs),
        (base / "2018-08-17_P03_1000_speaker_playback" / "DLTdv7_data_2018-08-17_P03_1000TMC",
         coefs),
    ]


def _check_against_dltdv(prefix, coefs, points):
    """Our DLTdv reconstruction of ``points`` against the lab's xyzpts / xyzres files."""
    ref = read_dltdv_xyz(f"{prefix}xyzpts.csv")
    res = read_dltdv_residuals(f"{prefix}xyzres.csv")
    assert ref.names == points.names == res.names
    out = dlt_triangulate(coefs, points.file_uv())
    np.testing.assert_array_equal(np.isnan(out.xyz), np.isnan(ref.xyz))
    np.testing.assert_array_equal(np.isnan(out.residual), np.isnan(res.residual))
    xyz_err = np.nanmax(np.abs(out.xyz - ref.xyz))
    res_err = np.nanmax(np.abs(out.residual - res.residual))
    assert xyz_err < XYZ_TOL_M, xyz_err
    assert res_err < RES_TOL_PX, res_err
    return out, ref


def test_starling_dltdv_reconstruction_is_reproduced(starling):
    d, coefs, points = starling
    assert points.names == ("pt1", "pt2", "pt3", "pt4")
    assert points.uv.shape == (811, 4, 4, 2)
    out, ref = _check_against_dltdv(d / "r07_", coefs, points)
    assert np.isfinite(ref.xyz).all(-1).any(-1).sum() == 335  # 3D in 335 frames (README)
    assert np.nanmedian(out.residual) == pytest.approx(3.44, abs=0.01)
    assert np.all(read_dltdv_offsets(d / "r07_offsets.csv") == 0)


def test_starling_conventions_and_cameras_agree(starling):
    d, coefs, points = starling
    heights = np.array([h for _, h in STARLING_SIZES])
    ref = read_dltdv_xyz(d / "r07_xyzpts.csv").xyz
    # convert both the points (at import) and the coefficients to OpenCV: the same 3D
    coefs_cv = dlt_change_convention(coefs, image_height=heights, from_origin="bottom-left",
                                     from_index_base=1)
    out_cv = dlt_triangulate(coefs_cv, points.uv)
    assert np.nanmax(np.abs(out_cv.xyz - ref)) < XYZ_TOL_M
    # the decomposed cameras project like the coefficients, and see the bird in front of them
    rig = CameraRig([dlt_to_camera(c, s, name=f"cam{i + 1}", origin="bottom-left", index_base=1)
                     for i, (c, s) in enumerate(zip(coefs, STARLING_SIZES, strict=True))])
    seen = ref[np.isfinite(ref).all(-1)]
    np.testing.assert_allclose(rig.project(seen), dlt_project(coefs_cv, seen), atol=1e-6)
    assert rig.in_front(seen).all()
    assert rig.in_image(rig.project(seen)).mean() > 0.99
    # the linear camera triangulation agrees with DLTdv's to well under a millimetre (median)
    lin = triangulate(rig, points.uv)
    assert np.nanmedian(np.linalg.norm(lin - ref, axis=-1)) < 5e-4
    # reading the file with the wrong origin gives mirrored cameras: the bird is behind them
    wrong = [dlt_to_camera(c, s, name="w", origin="top-left", index_base=1)
             for c, s in zip(coefs, STARLING_SIZES, strict=True)]
    assert not any(cam.in_front(seen).any() for cam in wrong)


def test_starling_profile_matches_coefficients(realdata_dir, starling):
    d, coefs, _ = starling
    path = realdata_dir / "leojw_starling_windtunnel" / "original" / "camProfiles_profile.txt"
    profiles = read_easywand_profile(path)
    assert [(p.width, p.height) for p in profiles] == STARLING_SIZES
    assert not any(p.has_distortion for p in profiles)
    assert check_camera_count(path, d / "calib_02_dltCoefs.csv") == 4


def test_cave_bat_dltdv_reconstruction_is_reproduced(realdata_dir):
    for prefix, coefs_path in cave_sets(realdata_dir):
        coefs = read_dlt_coefficients(coefs_path)
        assert coefs.shape == (3, 11)
        points = read_dltdv_points(f"{prefix}xypts.csv", n_cameras=3, image_height=CAVE_SIZE[1])
        out, ref = _check_against_dltdv(prefix, coefs, points)
        # no sub-frame offsets to apply, and DLTdv's 95 % CIs exist exactly where its 3D does
        assert np.all(read_dltdv_offsets(f"{prefix}offsets.csv") == 0)
        ci = read_dltdv_xyz(f"{prefix}xyzCI.csv")
        assert ci.names == ref.names
        np.testing.assert_array_equal(np.isnan(ci.xyz), np.isnan(ref.xyz))
        assert np.nanmin(ci.xyz) > 0
        assert np.all(out.n_views[np.isfinite(out.residual)] >= 2)


def test_cave_bat_easywand_undistortion_fits_its_dlt(realdata_dir):
    """easyWand fitted the 2018-07-28 DLT on undistorted wand points: undistorting them with
    the night's profile must shrink the DLT residual to easyWand's (0.34-0.41 px)."""
    base = realdata_dir / "beleyur_ushichka_cave_bats" / "2018-07-28_calibration"
    coefs = read_dlt_coefficients(base / "round3_2018-07-28_dltCoefs.csv")
    profiles = read_easywand_profile(base / "round3_cameraprofiles_profile.txt")
    # the profile file holds the initial k1; the fitted k1 per camera is in easyWand's camud
    camud = np.genfromtxt(base / "export" / "undistortion_camud_tdata.csv", delimiter=",",
                          names=True)
    fitted = [dataclasses.replace(p, r2=float(k1))
              for p, k1 in zip(profiles, camud["k1"], strict=True)]
    wand = read_dltdv_points(base / "export" / "wand_xypts_raw.csv", n_cameras=3,
                             origin="bottom-left", image_height=CAVE_SIZE[1])
    raw = wand.file_uv()  # the profile's principal point is in the points' own convention

    def median_residual(uv):
        return float(np.nanmedian(dlt_triangulate(coefs, uv).residual))

    undistorted = median_residual(undistort_easywand(raw, fitted))
    assert undistorted < 0.40
    assert median_residual(raw) > 3 * undistorted
    # the polynomial applied the wrong way round is worse than none
    assert median_residual(distort_easywand(raw, fitted)) > median_residual(raw)
    # MATLAB's 3-iteration fixed point (camud n_iter) is within 0.01 px of the exact inverse
    three = median_residual(undistort_easywand(raw, fitted, n_iter=int(camud["n_iter"][0])))
    assert abs(three - undistorted) < 0.01
