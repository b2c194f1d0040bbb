"""Pinhole cameras with OpenCV lens distortion, and ordered rigs of them.

Conventions (DESIGN.md, contract): world frame right-handed, metres; ``R`` and ``t`` map world
to camera coordinates (``x_cam = R @ x_world + t``); pixels follow OpenCV (origin top-left, u
right, v down, pixel centres at integers, 0-based). Distortion coefficients are in OpenCV order
``k1 k2 p1 p2 [k3 [k4 k5 k6]]``.

Shapes use ``N`` for points, ``C`` for cameras and ``...`` for any leading batch axes (sigma
points, frames). Every function here is batched in numpy; there is no Python loop over points.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from batbench.errors import CalibrationError, InputError

__all__ = ["Camera", "CameraRig", "distort_normalized", "undistort_normalized"]

_ROTATION_TOL = 1e-6
_DIST_LENGTHS = (4, 5, 8)


# --------------------------------------------------------------------------------------------
# distortion kernels (shared by Camera, CameraRig and the triangulation)
# --------------------------------------------------------------------------------------------


def _pad_dist(dist: np.ndarray) -> np.ndarray:
    """Zero-pad distortion vectors ``(..., n)`` to the 8 OpenCV rational coefficients."""
    dist = np.asarray(dist, dtype=float)
    pad = [(0, 0)] * (dist.ndim - 1) + [(0, 8 - dist.shape[-1])]
    return np.pad(dist, pad)


def distort_normalized(xy: np.ndarray, dist8: np.ndarray) -> np.ndarray:
    """Apply OpenCV lens distortion to normalised image coordinates.

    Parameters
    ----------
    xy : (..., 2) ndarray
        Ideal normalised coordinates ``(X/Z, Y/Z)`` in the camera frame (dimensionless).
    dist8 : (..., 8) ndarray
        ``k1 k2 p1 p2 k3 k4 k5 k6`` (zero-padded), broadcast against ``xy``'s leading axes.

    Returns
    -------
    (..., 2) ndarray
        Distorted normalised coordinates, the OpenCV rational + tangential model.
    """
    x = xy[..., 0]
    y = xy[..., 1]
    k1, k2, p1, p2, k3, k4, k5, k6 = np.moveaxis(np.asarray(dist8, dtype=float), -1, 0)
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1.0 + k1 * r2 + k2 * r4 + k3 * r6) / (1.0 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_normalized(
    xy_distorted: np.ndarray, dist8: np.ndarray, *, n_iter: int = 20, tol: float = 1e-13
) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method (batched).

    Parameters
    ----------
    xy_distorted : (..., 2) ndarray
        Distorted normalised coordinates (dimensionless).
    dist8 : (..., 8) ndarray
        Zero-padded OpenCV coefficients, broadcast against ``xy_distorted``.
    n_iter : int
        Newton iterations (each costs three evaluations of the distortion model).
    tol : float
        Convergence tolerance on the distorted coordinates.

    Returns
    -------
    (..., 2) ndarray
        Ideal normalised coordinates. NaN where the model cannot be inverted (Newton did not
        converge: a pixel outside the region where the distortion is one-to-one) and where the
        input is NaN.

    Notes
    -----
    Unlike ``cv2.undistortPoints`` (5 fixed-point iterations by default) this converges to
    machine precision even for strong barrel distortion; the Jacobian is a central difference,
    which only affects the rate, not the fixed point.
    """
    target = np.asarray(xy_distorted, dtype=float)
    dist8 = np.asarray(dist8, dtype=float)
    if not np.any(dist8):
        return target.copy()
    xy = target.copy()
    h = 1e-7
    ex = np.array([h, 0.0])
    ey = np.array([0.0, h])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(n_iter):
            f = distort_normalized(xy, dist8) - target
            if np.all(~(np.abs(f) > tol)):
                break
            jx = (distort_normalized(xy + ex, dist8) - distort_normalized(xy - ex, dist8)) / (2 * h)
            jy = (distort_normalized(xy + ey, dist8) - distort_normalized(xy - ey, dist8)) / (2 * h)
            a, c = jx[..., 0], jx[..., 1]
            b, d = jy[..., 0], jy[..., 1]
            det = a * d - b * c
            dx = (d * f[..., 0] - b * f[..., 1]) / det
            dy = (-c * f[..., 0] + a * f[..., 1]) / det
            xy = xy - np.stack([dx, dy], axis=-1)
        residual = np.abs(distort_normalized(xy, dist8) - target).max(axis=-1)
        bad = ~(residual <= 1e-9 * np.maximum(1.0, np.abs(target).max(axis=-1)))
    xy[bad] = np.nan
    return xy


