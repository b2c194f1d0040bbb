"""Multi-view geometry on a :class:`~batbench.cameras.CameraRig`: triangulation, reprojection
error, epipolar lines.

Shapes: ``C`` cameras, ``N`` points, ``...`` any leading batch axes. Pixels are OpenCV pixels
(distorted, as observed); metres in the world frame.
"""

from __future__ import annotations

import numpy as np

from batbench.cameras.camera import Camera, CameraRig, _apply_K
from batbench.errors import InputError

__all__ = ["triangulate", "reprojection_error", "fundamental_matrix", "epipolar_line",
           "projection_jacobian"]


def _check_uv(rig: CameraRig, uv) -> np.ndarray:
    uv = np.asarray(uv, dtype=float)
    if uv.ndim < 3 or uv.shape[-3] != len(rig) or uv.shape[-1] != 2:
        raise InputError(
            f"uv must have shape (..., C={len(rig)}, N, 2) for a rig of {len(rig)} cameras; "
            f"got {uv.shape}"
        )
    return uv


def triangulate(rig: CameraRig, uv, *, min_views: int = 2) -> np.ndarray:
    """Linear (DLT) triangulation from any subset of at least two views.

    Each view with finite ``(u, v)`` contributes the two rows ``x P₃ - P₁`` and ``y P₃ - P₂``
    of the homogeneous system, where ``(x, y)`` are the undistorted normalised coordinates and
    ``P = [R | t]``; each row is scaled to unit norm and the point is the right singular vector
    of the smallest singular value (Hartley & Zisserman, sec. 12.2). Missing views contribute
    zero rows, so all points are solved in one batched SVD.

    Parameters
    ----------
    rig : CameraRig
        The ``C`` cameras.
    uv : (..., C, N, 2) array_like
        Observed (distorted) OpenCV pixels; NaN where a camera did not see a point.
    min_views : int, keyword-only
        Fewest views a point needs (at least 2).

    Returns
    -------
    (..., N, 3) ndarray
        World points, metres; NaN where fewer than ``min_views`` views are finite.

    Examples
    --------
    >>> from batbench.cameras import Camera, CameraRig
    >>> rig = CameraRig([Camera.look_at("a", (640, 480), 500.0, (0, -2, 0), (0, 0, 0)),
    ...                  Camera.look_at("b", (640, 480), 500.0, (2, 0, 0), (0, 0, 0))])
    >>> xyz = np.array([[0.1, -0.2, 0.3]])
    >>> bool(np.allclose(triangulate(rig, rig.project(xyz)), xyz))
    True
    """
    if min_views < 2:
        raise InputError(f"min_views must be at least 2; got {min_views}")
    uv = _check_uv(rig, uv)
    xy = rig.normalize(uv)  # (..., C, N, 2)
    valid = np.all(np.isfinite(xy), axis=-1)  # (..., C, N)
    xy = np.where(valid[..., None], xy, 0.0)
    Rt = np.concatenate([rig.R, rig.t[:, :, None]], axis=-1)  # (C, 3, 4)
    # rows (..., C, N, 2, 4)
    rows = xy[..., None] * Rt[:, None, None, 2, :] - Rt[:, None, :2, :]
    rows = rows / np.linalg.norm(rows, axis=-1, keepdims=True)
    rows = np.where(valid[..., None, None], rows, 0.0)
    # move cameras next to the row axis: (..., N, C*2, 4)
    rows = np.moveaxis(rows, -4, -3)
    A = rows.reshape(rows.shape[:-3] + (2 * len(rig), 4))
    _, _, vt = np.linalg.svd(A)
    X = vt[..., -1, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        xyz = X[..., :3] / X[..., 3:4]
    n_views = valid.sum(axis=-2)  # (..., N)
    xyz[n_views < min_views] = np.nan
    return xyz


def reprojection_error(rig: CameraRig, xyz, uv) -> np.ndarray:
    """Distance between observed pixels and the projections of 3D points.

    Parameters
    ----------
    rig : CameraRig
        The ``C`` cameras.
    xyz : (..., N, 3) array_like
        World points, metres.
    uv : (..., C, N, 2) array_like
        Observed OpenCV pixels; NaN where missing.

    Returns
    -------
    (..., C, N) ndarray
        Euclidean reprojection error, px; NaN where ``uv`` or ``xyz`` is missing.
    """
    uv = _check_uv(rig, uv)
    pred = rig.project(xyz)
    return np.linalg.norm(pred - uv, axis=-1)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_matrix(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    """Fundamental matrix between the ideal (undistorted) pixels of two cameras.

    Returns
    -------
    (3, 3) ndarray
        ``F`` with ``[u_b, v_b, 1] F [u_a, v_a, 1]ᵀ = 0`` for undistorted OpenCV pixels of the
        same world point, scaled to unit Frobenius norm.
    """
    R_ab = cam_b.R @ cam_a.R.T
    t_ab = cam_b.t - R_ab @ cam_a.t
    E = _skew(t_ab) @ R_ab
    Ka_inv = np.linalg.inv(cam_a.K)
    Kb_inv = np.linalg.inv(cam_b.K)
    F = Kb_inv.T @ E @ Ka_inv
    return F / np.linalg.norm(F)


def epipolar_line(cam_a: Camera, cam_b: Camera, uv_a) -> np.ndarray:
    """Epipolar lines in camera ``b`` of pixels observed in camera ``a``.

    Parameters
    ----------
    cam_a, cam_b : Camera
        The observing camera and the camera the lines are drawn in.
    uv_a : (..., 2) array_like
        Observed (distorted) OpenCV pixels in camera ``a``.

    Returns
    -------
    (..., 3) ndarray
        Coefficients ``(a, b, c)`` with ``a² + b² = 1`` of the line ``a u + b v + c = 0`` in
        camera ``b``'s **undistorted** (ideal pinhole) pixels, so ``a u + b v + c`` is a signed
        distance in px. ``uv_a`` is undistorted exactly first. Without distortion in ``b`` the
        line is exact; with distortion the epipolar curve in ``b``'s raw image is the image of
        this line under :meth:`Camera.distort` — test a raw pixel of ``b`` with
        ``cam_b.undistort(uv_b)``.
    """
    uv_a = np.asarray(uv_a, dtype=float)
    ideal = _apply_K(cam_a.normalize(uv_a), cam_a.K)
    h = np.concatenate([ideal, np.ones(ideal.shape[:-1] + (1,))], axis=-1)
    line = h @ fundamental_matrix(cam_a, cam_b).T
    return line / np.linalg.norm(line[..., :2], axis=-1, keepdims=True)


def projection_jacobian(rig, xyz, step=1e-6):
    """d(pixels)/d(point) ``(..., C, M, 2, 3)`` px/m of points ``xyz (..., M, 3)`` in every
    camera of ``rig``: forward differences, one batched projection (distortion included)."""
    xyz = np.asarray(xyz, dtype=float)
    probes = xyz[None] + step * np.eye(3)[:, *([None] * (xyz.ndim - 1)), :]
    uv = rig.project(np.concatenate([xyz[None], probes]))            # (4, ..., C, M, 2)
    return np.moveaxis((uv[1:] - uv[0]) / step, 0, -1)
