"""Cameras: projection against OpenCV, geometry invariants, triangulation and DLT round trips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from batbench.cameras import (
    Camera,
    CameraRig,
    camera_to_dlt,
    dlt_change_convention,
    dlt_project,
    dlt_to_camera,
    dlt_triangulate,
    epipolar_line,
    fit_dlt,
    fundamental_matrix,
    pixels_from_opencv,
    pixels_to_opencv,
    reprojection_error,
    triangulate,
)
from batbench.errors import CalibrationError, InputError

SIZE = (800, 600)


def random_camera(rng, name="cam", *, n_dist=5, dist_scale=1.0, skew=0.0) -> Camera:
    """A camera on a 2–4 m sphere looking near the origin, with random intrinsics/distortion."""
    pos = rng.normal(size=3)
    pos *= rng.uniform(2.0, 4.0) / np.linalg.norm(pos)
    target = rng.normal(scale=0.1, size=3)
    cam = Camera.look_at(name, SIZE, rng.uniform(500, 1500), pos, target,
                         up=rng.normal(size=3))
    K = cam.K.copy()
    K[1, 1] *= rng.uniform(0.95, 1.05)
    K[0, 2] += rng.uniform(-20, 20)
    K[1, 2] += rng.uniform(-20, 20)
    K[0, 1] = skew
    dist = np.zeros(n_dist)
    if n_dist:
        base = np.array([-0.3, 0.1, 0.002, 0.002, 0.02, 0.05, 0.01, 0.005])[:n_dist]
        dist = base * rng.uniform(-1, 1, size=n_dist) * dist_scale
    return cam.replace(K=K, dist=dist)


def random_rig(rng, n_cam=4, **kw) -> CameraRig:
    return CameraRig([random_camera(rng, f"c{i}", **kw) for i in range(n_cam)])


def points_in_view(rng, n, scale=0.3):
    return rng.normal(scale=scale, size=(n, 3))


# ---- projection --------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_dist=st.sampled_from([4, 5, 8]))
def test_project_equals_cv2_projectpoints(seed, n_dist):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, n_dist=n_dist)
    xyz = points_in_view(rng, 50)
    ours = cam.project(xyz)
    ref, _ = cv2.projectPoints(xyz, cam.rvec, cam.t, cam.K, cam.dist)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), rtol=0, atol=1e-9)


def test_rig_project_batches_over_leading_axes_and_cameras():
    rng = np.random.default_rng(1)
    rig = random_rig(rng, 3)
    xyz = rng.normal(scale=0.3, size=(4, 2, 7, 3))
    uv = rig.project(xyz)
    assert uv.shape == (4, 2, 3, 7, 2)
    for c, cam in enumerate(rig):
        np.testing.assert_allclose(uv[..., c, :, :], cam.project(xyz), atol=1e-12)
    assert rig.in_front(xyz).shape == (4, 2, 3, 7)
    assert rig.in_front(xyz).all()
    assert rig.depth(xyz).shape == (4, 2, 3, 7)


def test_look_at_centre_depth_and_in_front():
    cam = Camera.look_at("c", (640, 480), 500.0, (1.0, -2.0, 0.5), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(cam.center, [1.0, -2.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(cam.project([[0.0, 0.0, 0.0]]), [[319.5, 239.5]], atol=1e-12)
    np.testing.assert_allclose(cam.depth([0.0, 0.0, 0.0]), np.sqrt(5.25), atol=1e-12)
    behind = 2 * cam.center
    assert cam.in_front(np.array([[0.0, 0, 0], behind])).tolist() == [True, False]
    # image "up" is world z: a point above the target is above the centre (smaller v)
    assert cam.project([[0.0, 0.0, 0.1]])[0, 1] < 239.5
    np.testing.assert_allclose(cam.P, cam.K @ np.column_stack([cam.R, cam.t]))
    np.testing.assert_allclose(Camera.from_rodrigues("c", cam.size, cam.K, (), cam.rvec,
                                                     cam.t).R, cam.R, atol=1e-14)


def test_rays_undistort_distort_round_trip():
    rng = np.random.default_rng(2)
    cam = random_camera(rng, n_dist=8)
    xyz = points_in_view(rng, 40)
    uv = cam.project(xyz)
    d = cam.rays(uv)
    expected = xyz - cam.center
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    np.testing.assert_allclose(d, expected, atol=1e-10)
    np.testing.assert_allclose(cam.distort(cam.undistort(uv)), uv, atol=1e-8)
    ideal = cam.replace(dist=()).project(xyz)
    np.testing.assert_allclose(cam.undistort(uv), ideal, atol=1e-8)


def test_in_image_uses_pixel_edges():
    rig = CameraRig([Camera.look_at("a", (10, 20), 10.0, (0, -1, 0), (0, 0, 0))])
    uv = np.array([[[[-0.5, -0.5], [9.5, 19.5], [9.6, 0.0], [0.0, -0.51], [np.nan, 1.0]]]])
    assert rig.in_image(uv).tolist() == [[[True, True, False, False, False]]]
    with pytest.raises(InputError):
        rig.in_image(np.zeros((2, 5, 2)))


def test_rig_container_protocol():
    rng = np.random.default_rng(3)
    rig = random_rig(rng, 3)
    assert rig.names == ("c0", "c1", "c2") and len(rig) == 3
    assert rig["c1"] is rig[1] and rig.index("c2") == 2
    assert rig.centers.shape == (3, 3)
    np.testing.assert_allclose(rig.centers[2], rig[2].center)
    with pytest.raises(KeyError, match="c9"):
        rig["c9"]
    with pytest.raises(CalibrationError, match="unique"):
        CameraRig([rig[0], rig[0]])


# ---- validation --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"K": [[500, 0, 1], [0, 500, 1], [0, 0, 2]]}, "K"),
        ({"K": [[500, 0, 1], [1, 500, 1], [0, 0, 1]]}, "K"),
        ({"K": [[np.nan, 0, 1], [0, 500, 1], [0, 0, 1]]}, "K"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "R"),
        ({"R": np.eye(3) * 1.001}, "R"),
        ({"dist": [0.1, 0.2, 0.3]}, "dist"),
        ({"t": [0.0, np.inf, 0.0]}, "t"),
        ({"size": (0, 480)}, "size"),
    ],
)
def test_camera_validation_names_camera_and_field(change, field):
    cam = Camera.look_at("left_cam", (640, 480), 500.0, (0, -2, 0), (0, 0, 0))
    with pytest.raises(CalibrationError, match=rf"'left_cam'.*'{field}'"):
        cam.replace(**change)


def test_camera_arrays_are_read_only():
    cam = Camera.look_at("c", (640, 480), 500.0, (0, -2, 0), (0, 0, 0))
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0
    assert cam.dist.shape == (5,)


# ---- triangulation -----------------------------------------------------------------------


def test_triangulate_noise_free_with_missing_views():
    rng = np.random.default_rng(4)
    rig = random_rig(rng, 4, n_dist=5)
    xyz = rng.normal(scale=0.3, size=(6, 30, 3))
    uv = rig.project(xyz)
    uv[:, 0, :10] = np.nan  # camera 0 misses 10 points
    uv[:, 1:3, 10:20] = np.nan  # two views left for 10 points
    uv[:, 1:, 20:25] = np.nan  # one view: not triangulable
    out = triangulate(rig, uv)
    assert out.shape == xyz.shape
    good = np.ones(30, bool)
    good[20:25] = False
    np.testing.assert_allclose(out[:, good], xyz[:, good], atol=1e-9)
    assert np.isnan(out[:, ~good]).all()
    err = reprojection_error(rig, out, uv)
    assert err.shape == (6, 4, 30)
    assert np.nanmax(err) < 1e-6


def test_triangulate_rejects_wrong_camera_axis():
    rng = np.random.default_rng(5)
    rig = random_rig(rng, 3)
    with pytest.raises(InputError, match="C=3"):
        triangulate(rig, np.zeros((2, 5, 2)))


def test_triangulate_least_squares_with_noise_is_close():
    rng = np.random.default_rng(6)
    rig = random_rig(rng, 4, n_dist=0)
    xyz = points_in_view(rng, 200)
    uv = rig.project(xyz) + rng.normal(scale=0.5, size=(4, 200, 2))
    out = triangulate(rig, uv)
    # half-pixel noise at ~3 m with f ~ 1000 px: errors of a few mm
    assert np.median(np.linalg.norm(out - xyz, axis=-1)) < 5e-3


# ---- epipolar geometry -------------------------------------------------------------------


def test_epipolar_lines_pass_through_the_matching_points():
    rng = np.random.default_rng(7)
    a, b = random_camera(rng, "a", n_dist=5), random_camera(rng, "b", n_dist=5)
    xyz = points_in_view(rng, 25)
    uv_a, uv_b = a.project(xyz), b.project(xyz)
    lines = epipolar_line(a, b, uv_a)
    ideal_b = b.undistort(uv_b)
    dist_px = (lines[:, :2] * ideal_b).sum(-1) + lines[:, 2]
    np.testing.assert_allclose(dist_px, 0.0, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(lines[:, :2], axis=-1), 1.0)
    F = fundamental_matrix(a, b)
    ha = np.c_[a.undistort(uv_a), np.ones(25)]
    hb = np.c_[ideal_b, np.ones(25)]
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", hb, F, ha), 0.0, atol=1e-9)
    # a point off the line is reported at its distance
    shifted = ideal_b[0] + 3.0 * lines[0, :2]
    assert np.isclose(lines[0, :2] @ shifted + lines[0, 2], 3.0)


# ---- DLT ---------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    origin=st.sampled_from(["top-left", "bottom-left"]),
    index_base=st.sampled_from([0, 1]),
    skew=st.floats(-2.0, 2.0),
)
def test_dlt_round_trip(seed, origin, index_base, skew):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, n_dist=0, skew=skew)
    L = camera_to_dlt(cam, origin=origin, index_base=index_base)
    back = dlt_to_camera(L, cam.size, name="x", origin=origin, index_base=index_base)
    L2 = camera_to_dlt(back, origin=origin, index_base=index_base)
    np.testing.assert_allclose(L2, L, rtol=0, atol=1e-9 * np.abs(L).max())
    np.testing.assert_allclose(back.K, cam.K, atol=1e-7 * cam.K[0, 0])
    np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
    np.testing.assert_allclose(back.center, cam.center, atol=1e-9)


def test_dlt_pixel_conventions_are_consistent():
    rng = np.random.default_rng(8)
    rig = random_rig(rng, 3, n_dist=0)
    xyz = points_in_view(rng, 20)
    uv_cv = rig.project(xyz)
    heights = rig.sizes[:, 1]
    L_bl = np.stack([camera_to_dlt(c, origin="bottom-left", index_base=1) for c in rig])
    uv_bl = pixels_from_opencv(uv_cv, image_height=heights[:, None], origin="bottom-left",
                               index_base=1)
    # bottom-left 1-based is v' = H - v, u' = u + 1
    np.testing.assert_allclose(uv_bl[..., 1], heights[:, None] - uv_cv[..., 1])
    np.testing.assert_allclose(uv_bl[..., 0], uv_cv[..., 0] + 1)
    np.testing.assert_allclose(dlt_project(L_bl, xyz), uv_bl, atol=1e-9)
    np.testing.assert_allclose(
        pixels_to_opencv(uv_bl, image_height=heights[:, None], origin="bottom-left",
                         index_base=1), uv_cv, atol=1e-12)
    # the same 3D from (bottom-left points, bottom-left DLT) and (OpenCV points, OpenCV DLT)
    r_bl = dlt_triangulate(L_bl, uv_bl)
    L_cv = dlt_change_convention(L_bl, image_height=heights, from_origin="bottom-left",
                                 from_index_base=1)
    np.testing.assert_allclose(L_cv, np.stack([camera_to_dlt(c) for c in rig]), rtol=1e-12)
    r_cv = dlt_triangulate(L_cv, uv_cv)
    np.testing.assert_allclose(r_bl.xyz, xyz, atol=1e-9)
    np.testing.assert_allclose(r_cv.xyz, r_bl.xyz, atol=1e-9)
    # and the camera decomposed from the bottom-left DLT is the OpenCV camera
    cams = [dlt_to_camera(L, c.size, name=c.name, origin="bottom-left", index_base=1)
            for L, c in zip(L_bl, rig, strict=True)]
    np.testing.assert_allclose(CameraRig(cams).project(xyz), uv_cv, atol=1e-8)
    assert CameraRig(cams).in_front(xyz).all()


@pytest.mark.parametrize("origin", ["top-left", "bottom-left"])
def test_fit_dlt_recovers_a_pinhole_cameras_dlt(origin):
    """Oracle: control points through an undistorted camera give back its DLT exactly, in the
    pixels' own convention, and with noise the fit stays within the noise."""
    rng = np.random.default_rng(21)
    cam = random_camera(rng, n_dist=0)
    xyz = points_in_view(rng, 60)
    uv = pixels_from_opencv(cam.project(xyz), image_height=cam.size[1], origin=origin,
                            index_base=1)
    truth = camera_to_dlt(cam, origin=origin, index_base=1)
    for refine in (False, True):
        L = fit_dlt(xyz, uv, refine=refine)
        np.testing.assert_allclose(dlt_project(L, xyz), uv, atol=1e-6)
        np.testing.assert_allclose(L, truth, rtol=1e-6, atol=1e-9 * np.abs(truth).max())
    noisy = uv + rng.normal(scale=0.5, size=uv.shape)
    L = fit_dlt(xyz, noisy)
    # the least-squares fit leaves less residual than the true DLT has on noisy points...
    resid = np.linalg.norm(dlt_project(L, xyz) - noisy, axis=-1)
    assert np.mean(resid**2) <= np.mean(np.linalg.norm(uv - noisy, axis=-1) ** 2)
    # ...and reprojects the noise-free points within a fraction of the noise
    assert np.abs(dlt_project(L, xyz) - uv).max() < 0.5