def _apply_K(xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Normalised ``(..., 2)`` → pixels with ``K (..., 3, 3)`` (skew included)."""
    u = K[..., 0, 0] * xy[..., 0] + K[..., 0, 1] * xy[..., 1] + K[..., 0, 2]
    v = K[..., 1, 1] * xy[..., 1] + K[..., 1, 2]
    return np.stack([u, v], axis=-1)


def _remove_K(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels ``(..., 2)`` → normalised coordinates with upper-triangular ``K (..., 3, 3)``."""
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (uv[..., 0] - K[..., 0, 2] - K[..., 0, 1] * y) / K[..., 0, 0]
    return np.stack([x, y], axis=-1)


def _project(xyz, R, t, K, dist8):
    """Batched projection kernel; camera arrays broadcast against ``xyz[..., None, :]``."""
    # matmul, not einsum: 12 times faster for (sigma points, cameras, markers) batches
    cam = np.matmul(xyz, np.swapaxes(R, -1, -2)) + t[..., None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        xy = cam[..., :2] / cam[..., 2:3]
    if np.any(dist8):              # no lens distortion: the polynomial would be the identity
        xy = distort_normalized(xy, dist8[..., None, :])
    return _apply_K(xy, K[..., None, :, :])


def _as_points(xyz, what: str = "xyz") -> np.ndarray:
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim < 2 or xyz.shape[-1] != 3:
        raise InputError(f"{what} must have shape (..., N, 3); got {xyz.shape}")
    return xyz


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated pinhole camera with OpenCV distortion.

    Parameters
    ----------
    name : str
        Camera name (as in the calibration file).
    size : tuple of int
        ``(width, height)`` in pixels.
    K : (3, 3) array_like
        Intrinsic matrix, upper triangular with ``K[2, 2] == 1`` and positive focal lengths
        ``K[0, 0]``, ``K[1, 1]`` (px). A skew ``K[0, 1]`` is allowed (DLT-derived cameras have
        one); note that ``cv2.projectPoints`` ignores skew.
    dist : (n,) array_like
        OpenCV distortion ``k1 k2 p1 p2 [k3 [k4 k5 k6]]``, ``n`` in {4, 5, 8}. An empty vector
        means no distortion and is stored as five zeros.
    R : (3, 3) array_like
        World→camera rotation (orthonormal, det +1 to 1e-6).
    t : (3,) array_like
        World→camera translation, metres.

    Raises
    ------
    CalibrationError
        Naming the camera and the field, for non-finite numbers, a matrix that is not a
        rotation, a distortion vector of the wrong length or a malformed K.

    Examples
    --------
    >>> cam = Camera.look_at("c0", (640, 480), 500.0, (0, -2, 0), (0, 0, 0))
    >>> cam.project([[0.0, 0.0, 0.0]]).round(6).tolist()
    [[319.5, 239.5]]
    """

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        name = str(self.name)
        object.__setattr__(self, "name", name)

        def fail(fieldname: str, msg: str):
            raise CalibrationError(f"camera {name!r}, field {fieldname!r}: {msg}")

        try:
            size = tuple(int(s) for s in self.size)
        except (TypeError, ValueError):
            fail("size", f"must be (width, height) integers; got {self.size!r}")
        if len(size) != 2 or min(size) <= 0 or np.any(np.asarray(self.size, float) != size):
            fail("size", f"must be two positive integers (width, height); got {self.size!r}")
        object.__setattr__(self, "size", size)

        arrays = {}
        for fieldname, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,)), ("dist", None)):
            try:
                a = np.array(getattr(self, fieldname), dtype=float)
            except (TypeError, ValueError):
                fail(fieldname, f"is not numeric: {getattr(self, fieldname)!r}")
            if fieldname == "dist":
                a = a.reshape(-1)
                if a.size == 0:
                    a = np.zeros(5)
                if a.size not in _DIST_LENGTHS:
                    fail("dist", f"must have 4, 5 or 8 coefficients (OpenCV k1 k2 p1 p2 [k3 "
                                 f"[k4 k5 k6]]); got {a.size}")
            elif a.shape != shape:
                fail(fieldname, f"must have shape {shape}; got {a.shape}")
            if not np.all(np.isfinite(a)):
                fail(fieldname, f"contains non-finite numbers: {a.tolist()}")
            arrays[fieldname] = a

        K = arrays["K"]
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            fail("K", f"must be upper triangular with K[2, 2] == 1; got {K.tolist()}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            fail("K", f"focal lengths K[0, 0], K[1, 1] must be positive; got {K.tolist()}")
        R = arrays["R"]
        ortho = np.abs(R @ R.T - np.eye(3)).max()
        det = np.linalg.det(R)
        if ortho > _ROTATION_TOL or abs(det - 1.0) > _ROTATION_TOL:
            fail("R", f"is not a rotation (max |R Rᵀ - I| = {ortho:.3g}, det = {det:.9g})")
        for fieldname, a in arrays.items():
            object.__setattr__(self, fieldname, _readonly(a))

    # ---- constructors ------------------------------------------------------------------

    @classmethod
    def from_rodrigues(cls, name: str, size, K, dist, rvec, t) -> Camera:
        """Build a camera from an OpenCV Rodrigues vector ``rvec (3,)`` (radians).

        Raises :class:`CalibrationError` naming the camera when ``rvec`` is not 3 finite numbers.
        """
        try:
            rvec = np.asarray(rvec, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"camera {name!r}, field 'rvec': not numeric") from exc
        if rvec.shape != (3,) or not np.all(np.isfinite(rvec)):
            raise CalibrationError(
                f"camera {name!r}, field 'rvec': must be 3 finite numbers; got {rvec.tolist()}"
            )
        R, _ = cv2.Rodrigues(rvec.reshape(3, 1))
        cam = cls(name, size, K, dist, R, t)
        # keep the given vector so that read -> write reproduces a calibration file exactly
        object.__setattr__(cam, "_rvec_given", _readonly(rvec))
        return cam

    @classmethod
    def look_at(
        cls, name: str, size, focal_px: float, position, target, up=(0.0, 0.0, 1.0), dist=()
    ) -> Camera:
        """A camera at ``position`` (m) looking at ``target`` (m), image-up along ``up``.

        The principal point is the image centre ``((w - 1) / 2, (h - 1) / 2)`` (0-based pixel
        centres), square pixels of ``focal_px`` pixels, no skew.
        """
        position = np.asarray(position, dtype=float)
        forward = np.asarray(target, dtype=float) - position
        norm = np.linalg.norm(forward)
        if not norm > 0:
            raise CalibrationError(f"camera {name!r}: position and target coincide")
        z = forward / norm
        x = np.cross(z, np.asarray(up, dtype=float))
        if not np.linalg.norm(x) > 1e-12:
            raise CalibrationError(f"camera {name!r}: 'up' is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        w, h = size
        K = np.array([[focal_px, 0.0, (w - 1) / 2], [0.0, focal_px, (h - 1) / 2], [0, 0, 1.0]])
        return cls(name, size, K, dist, R, -R @ position)

    # ---- derived quantities ------------------------------------------------------------

    @property
    def width(self) -> int:
        """Image width, px."""
        return self.size[0]

    @property
    def height(self) -> int:
        """Image height, px."""
        return self.size[1]

    @property
    def center(self) -> np.ndarray:
        """Optical centre in world coordinates, ``(3,)`` metres (``-Rᵀ t``)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``K [R | t]``, ``(3, 4)``, for undistorted OpenCV pixels."""
        return self.K @ np.column_stack([self.R, self.t])

    @property
    def rvec(self) -> np.ndarray:
        """Rodrigues vector of ``R``, ``(3,)`` radians (OpenCV ``rvec``).

        For a camera built by :meth:`from_rodrigues` this is the vector it was given.
        """
        given = self.__dict__.get("_rvec_given")
        if given is not None:
            return given.copy()
        rvec, _ = cv2.Rodrigues(np.ascontiguousarray(self.R))
        return rvec.reshape(3)

    @property
    def dist8(self) -> np.ndarray:
        """Distortion zero-padded to ``k1 k2 p1 p2 k3 k4 k5 k6``, ``(8,)``."""
        return _pad_dist(self.dist)

    # ---- geometry ----------------------------------------------------------------------

    def to_camera_frame(self, xyz) -> np.ndarray:
        """World points ``(..., 3)`` m → camera-frame points ``(..., 3)`` m."""
        return np.asarray(xyz, dtype=float) @ self.R.T + self.t

    def depth(self, xyz) -> np.ndarray:
        """Depth ``z`` in the camera frame of world points ``(..., 3)``; ``(...)`` metres."""
        return self.to_camera_frame(xyz)[..., 2]

    def in_front(self, xyz) -> np.ndarray:
        """Whether world points ``(..., N, 3)`` are in front of the camera; bool ``(..., N)``."""
        return self.depth(xyz) > 0

    def project(self, xyz) -> np.ndarray:
        """Project world points to distorted OpenCV pixels.

        Parameters
        ----------
        xyz : (..., N, 3) array_like
            World points, metres.

        Returns
        -------
        (..., N, 2) ndarray
            Pixels ``(u, v)``, distortion applied; equal to ``cv2.projectPoints`` (which
            ignores skew) to ~1e-9 px. Points behind the camera are projected through the
            centre all the same: check :meth:`in_front`.
        """
        xyz = _as_points(xyz)
        return _project(xyz, self.R, self.t, self.K, self.dist8)

    def normalize(self, uv) -> np.ndarray:
        """Distorted pixels ``(..., 2)`` → ideal normalised coordinates ``(..., 2)``.

        NaN where the distortion cannot be inverted (see :func:`undistort_normalized`).
        """
        uv = np.asarray(uv, dtype=float)
        return undistort_normalized(_remove_K(uv, self.K), self.dist8)

    def undistort(self, uv) -> np.ndarray:
        """Distorted pixels ``(..., 2)`` → ideal (pinhole, undistorted) pixels ``(..., 2)``."""
        return _apply_K(self.normalize(uv), self.K)

    def distort(self, uv_ideal) -> np.ndarray:
        """Ideal pinhole pixels ``(..., 2)`` → distorted pixels ``(..., 2)``."""
        xy = _remove_K(np.asarray(uv_ideal, dtype=float), self.K)
        return _apply_K(distort_normalized(xy, self.dist8), self.K)

    def rays(self, uv) -> np.ndarray:
        """Unit viewing directions, in the world frame, of distorted pixels.

        Parameters
        ----------
        uv : (..., 2) array_like
            OpenCV pixels.

        Returns
        -------
        (..., 3) ndarray
            Unit vectors (world frame) from :attr:`center` through the pixels; the ray of
            pixel ``uv`` is ``center + s * direction`` for ``s > 0``.
        """
        xy = self.normalize(uv)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def in_image(self, uv) -> np.ndarray:
        """Whether pixels ``(..., 2)`` fall on the sensor ``[-0.5, w-0.5] × [-0.5, h-0.5]``."""
        uv = np.asarray(uv, dtype=float)
        w, h = self.size
        with np.errstate(invalid="ignore"):
            return ((uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5)
                    & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5))

    def replace(self, **changes) -> Camera:
        """A copy with some fields changed (validated again)."""
        kw = {f: getattr(self, f) for f in ("name", "size", "K", "dist", "R", "t")}
        kw.update(changes)
        cam = Camera(**kw)
        given = self.__dict__.get("_rvec_given")
        if given is not None and "R" not in changes:
            object.__setattr__(cam, "_rvec_given", given)
        return cam

    def __reduce__(self):
        # rebuild through the constructor so that unpickled arrays are validated and read-only
        return (_rebuild_camera, (self.name, self.size, np.array(self.K), np.array(self.dist),
                                  np.array(self.R), np.array(self.t),
                                  self.__dict__.get("_rvec_given")))

    def __repr__(self) -> str:
        return (f"Camera(name={self.name!r}, size={self.size}, f=({self.K[0, 0]:.6g}, "
                f"{self.K[1, 1]:.6g}), center={np.round(self.center, 6).tolist()})")


def _rebuild_camera(name, size, K, dist, R, t, rvec_given) -> Camera:
    cam = Camera(name, size, K, dist, R, t)
    if rvec_given is not None:
        object.__setattr__(cam, "_rvec_given", _readonly(rvec_given))
    return cam


# --------------------------------------------------------------------------------------------
# CameraRig
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CameraRig:
    """An ordered, immutable set of cameras (order = calibration file order, never sorted).

    Parameters
    ----------
    cameras : sequence of Camera
        At least one camera; names must be unique.

    Examples
    --------
    >>> rig = CameraRig([Camera.look_at(f"c{i}", (640, 480), 500.0, p, (0, 0, 0))
    ...                  for i, p in enumerate([(0, -2, 0), (2, 0, 0)])])
    >>> rig.names, rig.project(np.zeros((5, 3))).shape
    (('c0', 'c1'), (2, 5, 2))
    """

    cameras: tuple[Camera, ...] = field()

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise CalibrationError("a CameraRig needs at least one camera")
        for c in cams:
            if not isinstance(c, Camera):
                raise CalibrationError(f"CameraRig takes Camera objects; got {type(c).__name__}")
        names = [c.name for c in cams]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise CalibrationError(f"camera names must be unique in a rig; repeated: {dupes}")
        object.__setattr__(self, "cameras", cams)

    # ---- container protocol ------------------------------------------------------------

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            try:
                return self.cameras[self.names.index(key)]
            except ValueError:
                raise KeyError(f"no camera named {key!r}; cameras are {list(self.names)}") from None
        return self.cameras[key]

    def index(self, name: str) -> int:
        """Position of the camera called ``name``."""
        return self.names.index(name)

    def subset(self, keys: Sequence[int | str]) -> CameraRig:
        """A rig of the given cameras (by index or name), in the order given."""
        return CameraRig([self[k] for k in keys])

    def __repr__(self) -> str:
        return f"CameraRig({list(self.names)})"

    def __reduce__(self):
        return (CameraRig, (self.cameras,))

    # ---- stacked parameters (cached) ---------------------------------------------------

    @cached_property
    def R(self) -> np.ndarray:
        """Rotations, ``(C, 3, 3)``."""
        return _readonly(np.stack([c.R for c in self.cameras]))

    @cached_property
    def t(self) -> np.ndarray:
        """Translations, ``(C, 3)`` metres."""
        return _readonly(np.stack([c.t for c in self.cameras]))

    @cached_property
    def K(self) -> np.ndarray:
        """Intrinsics, ``(C, 3, 3)``."""
        return _readonly(np.stack([c.K for c in self.cameras]))

    @cached_property
    def dist8(self) -> np.ndarray:
        """Zero-padded distortion, ``(C, 8)``."""
        return _readonly(np.stack([c.dist8 for c in self.cameras]))

    @cached_property
    def sizes(self) -> np.ndarray:
        """Image sizes ``(C, 2)`` as (width, height) px."""
        return np.array([c.size for c in self.cameras], dtype=int)

    @property
    def centers(self) -> np.ndarray:
        """Optical centres, ``(C, 3)`` metres."""
        return -np.einsum("cji,cj->ci", self.R, self.t)

    # ---- batched geometry --------------------------------------------------------------

    def project(self, xyz) -> np.ndarray:
        """Project world points into every camera.

        Parameters
        ----------
        xyz : (..., N, 3) array_like
            World points, metres; any leading batch axes (sigma points, frames).

        Returns
        -------
        (..., C, N, 2) ndarray
            Distorted OpenCV pixels per camera.
        """
        xyz = _as_points(xyz)[..., None, :, :]
        return _project(xyz, self.R, self.t, self.K, self.dist8)

    def depth(self, xyz) -> np.ndarray:
        """Camera-frame depth of world points ``(..., N, 3)``; ``(..., C, N)`` metres."""
        xyz = _as_points(xyz)
        return np.einsum("cj,...nj->...cn", self.R[:, 2, :], xyz) + self.t[:, 2, None]

    def in_front(self, xyz) -> np.ndarray:
        """Whether points ``(..., N, 3)`` are in front of each camera; bool ``(..., C, N)``."""
        return self.depth(xyz) > 0

    def in_image(self, uv) -> np.ndarray:
        """Whether pixels ``(..., C, N, 2)`` fall inside each camera's image.

        The image is ``[-0.5, w - 0.5] × [-0.5, h - 0.5]`` (the pixel edges in OpenCV
        convention). NaN pixels are outside. Returns bool ``(..., C, N)``.
        """
        uv = np.asarray(uv, dtype=float)
        if uv.ndim < 3 or uv.shape[-3] != len(self) or uv.shape[-1] != 2:
            raise InputError(f"uv must have shape (..., {len(self)}, N, 2); got {uv.shape}")
        w = self.sizes[:, 0, None]
        h = self.sizes[:, 1, None]
        with np.errstate(invalid="ignore"):
            return ((uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5)
                    & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5))

    def normalize(self, uv) -> np.ndarray:
        """Distorted pixels ``(..., C, N, 2)`` → ideal normalised coordinates, same shape."""
        uv = np.asarray(uv, dtype=float)
        if uv.ndim < 3 or uv.shape[-3] != len(self) or uv.shape[-1] != 2:
            raise InputError(f"uv must have shape (..., {len(self)}, N, 2); got {uv.shape}")
        xy = _remove_K(uv, self.K[:, None, :, :])
        return undistort_normalized(xy, self.dist8[:, None, :])
