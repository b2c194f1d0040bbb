"""A synthetic camera rig around a flight corridor.

Cameras sit on a sphere around the flight volume and look at its centre from deliberately
different sides — two from above on either side, one from below, one from the front and above,
then further ones around — so that most markers are seen by two or more cameras while the body
and the membranes still hide some of them. Each camera's focal length is the largest that keeps
every given point (the markers of the whole flight) inside the image with a margin, so the whole
path is in view; focal lengths come out at a plausible 1000–3000 px for a 1024 px sensor
(a 12–25 mm lens on a high-speed camera at 1.2–2 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from batbench.cameras import Camera, CameraRig
from batbench.errors import InputError

__all__ = ["CAMERA_DIRECTIONS", "CalibrationPerturbation", "corridor_rig", "fit_focal",
           "perturb_rig"]

# (azimuth, elevation) in degrees of the direction from the flight volume's centre to each
# camera; azimuth 0 = ahead of the bat (+x, the corridor direction), 90 = its left (+y).
CAMERA_DIRECTIONS: tuple[tuple[float, float], ...] = (
    (60.0, 40.0),       # above, left side, a little ahead
    (-125.0, 35.0),     # above, right side, behind
    (-55.0, -35.0),     # below, right side, ahead
    (-20.0, 50.0),      # front, above
    (150.0, -20.0),     # behind, left, below
    (-90.0, 70.0),      # almost overhead, right
    (100.0, 10.0),      # side, left, level
    (-160.0, 50.0),     # behind, above
)

_DEFAULT_DISTORTION = (-0.12, 0.05, 0.0008, -0.0006)


def fit_focal(camera: Camera, points, *, margin: float = 0.06, n_iter: int = 30) -> Camera:
    """The same camera with the largest focal length that keeps ``points`` inside the image.

    Parameters
    ----------
    camera : Camera
        Pose, size, principal point and distortion to keep.
    points : (N, 3) array_like
        World points, metres, that must project inside the image.
    margin : float, keyword-only
        Fraction of the half-width (half-height) kept free at the border.

    Returns
    -------
    Camera

    Raises
    ------
    InputError
        When a point is behind the camera.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if not np.all(camera.in_front(points)):
        raise InputError(f"camera {camera.name!r}: some points of the flight are behind it")
    cam_xyz = camera.to_camera_frame(points)
    xy = cam_xyz[:, :2] / cam_xyz[:, 2:3]
    w, h = camera.size
    cx, cy = camera.K[0, 2], camera.K[1, 2]
    half = np.array([min(cx, w - 1 - cx), min(cy, h - 1 - cy)]) * (1 - margin)
    focal = float(np.min(half / np.maximum(np.abs(xy).max(axis=0), 1e-9)))
    for _ in range(n_iter):             # distortion moves points: shrink until they all fit
        K = camera.K.copy()
        K[0, 0] = K[1, 1] = focal
        cam = Camera(camera.name, camera.size, K, camera.dist, camera.R, camera.t)
        uv = cam.project(points)
        off = np.abs(uv - np.array([cx, cy])).max(axis=0)
        ratio = float(np.max(off / half))
        if ratio <= 1.0 + 1e-9:
            return cam
        focal /= ratio * 1.001
    raise InputError(f"camera {camera.name!r}: cannot fit the flight in the image with this "
                     "distortion; use a weaker distortion or a larger distance")


def corridor_rig(points, *, n_camera: int = 4, size=(1024, 1024), distance: float = 1.6,
                 distortion: bool | tuple = False, margin: float = 0.06, rng=None) -> CameraRig:
    """K cameras around a flight volume, each framing every one of ``points``.

    Parameters
    ----------
    points : (..., 3) array_like
        World points (m) that every camera must see, e.g. all markers of all frames of a
        flight ``(n_frame, n_marker, 3)``. The cameras look at the centre of their bounding box.
    n_camera : int, keyword-only
        Number of cameras, 1 to ``len(CAMERA_DIRECTIONS)``; the first ones are the most useful.
    size : (int, int), keyword-only
        Image (width, height), px.
    distance : float, keyword-only
        Distance of each camera from the centre, m (scaled by up to ±10% by ``rng``).
    distortion : bool or (k1, k2, p1, p2), keyword-only
        ``True`` for a mild barrel distortion (about -0.12, 0.05 and tangential 1e-3, varied
        by ``rng``), or explicit OpenCV coefficients.
    margin : float, keyword-only
        Border kept free of points, fraction of the half image.
    rng : numpy.random.Generator or int, keyword-only
        Small variation of directions (±5°), distances and distortions; ``None`` for none.

    Returns
    -------
    CameraRig
        Cameras named ``cam0``, ``cam1``, ... in that order.
    """
    if not 1 <= n_camera <= len(CAMERA_DIRECTIONS):
        raise InputError(f"n_camera must be 1 to {len(CAMERA_DIRECTIONS)}; got {n_camera}")
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if not len(points):
        raise InputError("corridor_rig needs finite points to frame")
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    gen = None if rng is None else np.random.default_rng(rng)
    cameras = []
    for k, (az, el) in enumerate(CAMERA_DIRECTIONS[:n_camera]):
        d = distance
        if gen is not None:
            az, el = az + gen.uniform(-5, 5), el + gen.uniform(-5, 5)
            d = distance * gen.uniform(0.9, 1.1)
        a, e = np.radians([az, el])
        direction = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        if distortion is True:
            dist = np.array(_DEFAULT_DISTORTION)
            if gen is not None:
                dist = dist * gen.uniform(0.7, 1.3, size=4)
        elif distortion is False or distortion is None:
            dist = np.zeros(4)
        else:
            dist = np.asarray(distortion, dtype=float)
        up = (0.0, 0.0, 1.0) if abs(el) < 80 else (1.0, 0.0, 0.0)
        cam = Camera.look_at(f"cam{k}", tuple(size), 1000.0, center + d * direction, center,
                             up=up, dist=dist)
        cameras.append(fit_focal(cam, points, margin=margin))
    return CameraRig(cameras)