def test_fit_dlt_leaves_lens_distortion_as_residuals():
    """A DLT cannot hold radial distortion: fitted to distorted pixels it leaves residuals that
    grow with the distortion, and none without it."""
    rng = np.random.default_rng(22)
    base = random_camera(rng, n_dist=0)
    xyz = points_in_view(rng, 200)
    medians = []
    for k1 in (0.0, -0.1, -0.3):
        cam = base.replace(dist=np.array([k1, 0.0, 0.0, 0.0]))
        uv = cam.project(xyz)
        resid = np.linalg.norm(dlt_project(fit_dlt(xyz, uv), xyz) - uv, axis=-1)
        medians.append(float(np.median(resid)))
    assert medians[0] < 1e-6 < medians[1] < medians[2], medians


def test_fit_dlt_refuses_too_few_or_coplanar_points():
    rng = np.random.default_rng(23)
    cam = random_camera(rng, n_dist=0)
    xyz = points_in_view(rng, 30)
    with pytest.raises(InputError, match="at least 6"):
        fit_dlt(xyz[:5], cam.project(xyz[:5]))
    with pytest.raises(InputError, match=r"xyz \(N, 3\) and uv \(N, 2\)"):
        fit_dlt(xyz, cam.project(xyz)[:10])
    flat = xyz.copy()
    flat[:, 2] = 0.0
    with pytest.raises(CalibrationError, match="coplanar"):
        fit_dlt(flat, cam.project(flat))


