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

import numpy as np

from batbench.cameras import Camera, CameraRig
from batbench.errors import InputError

__all__ = ["CAMERA_DIRECTIONS", "corridor_rig", "fit_focal"]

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
