"""Argus calibrations: DLT coefficients (``*-dlt-coefficients.csv``) and camera profiles.

Argus (Jackson et al. 2016) fits its DLT on pixels whose origin is the **lower left**: its DLC
import converts ``y_argus = H - y`` from image rows and keeps ``x`` as it is (reference/
formats.md §2.4, §2.9). So an Argus pixel is ``(u, H - v)`` of the OpenCV pixel ``(u, v)``: x
0-based, y counted from the bottom edge — not DLTdv's convention (1-based in both axes), and
the two differ by one pixel in x. This reader converts the coefficients to OpenCV pixels and
says so in :attr:`ArgusCalibration.pixel_convention`.

The profile is Argus'/easyWand's 12-column text (``camIdx f W H cx cy AR r2 r4 t1 t2 r6``,
:func:`batbench.io.read_easywand_profile`). Argus undistorts clicked points with OpenCV on the
image (top-left) before flipping y, so a profile's ``cx, cy`` and distortion are in OpenCV
pixels, and the DLT maps world points to *undistorted* pixels. A camera built here keeps the
DLT's K, R, t and takes the profile's distortion coefficients, which is the same model only
where the DLT's intrinsics agree with the profile's: the difference is measured over the image
and must stay below 0.05 px, else a named error says by how much they disagree.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from batbench.cameras import (
    Camera,
    CameraRig,
    distort_normalized,
    dlt_to_camera,
    dlt_to_projection,
    projection_to_dlt,
)
from batbench.errors import CalibrationError
from batbench.io.dltdv import distort_easywand, read_dlt_with_sizes

__all__ = ["ArgusCalibration", "read_argus_calibration", "argus_to_opencv_matrix",
           "ARGUS_PIXEL_CONVENTION"]

ARGUS_PIXEL_CONVENTION = ("argus: origin bottom-left, u = OpenCV u (0-based), v = H - OpenCV v; "
                          "converted to OpenCV pixels")

_DISTORTION_TOL_PX = 0.05
"""Largest pixel difference allowed between the profile's distortion and the camera's."""


@dataclass(frozen=True)
class ArgusCalibration:
    """An Argus calibration as a rig in OpenCV pixels.

    Attributes
    ----------
    rig : CameraRig
    dlt_coefficients : (camera, 11) ndarray
        The coefficients re-expressed for OpenCV pixels (undistorted).
    pixel_convention : str
        The convention the file was read as (:data:`ARGUS_PIXEL_CONVENTION`).
    """

    rig: CameraRig
    dlt_coefficients: np.ndarray
    pixel_convention: str = ARGUS_PIXEL_CONVENTION


def argus_to_opencv_matrix(image_height: float) -> np.ndarray:
    """The 3 x 3 map of homogeneous OpenCV pixels to Argus pixels, ``(u, v) -> (u, H - v)``."""
    return np.array([[1.0, 0.0, 0.0], [0.0, -1.0, float(image_height)], [0.0, 0.0, 1.0]])


def _with_profile_distortion(cam: Camera, profile, where: str) -> Camera:
    """The DLT camera with the profile's distortion, if that is exact enough (else an error).

    The profile distorts pixels about its own ``K``; the camera distorts normalised
    coordinates of the DLT's ``K``. Where the two ``K`` agree the models are the same; the
    largest difference of the distorted pixels over a 9 x 9 grid of the image must be below
    :data:`_DISTORTION_TOL_PX`.
    """
    w, h = cam.size
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 9))
    uv = np.stack([gu.ravel(), gv.ravel()], axis=-1)
    exact = distort_easywand(uv, profile)
    xy = np.linalg.solve(cam.K, np.column_stack([uv, np.ones(len(uv))]).T).T[:, :2]
    d = distort_normalized(xy, np.pad(profile.dist, (0, 3)))
    approx = (cam.K @ np.column_stack([d, np.ones(len(d))]).T).T[:, :2]
    gap = float(np.max(np.linalg.norm(approx - exact, axis=-1)))
    if not gap <= _DISTORTION_TOL_PX:
        Kp = profile.K
        raise CalibrationError(
            f"{where}: the DLT's intrinsics (f = {cam.K[0, 0]:.1f}, {cam.K[1, 1]:.1f} px, "
            f"centre {cam.K[0, 2]:.1f}, {cam.K[1, 2]:.1f}) disagree with the profile's "
            f"(f = {Kp[0, 0]:.1f}, {Kp[1, 1]:.1f}, centre {Kp[0, 2]:.1f}, {Kp[1, 2]:.1f}) so "
            f"much that attaching its distortion moves pixels by up to {gap:.2f} px; check "
            "that the profile belongs to this calibration, or track from the points with "
            "the profile (batbench track --points ... --profile), which undistorts them "
            "exactly")
    return Camera(cam.name, cam.size, cam.K, profile.dist, cam.R, cam.t)


def read_argus_calibration(path, *, profile=None, size=None) -> ArgusCalibration:
    """Read Argus DLT coefficients (and optionally its camera profile) as a rig.

    Parameters
    ----------
    path : str or Path
        ``<prefix>-dlt-coefficients.csv`` (11 rows x one column per camera, no header).
    profile : str or Path, keyword-only
        The 12-column camera profile (image sizes; intrinsics and distortion).
    size : (width, height), keyword-only
        Image size of every camera, when no profile is given.

    Returns
    -------
    ArgusCalibration

    Raises
    ------
    CalibrationError
        Naming the file(s): coefficient layout (see :func:`read_dlt_coefficients`), camera
        counts that differ, no image size, a DLT whose intrinsics disagree with the profile's.
    """
    path = Path(path)
    coefs, profiles, sizes = read_dlt_with_sizes(
        path, profile=profile, size=size,
        missing_size_hint="an Argus DLT needs the image size (its y axis starts at the bottom "
                          "edge): give the camera profile or the size W H")
    n_cam = coefs.shape[0]
    cameras, coefs_cv = [], []
    for c in range(n_cam):
        w, h = sizes[c]
        P_argus = dlt_to_projection(coefs[c])
        P_cv = np.linalg.solve(argus_to_opencv_matrix(h), P_argus)
        dlt_cv = projection_to_dlt(P_cv)
        coefs_cv.append(dlt_cv)
        cam = dlt_to_camera(dlt_cv, (w, h), name=f"cam{c + 1}", origin="top-left",
                            index_base=0)
        if profiles is not None and profiles[c].has_distortion:
            cam = _with_profile_distortion(cam, profiles[c], f"{path}, camera {c + 1}")
        cameras.append(cam)
    return ArgusCalibration(CameraRig(cameras), np.array(coefs_cv))