def test_dlt_triangulate_noise_free_and_missing_views():
    rng = np.random.default_rng(9)
    rig = random_rig(rng, 4, n_dist=0)
    L = np.stack([camera_to_dlt(c) for c in rig])
    xyz = rng.normal(scale=0.3, size=(5, 12, 3))
    uv = rig.project(xyz)
    uv[:, 0, :4] = np.nan
    uv[:, 1:, 8:] = np.nan
    r = dlt_triangulate(L, uv)
    assert r.xyz.shape == (5, 12, 3) and r.residual.shape == (5, 12)
    np.testing.assert_allclose(r.xyz[:, :8], xyz[:, :8], atol=1e-9)
    assert np.isnan(r.xyz[:, 8:]).all() and np.isnan(r.residual[:, 8:]).all()
    assert np.all(r.residual[:, :8] < 1e-6)
    assert r.n_views[0].tolist() == [3] * 4 + [4] * 4 + [1] * 4


def test_dlt_residual_is_rms_reprojection_with_2k_minus_3_dof():
    rng = np.random.default_rng(10)
    rig = random_rig(rng, 3, n_dist=0)
    L = np.stack([camera_to_dlt(c) for c in rig])
    xyz = points_in_view(rng, 15)
    uv = rig.project(xyz) + rng.normal(scale=1.0, size=(3, 15, 2))
    r = dlt_triangulate(L, uv)
    d2 = ((dlt_project(L, r.xyz) - uv) ** 2).sum(axis=(-1, -3))
    np.testing.assert_allclose(r.residual, np.sqrt(d2 / (2 * 3 - 3)), rtol=1e-12)


