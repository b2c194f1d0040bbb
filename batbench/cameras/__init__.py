"""Cameras: OpenCV pinhole cameras, rigs, triangulation, epipolar geometry and the 11-parameter DLT.

Pure numpy/scipy/OpenCV core (no xarray, no plotting). Pixels are OpenCV pixels (top-left,
0-based); world coordinates are metres; ``R``, ``t`` map world to camera.
"""

from batbench.cameras.camera import Camera, CameraRig, distort_normalized, undistort_normalized
from batbench.cameras.dlt import (
    ORIGINS,
    DltReconstruction,
    camera_to_dlt,
    dlt_change_convention,
    dlt_project,
    dlt_to_camera,
    dlt_to_projection,
    dlt_triangulate,
    fit_dlt,
    pixel_convention_matrix,
    pixels_from_opencv,
    pixels_to_opencv,
    projection_to_dlt,
)
from batbench.cameras.geometry import (
    epipolar_line,
    fundamental_matrix,
    projection_jacobian,
    reprojection_error,
    triangulate,
)

__all__ = [
    "ORIGINS",
    "Camera",
    "CameraRig",
    "DltReconstruction",
    "camera_to_dlt",
    "dlt_change_convention",
    "distort_normalized",
    "dlt_project",
    "dlt_to_camera",
    "dlt_to_projection",
    "dlt_triangulate",
    "epipolar_line",
    "fit_dlt",
    "fundamental_matrix",
    "pixel_convention_matrix",
    "pixels_from_opencv",
    "pixels_to_opencv",
    "projection_jacobian",
    "projection_to_dlt",
    "reprojection_error",
    "triangulate",
    "undistort_normalized",
]
