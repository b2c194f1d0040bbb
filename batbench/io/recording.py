"""A recording from another tool (DLTdv points + DLT coefficients [+ easyWand profile]) as a
calibration rig and an Observations Dataset in batbench's conventions.

Conventions are converted once, here, at the edge (DESIGN.md): points and coefficients are read in
the file's pixel convention (DLTdv 5–7: origin bottom-left, first pixel centre 1), the easyWand
distortion is removed in that convention (it is defined there, about the profile's principal
point), and both are then re-expressed in OpenCV pixels. The coefficients map world points to
*undistorted* pixels, so the rig built from them has no distortion and the observations are the
undistorted clicks; the tracker works in that undistorted pixel space.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from batbench import schema
from batbench.cameras import CameraRig, dlt_change_convention, dlt_to_camera, pixels_to_opencv
from batbench.errors import CalibrationError, FormatError
from batbench.io.dltdv import (
    CustomMarker,
    read_dlt_coefficients,
    read_dltdv_points,
    read_easywand_profile,
    read_marker_map,
    undistort_easywand,
)

__all__ = ["Recording", "load_dltdv_recording"]


@dataclass(frozen=True)
class Recording:
    """An imported recording.

    Attributes
    ----------
    rig : CameraRig
        Cameras decomposed from the DLT coefficients (OpenCV pixels, undistorted).
    observations : xarray.Dataset
        Observations Dataset (``frame`` = 0-based row of the points file; ``marker`` = the
        model markers the map assigned, or the file's landmark names without a map).
    dlt_coefficients : (n_camera, 11) ndarray
        The coefficients re-expressed for OpenCV pixels.
    landmarks : tuple of str
        The points file's landmark names behind each ``marker``, in the same order.
    origin : str
        Pixel origin the points were read as.
    custom_markers : tuple of CustomMarker
        Markers the marker map declares on a segment (the model lacks them); give them to the
        model with ``model.with_custom_markers(rec.model_custom_markers)``.
    """

    rig: CameraRig
    observations: object
    dlt_coefficients: np.ndarray
    landmarks: tuple[str, ...]
    origin: str
    custom_markers: tuple = ()

    @property
    def model_custom_markers(self) -> list[tuple]:
        """``(name, segment, offset)`` triples for :meth:`ArticulatedModel.with_custom_markers`."""
        return [(c.name, c.segment, c.offset) for c in self.custom_markers]


def load_dltdv_recording(points, calibration, *, profile=None, marker_map=None, fps=None,
                         origin="bottom-left", index_base=1, size=None, valid_markers=None,
                         segments=None, sigma_px=1.0) -> Recording:
    """Read DLTdv points and DLT coefficients (and optionally an easyWand profile).

    Parameters
    ----------
    points : path
        DLTdv ``xypts.csv`` (``ptN_camM_X/_Y`` or ``name_camM_U/_V`` headers).
    calibration : path
        DLT coefficient CSV (11 rows, one column per camera).
    profile : path, optional
        easyWand camera profile (``camIdx f W H cx cy AR r2 r4 t1 t2 r6``): image sizes and the
        lens distortion to remove.
    marker_map : path, optional
        TOML ``[markers]`` table mapping landmark names to model marker names; landmarks it does
        not name are dropped. Without it the landmarks keep their own names.
    fps : float, optional
        Frame rate (default 1: time in frames).
    origin : {"bottom-left", "top-left"}
        Pixel origin of the points file and the coefficients (DLTdv 5–7 and Argus:
        bottom-left; DLTdv8: top-left).
    index_base : {0, 1}
        Coordinate of the first pixel centre in the file (1 for DLTdv).
    size : (width, height), optional
        Image size in pixels, needed when no profile gives it.
    valid_markers : sequence of str, optional
        The model's marker names, to check the map against.
    segments : sequence of str, optional
        The model's segment labels, to check the map's custom markers against.
    sigma_px : float
        Standard deviation given to every digitised point, px.
    """
    coefs = read_dlt_coefficients(calibration)
    n_cam = coefs.shape[0]
    profiles = read_easywand_profile(profile) if profile is not None else None
    if profiles is not None and len(profiles) != n_cam:
        raise CalibrationError(f"{profile}: {len(profiles)} camera profiles but {calibration} "
                               f"has {n_cam} cameras")
    if profiles is not None:
        sizes = [(p.width, p.height) for p in profiles]
    elif size is not None:
        sizes = [tuple(int(v) for v in size)] * n_cam
    else:
        raise CalibrationError(f"{calibration}: the image size is unknown; give the easyWand "
                               "profile (--profile) or the size (--size W H)")
    heights = np.array([h for _, h in sizes], dtype=float)
    pts = read_dltdv_points(points, n_cameras=n_cam, origin=origin, index_base=index_base,
                            image_height=heights if origin == "bottom-left" else None)
    uv = pts.uv
    if profiles is not None:
        file_uv = undistort_easywand(pts.file_uv(), profiles)
        uv = pixels_to_opencv(file_uv, image_height=heights[None, :, None],
                              origin=origin, index_base=index_base)
    coefs_cv = dlt_change_convention(coefs, image_height=heights, from_origin=origin,
                                     from_index_base=index_base)
    cameras = tuple(dlt_to_camera(coefs_cv[c], sizes[c], name=f"cam{c + 1}", origin="top-left",
                                  index_base=0) for c in range(n_cam))
    rig = CameraRig(cameras)
    landmarks = list(pts.names)
    if marker_map is not None:
        mapping = read_marker_map(marker_map, valid_markers=valid_markers,
                                  point_names=landmarks, segments=segments)
        keep = [landmarks.index(k) for k in mapping]
        uv = uv[:, :, keep]
        landmarks = list(mapping)
        markers = [v.name if isinstance(v, CustomMarker) else v for v in mapping.values()]
        custom = tuple(v for v in mapping.values() if isinstance(v, CustomMarker))
    else:
        markers, custom = landmarks, ()
    if not markers:
        raise FormatError(f"{marker_map}: the marker map assigns none of the landmarks "
                          f"{pts.names}")
    seen = np.isfinite(uv).all(-1)
    frames = np.arange(uv.shape[0])
    obs = schema.observations_dataset(
        uv, np.where(seen, sigma_px, np.nan),
        np.where(seen, int(schema.Source.IMPORTED), int(schema.Source.NONE)),
        frames=frames, fps=float(fps) if fps else 1.0, cameras=rig.names, markers=markers,
        title=f"imported from {Path(points).name}", source_file=str(Path(points).name),
        pixel_convention_of_file=f"origin {origin}, first pixel centre {index_base}",
        undistorted=int(profiles is not None))
    return Recording(rig=rig, observations=obs, dlt_coefficients=coefs_cv,
                     landmarks=tuple(landmarks), origin=origin, custom_markers=custom)