def test_dlt_errors():
    cam = Camera.look_at("c", (640, 480), 500.0, (0, -2, 0.3), (0, 0, 0))
    with pytest.raises(CalibrationError, match="2D"):
        dlt_project(np.ones((2, 8)), np.zeros((1, 3)))
    with pytest.raises(CalibrationError, match="degenerate"):
        dlt_to_camera(np.zeros(11), (640, 480), name="z")
    with pytest.raises(CalibrationError, match="distortion"):
        camera_to_dlt(cam.replace(dist=[0.1, 0, 0, 0]))
    with pytest.raises(InputError, match="origin"):
        camera_to_dlt(cam, origin="centre")
    # a camera whose focal plane holds the world origin has no 11-parameter DLT
    on_plane = Camera.look_at("p", (640, 480), 500.0, (0, -2, 0), (0, 0, 0)).replace(t=[0, 0, 0])
    with pytest.raises(CalibrationError, match="focal plane"):
        camera_to_dlt(on_plane)


def test_pickle_keeps_cameras_frozen_and_equal():
    import pickle

    rng = np.random.default_rng(11)
    rig = random_rig(rng, 2)
    cam = Camera.from_rodrigues("r", SIZE, rig[0].K, rig[0].dist, [0.1, 0.2, 0.3], [0, 0, 1.0])
    rig = CameraRig([*rig, cam])
    back = pickle.loads(pickle.dumps(rig))
    assert back.names == rig.names
    assert not back[0].K.flags.writeable
    np.testing.assert_array_equal(back[2].rvec, [0.1, 0.2, 0.3])
    xyz = points_in_view(rng, 5)
    np.testing.assert_array_equal(back.project(xyz), rig.project(xyz))


def test_projection_jacobian_equals_the_pinhole_derivative():
    """Without distortion, u = K (R X + t) / z: d uv / d X = [f/z, 0, -f x/z²] R per row."""
    from batbench.cameras import projection_jacobian

    rng = np.random.default_rng(8)
    rig = random_rig(rng, 3, n_dist=0)
    xyz = points_in_view(rng, 5)
    J = projection_jacobian(rig, xyz)                                  # (C, M, 2, 3)
    assert J.shape == (3, 5, 2, 3)
    for c, cam in enumerate(rig):
        x = xyz @ cam.R.T + cam.t                                      # camera frame
        for m in range(5):
            X, Y, Z = x[m]
            d = np.array([[1 / Z, 0, -X / Z**2], [0, 1 / Z, -Y / Z**2]])
            expected = cam.K[:2, :2] @ d @ cam.R
            np.testing.assert_allclose(J[c, m], expected, rtol=1e-4, atol=1e-3)
    # batched over leading axes: the same numbers
    np.testing.assert_allclose(projection_jacobian(rig, xyz[None])[0], J)
