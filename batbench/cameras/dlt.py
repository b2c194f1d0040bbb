"""The 11-parameter DLT of DLTdv, easyWand, Argus and XMALab, and its relation to cameras.

A DLT column ``L (11,)`` maps a world point to pixels by::

    u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    v = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)

i.e. ``L`` is a projection matrix ``P (3, 4)`` scaled so that ``P[2, 3] == 1``. The coefficients
silently encode the pixel convention of the points they were fitted on (reference/formats.md
§2.9). Two conventions are spelled here by ``origin`` and ``index_base``:

- ``origin="top-left"``: ``v`` grows downwards (OpenCV, DLTdv8);
  ``origin="bottom-left"``: ``v`` grows upwards (DLTdv 5–7, Argus, "Hedrick style").
- ``index_base``: the coordinate of the centre of the first pixel (0 OpenCV, 1 MATLAB).

With ``H`` the image height, an OpenCV pixel ``(u, v)`` is ``(u + b, v + b)`` top-left and
``(u + b, H - 1 - v + b)`` bottom-left with base ``b``; bottom-left 1-based is ``v' = H - v``,
the XMALab ``yinvert`` + ``offset1`` export. (DLTdv8's own "flip" uses ``|y - H|``, one pixel
apart; see formats.md.)

Functions working on DLT coefficients directly (:func:`dlt_project`,
:func:`dlt_triangulate`) work in whatever convention the coefficients and points share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from batbench.cameras.camera import Camera
from batbench.errors import CalibrationError, InputError

__all__ = [
    "ORIGINS",
    "DltReconstruction",
    "camera_to_dlt",
    "dlt_to_camera",
    "dlt_to_projection",
    "dlt_change_convention",
    "projection_to_dlt",
    "dlt_project",
    "dlt_triangulate",
    "fit_dlt",
    "pixels_to_opencv",
    "pixels_from_opencv",
    "pixel_convention_matrix",
]

ORIGINS = ("top-left", "bottom-left")


def _check_convention(origin: str, index_base: int) -> None:
    if origin not in ORIGINS:
        raise InputError(f"origin must be one of {ORIGINS}; got {origin!r}")
    if index_base not in (0, 1):
        raise InputError(f"index_base must be 0 or 1; got {index_base!r}")


def pixel_convention_matrix(image_height: float, *, origin: str, index_base: int) -> np.ndarray:
    """Homogeneous ``(3, 3)`` map from OpenCV pixels to the pixels of a convention.

    ``[u', v', 1] = A @ [u, v, 1]`` where ``(u, v)`` are OpenCV pixels (top-left, 0-based) and
    ``(u', v')`` those of ``origin``/``index_base`` (see the module docstring).
    """
    _check_convention(origin, index_base)
    b = float(index_base)
    if origin == "top-left":
        return np.array([[1.0, 0.0, b], [0.0, 1.0, b], [0.0, 0.0, 1.0]])
    return np.array([[1.0, 0.0, b], [0.0, -1.0, image_height - 1.0 + b], [0.0, 0.0, 1.0]])


def pixels_to_opencv(uv, *, image_height=None, origin: str, index_base: int) -> np.ndarray:
    """Convert pixels ``(..., 2)`` of a convention to OpenCV pixels (top-left, 0-based).

    Parameters
    ----------
    uv : (..., 2) array_like
        Pixels in the ``origin``/``index_base`` convention; NaN stays NaN.
    image_height : float or array_like, keyword-only
        Image height(s), px, broadcast against ``uv[..., 1]`` (for ``uv (..., C, N, 2)`` pass
        ``heights[:, None]``). Required for ``origin="bottom-left"``.
    origin : {"top-left", "bottom-left"}, keyword-only
    index_base : {0, 1}, keyword-only
    """
    _check_convention(origin, index_base)
    uv = np.array(uv, dtype=float)
    out = uv - index_base
    if origin == "bottom-left":
        if image_height is None:
            raise InputError("converting bottom-left pixels needs image_height")
        out[..., 1] = np.asarray(image_height, dtype=float) - 1.0 - out[..., 1]
    return out


def pixels_from_opencv(uv, *, image_height=None, origin: str, index_base: int) -> np.ndarray:
    """Convert OpenCV pixels ``(..., 2)`` to the ``origin``/``index_base`` convention.

    The inverse of :func:`pixels_to_opencv` (same parameters).
    """
    _check_convention(origin, index_base)
    out = np.array(uv, dtype=float)
    if origin == "bottom-left":
        if image_height is None:
            raise InputError("converting to bottom-left pixels needs image_height")
        out[..., 1] = np.asarray(image_height, dtype=float) - 1.0 - out[..., 1]
    return out + index_base


def _as_coefs(coefs, *, single_ok: bool = True) -> tuple[np.ndarray, bool]:
    c = np.asarray(coefs, dtype=float)
    single = c.ndim == 1
    if single and single_ok:
        c = c[None]
    if c.ndim != 2 or c.shape[1] != 11:
        if c.ndim == 2 and c.shape[1] == 8:
            raise CalibrationError("8 DLT coefficients per camera is a 2D (planar) DLT, which "
                                   "batbench does not support; supply the 11-coefficient 3D DLT")
        raise CalibrationError(f"DLT coefficients must have shape (C, 11); got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise CalibrationError("DLT coefficients contain non-finite numbers")
    return c, single


def dlt_to_projection(coefs) -> np.ndarray:
    """DLT coefficients ``(..., 11)`` → projection matrices ``(..., 3, 4)`` with ``P[2,3] = 1``."""
    c = np.asarray(coefs, dtype=float)
    return np.concatenate([c, np.ones(c.shape[:-1] + (1,))], axis=-1).reshape(c.shape[:-1] + (3, 4))


def projection_to_dlt(P) -> np.ndarray:
    """Projection matrices ``(..., 3, 4)`` → DLT coefficients ``(..., 11)`` (scaled by ``P[2,3]``).

    Raises :class:`CalibrationError` when ``P[2, 3]`` is 0 (the world origin lies in the
    camera's focal plane; no 11-parameter DLT exists for that world frame).
    """
    P = np.asarray(P, dtype=float)
    p34 = P[..., 2, 3]
    scale = np.abs(P[..., :, :]).max(axis=(-2, -1))
    if np.any(np.abs(p34) <= 1e-12 * scale):
        raise CalibrationError("P[2, 3] is zero: the world origin is in the camera's focal plane "
                               "and the 11-parameter DLT cannot represent this camera")
    L = P / p34[..., None, None]
    return L.reshape(P.shape[:-2] + (12,))[..., :11]


def dlt_change_convention(
    coefs,
    *,
    image_height,
    from_origin: str,
    from_index_base: int,
    to_origin: str = "top-left",
    to_index_base: int = 0,
) -> np.ndarray:
    """Re-express DLT coefficients for pixels of another convention.

    Parameters
    ----------
    coefs : (C, 11) or (11,) array_like
    image_height : float or (C,) array_like, keyword-only
        Image height(s), px.
    from_origin, from_index_base : keyword-only
        Convention the coefficients were fitted in.
    to_origin, to_index_base : keyword-only
        Wanted convention (default OpenCV: top-left, 0-based).

    Returns
    -------
    (C, 11) or (11,) ndarray
        Coefficients that map world points to the same image positions in the new convention;
        converting the points with :func:`pixels_to_opencv` and the coefficients with this
        gives the same 3D reconstruction.
    """
    c, single = _as_coefs(coefs)
    heights = np.broadcast_to(np.asarray(image_height, dtype=float), (c.shape[0],))
    out = []
    for ci, h in zip(c, heights, strict=True):  # a loop over cameras (a handful), not points
        a_from = pixel_convention_matrix(h, origin=from_origin, index_base=from_index_base)
        a_to = pixel_convention_matrix(h, origin=to_origin, index_base=to_index_base)
        out.append(projection_to_dlt(a_to @ np.linalg.solve(a_from, dlt_to_projection(ci))))
    out = np.stack(out)
    return out[0] if single else out


def camera_to_dlt(
    camera: Camera,
    *,
    origin: str = "top-left",
    index_base: int = 0,
    allow_distortion: bool = False,
) -> np.ndarray:
    """The 11 DLT coefficients of a camera, for pixels of a given convention.

    Parameters
    ----------
    camera : Camera
    origin : {"top-left", "bottom-left"}, keyword-only
        Pixel origin the coefficients should assume.
    index_base : {0, 1}, keyword-only
        Coordinate of the first pixel centre.
    allow_distortion : bool, keyword-only
        A DLT cannot hold lens distortion. By default a camera with nonzero distortion raises
        :class:`CalibrationError`; with ``True`` the DLT maps to *undistorted* pixels.

    Returns
    -------
    (11,) ndarray
    """
    if np.any(camera.dist) and not allow_distortion:
        raise CalibrationError(
            f"camera {camera.name!r} has lens distortion {camera.dist.tolist()}, which a DLT "
            "cannot represent; pass allow_distortion=True to get the DLT of undistorted pixels"
        )
    A = pixel_convention_matrix(camera.size[1], origin=origin, index_base=index_base)
    return projection_to_dlt(A @ camera.P)


def dlt_to_camera(
    coefs,
    size,
    *,
    name: str,
    origin: str = "top-left",
    index_base: int = 0,
) -> Camera:
    """Decompose 11 DLT coefficients into a :class:`Camera` (OpenCV pixels, no distortion).

    The coefficients are first converted from the ``origin``/``index_base`` pixel convention
    they were fitted in to OpenCV pixels, then ``P = K [R | t]`` is recovered by an RQ
    decomposition. The sign of ``P`` is fixed so that ``det R = +1`` with a positive-diagonal
    ``K``; ``K`` keeps the fitted skew ``K[0, 1]`` and is scaled to ``K[2, 2] = 1``.

    Parameters
    ----------
    coefs : (11,) array_like
    size : (int, int)
        Image ``(width, height)``, px (the height is needed for bottom-left coefficients).
    name : str, keyword-only
    origin, index_base : keyword-only
        Convention of the pixels the DLT was fitted on.

    Returns
    -------
    Camera

    Raises
    ------
    CalibrationError
        When the coefficients are not finite, not 11, degenerate (rank < 3), or describe a
        mirrored camera (points in front would need a left-handed frame), usually the sign of a
        wrong ``origin``.
    """
    c, single = _as_coefs(coefs)
    if not single:
        raise CalibrationError(
            f"dlt_to_camera takes one camera's (11,) coefficients; got {c.shape}"
        )
    A = pixel_convention_matrix(size[1], origin=origin, index_base=index_base)
    P = np.linalg.solve(A, dlt_to_projection(c[0]))
    M = P[:, :3]
    det = np.linalg.det(M)
    if not abs(det) > 1e-12 * np.abs(M).max() ** 3:
        raise CalibrationError(f"camera {name!r}: DLT coefficients are degenerate (rank < 3)")
    P = P * np.sign(det)
    Kr, Q = scipy.linalg.rq(P[:, :3])
    D = np.diag(np.sign(np.diag(Kr)))
    Kr = Kr @ D
    R = D @ Q
    t = np.linalg.solve(Kr, P[:, 3])
    K = Kr / Kr[2, 2]
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    K[2, 2] = 1.0
    if np.linalg.det(R) < 0:  # pragma: no cover - excluded by the sign of det(M)
        raise CalibrationError(f"camera {name!r}: DLT describes a mirrored camera")
    return Camera(name, tuple(size), K, (), R, t)


def dlt_project(coefs, xyz) -> np.ndarray:
    """Project world points with DLT coefficients.

    Parameters
    ----------
    coefs : (C, 11) or (11,) array_like
    xyz : (..., N, 3) array_like
        World points in the DLT's units (metres for easyWand).

    Returns
    -------
    (..., C, N, 2) ndarray, or (..., N, 2) for a single ``(11,)`` camera
        Pixels in the coefficients' convention.
    """
    c, single = _as_coefs(coefs)
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim < 2 or xyz.shape[-1] != 3:
        raise InputError(f"xyz must have shape (..., N, 3); got {xyz.shape}")
    P = dlt_to_projection(c)  # (C, 3, 4)
    h = np.einsum("cij,...nj->...cni", P[:, :, :3], xyz) + P[:, None, :, 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = h[..., :2] / h[..., 2:3]
    return uv[..., 0, :, :] if single else uv


@dataclass(frozen=True, eq=False)
class DltReconstruction:
    """Result of :func:`dlt_triangulate`.

    Attributes
    ----------
    xyz : (..., N, 3) ndarray
        Reconstructed points (DLT units, metres for easyWand); NaN with fewer than 2 views.
    residual : (..., N) ndarray
        DLTdv's ``dltres``, px (see :func:`dlt_triangulate`); NaN with fewer than 2 views.
    n_views : (..., N) ndarray of int
        Views used per point.
    """

    xyz: np.ndarray
    residual: np.ndarray
    n_views: np.ndarray


def dlt_triangulate(coefs, uv) -> DltReconstruction:
    """DLTdv's least-squares reconstruction (``dlt_reconstruct``), batched.

    For each point, every camera with finite ``(u, v)`` contributes the two equations::

        (u L9 - L1) X + (u L10 - L2) Y + (u L11 - L3) Z = L4 - u
        (v L9 - L5) X + (v L10 - L6) Y + (v L11 - L7) Z = L8 - v

    solved in the least-squares sense (QR, as MATLAB's ``linsolve``). The residual is DLTdv's
    ``dltres`` as written to ``xyzres.csv``: the point is reprojected with the same
    coefficients (``dlt_inverse``) and ``rmse = sqrt(sum(d²) / (2k - 3))`` over the ``2k``
    pixel differences ``d`` (u and v) of the ``k`` views used — a root-mean-square reprojection
    error with ``2k - 3`` degrees of freedom (so with 2 views the denominator is 1). Checked
    against DLTdv7 exports (starling and cave-bat data): equal to the 6 printed decimals.

    Parameters
    ----------
    coefs : (C, 11) array_like
        DLT coefficients, one row per camera.
    uv : (..., C, N, 2) array_like
        Pixels in the coefficients' convention; NaN where missing.

    Returns
    -------
    DltReconstruction
    """
    c, _ = _as_coefs(coefs, single_ok=False)
    uv = np.asarray(uv, dtype=float)
    n_cam = c.shape[0]
    if uv.ndim < 3 or uv.shape[-3] != n_cam or uv.shape[-1] != 2:
        raise InputError(f"uv must have shape (..., C={n_cam}, N, 2); got {uv.shape}")
    valid = np.all(np.isfinite(uv), axis=-1)  # (..., C, N)
    u = np.where(valid, uv[..., 0], 0.0)[..., None]  # (..., C, N, 1)
    v = np.where(valid, uv[..., 1], 0.0)[..., None]
    L = c[:, None, :]  # (C, 1, 11)
    row_u = u * L[..., 8:11] - L[..., 0:3]  # (..., C, N, 3)
    row_v = v * L[..., 8:11] - L[..., 4:7]
    rhs_u = L[..., 3:4] - u  # (..., C, N, 1)
    rhs_v = L[..., 7:8] - v
    m1 = np.stack([row_u, row_v], axis=-2)  # (..., C, N, 2, 3)
    m2 = np.stack([rhs_u, rhs_v], axis=-2)  # (..., C, N, 2, 1)
    w = valid[..., None, None]
    m1 = np.where(w, m1, 0.0)
    m2 = np.where(w, m2, 0.0)
    m1 = np.moveaxis(m1, -4, -3).reshape(m1.shape[:-4] + (m1.shape[-3], 2 * n_cam, 3))
    m2 = np.moveaxis(m2, -4, -3).reshape(m2.shape[:-4] + (m2.shape[-3], 2 * n_cam, 1))
    n_views = valid.sum(axis=-2)  # (..., N)
    ok = n_views >= 2
    # singular systems (fewer than 2 views) get an identity block so QR stays finite
    eye = np.zeros((2 * n_cam, 3))
    eye[:3, :3] = np.eye(3)
    m1s = np.where(ok[..., None, None], m1, eye)
    q, r = np.linalg.qr(m1s)
    qtb = np.swapaxes(q, -1, -2) @ m2
    xyz = np.linalg.solve(r, qtb)[..., 0]  # (..., N, 3)
    xyz[~ok] = np.nan
    pred = dlt_project(c, xyz)  # (..., C, N, 2)
    sq = np.where(valid, ((pred - uv) ** 2).sum(axis=-1), 0.0).sum(axis=-2)  # (..., N)
    dof = 2 * n_views - 3
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.sqrt(sq / dof)
    rmse = np.where(ok, rmse, np.nan)
    return DltReconstruction(xyz=xyz, residual=rmse, n_views=n_views)


def fit_dlt(xyz, uv, *, refine: bool = True) -> np.ndarray:
    """The 11 DLT coefficients that best map control points to their pixels.

    What a wand or frame calibration exported as a DLT does (easyWand's ``dltCoefs``, DLTdv's
    ``mdlt_computeCoefficients``): a linear fit of ``P (3, 4)`` (Hartley-normalised points and
    pixels, smallest singular vector), then, with ``refine``, Gauss-Newton (Levenberg-Marquardt)
    on the pixel residuals. A DLT holds no lens distortion: fitted to distorted pixels it
    absorbs what a projective map can (mostly a change of focal length) and leaves the rest as
    residuals, largest towards the image corners.

    Parameters
    ----------
    xyz : (N, 3) array_like
        Control points, world units (metres); N >= 6, not all on one plane.
    uv : (N, 2) array_like
        Their pixels in any convention; the coefficients come out in that convention.
    refine : bool, keyword-only
        Minimise the reprojection error after the linear fit (default True).

    Returns
    -------
    (11,) ndarray

    Raises
    ------
    InputError
        For fewer than 6 finite correspondences or mismatched shapes.
    CalibrationError
        When the points are degenerate (coplanar or collinear: rank < 11).

    Examples
    --------
    >>> cam = Camera.look_at("c", (640, 480), 800.0, (2.0, 0.0, 0.5), (0.0, 0.0, 0.0))
    >>> xyz = np.random.default_rng(0).uniform(-0.3, 0.3, size=(40, 3))
    >>> L = fit_dlt(xyz, cam.project(xyz))
    >>> bool(np.allclose(L, camera_to_dlt(cam), rtol=1e-7))
    True
    """
    xyz = np.asarray(xyz, dtype=float)
    uv = np.asarray(uv, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or uv.shape != (len(xyz), 2):
        raise InputError(f"fit_dlt needs xyz (N, 3) and uv (N, 2); got {xyz.shape} and "
                         f"{uv.shape}")
    ok = np.isfinite(xyz).all(1) & np.isfinite(uv).all(1)
    xyz, uv = xyz[ok], uv[ok]
    if len(xyz) < 6:
        raise InputError(f"fit_dlt needs at least 6 finite control points; got {len(xyz)}")

    def normaliser(points):
        # Hartley: centre, and scale to an RMS distance of sqrt(dim)
        centre = points.mean(axis=0)
        spread = np.sqrt(np.mean(np.sum((points - centre) ** 2, axis=1)))
        k = np.sqrt(points.shape[1]) / max(spread, 1e-300)
        T = np.eye(points.shape[1] + 1)
        T[:-1, :-1] *= k
        T[:-1, -1] = -k * centre
        return T

    T3, T2 = normaliser(xyz), normaliser(uv)
    X = (T3 @ np.c_[xyz, np.ones(len(xyz))].T).T
    x = (T2 @ np.c_[uv, np.ones(len(uv))].T).T
    zero = np.zeros_like(X)
    A = np.concatenate([np.c_[X, zero, -x[:, :1] * X], np.c_[zero, X, -x[:, 1:2] * X]])
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] <= 1e-9 * sv[0]:
        raise CalibrationError("the control points are degenerate (coplanar or collinear); "
                               "a 3D DLT needs points spread through a volume")
    P = np.linalg.solve(T2, vt[-1].reshape(3, 4)) @ T3
    L = projection_to_dlt(P)
    if not refine:
        return L
    from scipy.optimize import least_squares

    def residual(c):
        return (dlt_project(c, xyz) - uv).ravel()

    return least_squares(residual, L, method="lm", x_scale="jac").x
