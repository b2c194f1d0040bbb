"""A test-only stand-in for aniposelib's ``CameraGroup`` (load, project, triangulate).

aniposelib itself is not installed in the shared environment: its releases need
``opencv-contrib-python`` (which would replace the venv's ``opencv-python-headless``) and
numba, and its current development version torch. So the tests check our ``calibration.toml``
against this re-statement of what aniposelib 0.5 does, written from reading its source
(github.com/lambdaloop/aniposelib, ``aniposelib/cameras.py`` and ``utils.py`` at commit
f10b738), through the same OpenCV calls:

* ``CameraGroup.load``: every top-level table but ``metadata`` is a camera, taken in
  ``sorted()`` order of the section names (``cam_10`` before ``cam_2``); a table with
  ``fisheye = true`` is a fisheye camera (OpenCV's fisheye model);
* ``Camera.project``: ``cv2.projectPoints(points, rotation, translation, matrix,
  distortions)`` (``cv2.fisheye.projectPoints`` for fisheye cameras);
* ``CameraGroup.triangulate``: each camera's pixels undistorted to normalised coordinates by
  ``cv2.undistortPoints``, then the linear (SVD) triangulation with the 3 x 4 extrinsic
  matrices ``[R | t]`` (``R`` by ``cv2.Rodrigues``) of the cameras that see the point (two or
  more).

It is no substitute for the library (a change in a later aniposelib would not show here),
which is why the README calls this an oracle of aniposelib's published model, not a run of it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass
class ReferenceCamera:
    name: str
    matrix: np.ndarray
    dist: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    fisheye: bool

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world points → ``(N, 2)`` pixels."""
        pts = np.asarray(xyz, dtype=float).reshape(-1, 1, 3)
        fn = cv2.fisheye.projectPoints if self.fisheye else cv2.projectPoints
        uv, _ = fn(pts, self.rvec, self.tvec, self.matrix, self.dist)
        return uv.reshape(-1, 2)

    def normalised(self, uv: np.ndarray) -> np.ndarray:
        """``(N, 2)`` pixels → undistorted normalised image coordinates."""
        pts = np.ascontiguousarray(uv, dtype=float).reshape(-1, 1, 2)
        fn = cv2.fisheye.undistortPoints if self.fisheye else cv2.undistortPoints
        return fn(pts, self.matrix, self.dist).reshape(-1, 2)

    def extrinsics(self) -> np.ndarray:
        """The 3 x 4 ``[R | t]``."""
        return np.hstack([cv2.Rodrigues(self.rvec)[0], self.tvec.reshape(3, 1)])


def load(path) -> list[ReferenceCamera]:
    """The cameras of a ``calibration.toml`` in the order aniposelib loads them."""
    doc = tomllib.loads(Path(path).read_text())
    cams = []
    for key in sorted(doc):
        if key == "metadata":
            continue
        d = doc[key]
        cams.append(ReferenceCamera(
            str(d["name"]), np.array(d["matrix"], float), np.array(d["distortions"], float),
            np.array(d["rotation"], float).ravel(), np.array(d["translation"], float).ravel(),
            bool(d.get("fisheye", False))))
    return cams


def triangulate(cams: list[ReferenceCamera], uv: np.ndarray) -> np.ndarray:
    """``(C, N, 2)`` pixels (NaN = not seen) → ``(N, 3)`` points (NaN where < 2 views)."""
    uv = np.asarray(uv, dtype=float)
    norm = np.stack([c.normalised(np.nan_to_num(uv[i])) for i, c in enumerate(cams)])
    norm[np.isnan(uv)] = np.nan
    mats = np.stack([c.extrinsics() for c in cams])
    out = np.full((uv.shape[1], 3), np.nan)
    for n in range(uv.shape[1]):
        seen = np.isfinite(norm[:, n, 0])
        if seen.sum() < 2:
            continue
        rows = []
        for (x, y), m in zip(norm[seen, n], mats[seen], strict=True):
            rows += [x * m[2] - m[0], y * m[2] - m[1]]
        vh = np.linalg.svd(np.array(rows))[2]
        out[n] = vh[-1, :3] / vh[-1, 3]
    return out