@dataclass(frozen=True)
class CalibrationPerturbation:
    """A calibration that differs from the rig that rendered, and by how much.

    Attributes
    ----------
    rig : CameraRig
        The perturbed cameras (same names, sizes and distortion, in the same order).
    rms_px : float
        Realised reprojection RMS, px: ``sqrt(mean |true(X) - perturbed(X)|^2)`` over every
        point and camera given to :func:`perturb_rig`.
    rms_px_per_camera : (C,) ndarray
        The same RMS per camera, px.
    """

    rig: CameraRig
    rms_px: float
    rms_px_per_camera: np.ndarray


def _rotation(omega) -> np.ndarray:
    """Rodrigues: rotation matrix ``(3, 3)`` of the rotation vector ``omega (3,)``, rad."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-300:
        return np.eye(3)
    k = np.asarray(omega, dtype=float) / theta
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * skew + (1 - np.cos(theta)) * skew @ skew


def perturb_rig(rig: CameraRig, points, rms_px: float, *, rng=None) -> CalibrationPerturbation:
    """The rig as an imperfect calibration would have it: ``rms_px`` of reprojection RMS.

    Every camera's rotation (about its own centre), translation, focal length and principal
    point are moved in a random direction drawn from ``rng``; each of the nine components is
    drawn in units that move the points by about one pixel (rotation about the image axes
    ``1/f`` rad, about the optical axis ``1/r``; lateral translation ``Z/f``, along the axis
    ``Z/r``; focal length ``f/r``; principal point 1 px; ``f`` the focal length, ``Z`` the
    median depth and ``r`` the RMS image radius of the points). One factor common to every
    camera then scales the direction so that the realised RMS over ``points`` is exactly
    ``rms_px`` (a 1-D root find: the RMS grows monotonically with the factor). Real wand
    calibrations err in such mixtures, and since each camera errs independently the 2D views
    of one 3D point are no longer consistent (epipolar error of the order of ``rms_px``).

    Parameters
    ----------
    rig : CameraRig
        The true rig.
    points : (..., 3) array_like
        World points, metres (e.g. every marker of every frame of the flight); non-finite
        ones are ignored.
    rms_px : float
        Target reprojection RMS, px (0 returns the rig unchanged).
    rng : numpy.random.Generator or int, keyword-only

    Returns
    -------
    CalibrationPerturbation

    Raises
    ------
    InputError
        For a negative or non-finite ``rms_px``, or no finite point in front of the cameras.
    """
    from scipy.optimize import brentq

    rms_px = float(rms_px)
    if not np.isfinite(rms_px) or rms_px < 0:
        raise InputError(f"calibration error must be a finite RMS >= 0 px; got {rms_px}")
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if not len(points) or not np.all(rig.in_front(points)):
        raise InputError("perturb_rig needs finite points in front of every camera")
    if rms_px == 0:
        return CalibrationPerturbation(rig=rig, rms_px=0.0, rms_px_per_camera=np.zeros(len(rig)))
    gen = np.random.default_rng(rng)
    true_uv = [cam.project(points) for cam in rig]
    units = []
    for cam, uv in zip(rig, true_uv, strict=True):
        f = float(cam.K[0, 0])
        radius = float(np.sqrt(np.mean(np.sum((uv - cam.K[:2, 2]) ** 2, axis=-1))))
        radius = max(radius, 1.0)
        depth = float(np.median(cam.depth(points)))
        units.append(np.array([1 / f, 1 / f, 1 / radius, depth / f, depth / f, depth / radius,
                               1 / radius, 1.0, 1.0]))
    direction = [gen.standard_normal(9) * u for u in units]

    def moved(factor):
        cameras = []
        for cam, d in zip(rig, direction, strict=True):
            step = factor * d
            dR = _rotation(step[:3])
            K = cam.K.copy()
            K[0, 0] *= 1 + step[6]
            K[1, 1] *= 1 + step[6]
            K[:2, 2] += step[7:9]
            # rotate about the camera centre: x_cam' = dR x_cam + dt
            cameras.append(Camera(cam.name, cam.size, K, cam.dist, dR @ cam.R,
                                  dR @ cam.t + step[3:6]))
        return CameraRig(cameras)

    def per_camera(factor):
        other = moved(factor)
        return np.array([np.sqrt(np.mean(np.sum((c.project(points) - uv) ** 2, axis=-1)))
                         for c, uv in zip(other, true_uv, strict=True)])

    def total(factor):
        return float(np.sqrt(np.mean(per_camera(factor) ** 2)))

    # near zero the RMS is linear in the factor: start there, widen until bracketed
    hi = rms_px / max(total(1e-3) / 1e-3, 1e-12)
    while total(hi) < rms_px:
        hi *= 2
    factor = brentq(lambda s: total(s) - rms_px, 0.0, hi, xtol=1e-14, rtol=1e-12)
    per = per_camera(factor)
    return CalibrationPerturbation(rig=moved(factor), rms_px=float(np.sqrt(np.mean(per ** 2))),
                                   rms_px_per_camera=per)
