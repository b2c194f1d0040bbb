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
    read_dlt_with_sizes,
    read_dltdv_points,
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
        Cameras decomposed from the DLT coefficients (OpenCV pixels, undistorted), or those
        of the calibration file.
    observations : xarray.Dataset
        Observations Dataset (``frame`` = 0-based row of the points file; ``marker`` = the
        model markers the map assigned, or the file's landmark names without a map).
    dlt_coefficients : (n_camera, 11) ndarray or None
        The coefficients re-expressed for OpenCV pixels (None for a calibration with lens
        distortion that is not a DLT: no DLT stands for it).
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
    dlt_coefficients: np.ndarray | None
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
        Any calibration :func:`batbench.io.calibration_formats.read_any_calibration`
        recognises: easyWand/DLTdv DLT coefficients (11 rows, one column per camera; fitted
        in the points' convention), Argus ``*-dlt-coefficients.csv``, aniposelib/Pose2Sim
        ``calibration.toml`` or OpenCV FileStorage YAML/XML. For the last three the points
        are converted from ``origin``/``index_base`` to OpenCV pixels and kept as clicked
        (distorted): the rig carries the calibration's own distortion.
    profile : path, optional
        easyWand camera profile (``camIdx f W H cx cy AR r2 r4 t1 t2 r6``): image sizes and the
        lens distortion to remove (DLT calibrations only; Argus: sizes and distortion as
        :func:`batbench.io.argus.read_argus_calibration` attaches it).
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

    Raises
    ------
    CalibrationError
        Naming the file: as the calibration's reader does; a ``profile`` with a TOML or OpenCV
        calibration (they hold their own intrinsics); a ``size`` that contradicts the
        calibration's image sizes.
    FormatError
        Naming the points file: columns that do not fit the calibration's camera count, or a
        marker map that keeps none of its landmarks.
    """
    from batbench.io.calibration_formats import detect_calibration_format

    fmt = detect_calibration_format(calibration)
    if fmt != "easywand-dlt":
        return _load_points_with_rig(points, calibration, fmt, profile=profile,
                                     marker_map=marker_map, fps=fps, origin=origin,
                                     index_base=index_base, size=size,
                                     valid_markers=valid_markers, segments=segments,
                                     sigma_px=sigma_px)
    coefs, profiles, sizes = read_dlt_with_sizes(
        calibration, profile=profile, size=size,
        missing_size_hint="the image size is unknown; give the easyWand profile (--profile) "
                          "or the size (--size W H)")
    n_cam = coefs.shape[0]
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
    return _recording(points, pts.names, uv, rig, coefs_cv, marker_map=marker_map, fps=fps,
                      origin=origin, convention=pts.pixel_convention, valid_markers=valid_markers,
                      segments=segments, sigma_px=sigma_px, undistorted=profiles is not None)


def _load_points_with_rig(points, calibration, fmt: str, *, profile, marker_map, fps, origin,
                          index_base, size, valid_markers, segments, sigma_px) -> Recording:
    """:func:`load_dltdv_recording` with a calibration other than easyWand/DLTdv coefficients.

    The points are converted from the file's convention to OpenCV pixels with the
    calibration's image heights and kept as clicked: the rig's own distortion models them.
    ``Recording.dlt_coefficients`` is None unless every camera is distortion-free (a DLT
    cannot stand for a distorting camera).
    """
    from batbench.cameras import camera_to_dlt
    from batbench.io.calibration_formats import read_any_calibration

    if profile is not None and fmt in ("calibration.toml", "opencv-yaml"):
        raise CalibrationError(f"{calibration}: a {fmt} calibration holds each camera's "
                               f"intrinsics and distortion; --profile {Path(profile).name} is "
                               "for DLT coefficient files only: leave it out")
    cal = read_any_calibration(calibration, profile=profile, size=size)
    rig = cal.rig
    sizes = [tuple(int(v) for v in cam.size) for cam in rig]
    if size is not None and any(s != tuple(int(v) for v in size) for s in sizes):
        raise CalibrationError(f"{calibration}: its cameras' image sizes are {sizes}, not the "
                               f"--size {size[0]} {size[1]} given; leave --size out")
    heights = np.array([h for _, h in sizes], dtype=float)
    pts = read_dltdv_points(points, n_cameras=len(rig), origin=origin, index_base=index_base,
                            image_height=heights if origin == "bottom-left" else None)
    coefs = None
    if not any(np.any(np.asarray(cam.dist) != 0) for cam in rig):
        try:
            coefs = np.stack([camera_to_dlt(cam) for cam in rig])
        except CalibrationError:    # the world origin in a focal plane: no DLT, none needed
            coefs = None
    return _recording(points, pts.names, pts.uv, rig, coefs, marker_map=marker_map, fps=fps,
                      origin=origin, convention=pts.pixel_convention, valid_markers=valid_markers,
                      segments=segments, sigma_px=sigma_px, undistorted=0,
                      calibration_format=cal.format,
                      calibration_pixel_convention=cal.pixel_convention)


def _recording(points, names, uv, rig, coefs, *, marker_map, fps, origin, convention,
               valid_markers, segments, sigma_px, undistorted, **attrs) -> Recording:
    """The Recording of points ``uv (frame, camera, landmark, 2)`` (OpenCV pixels) named
    ``names``, after the marker map."""
    landmarks = list(names)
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
                          f"{tuple(names)}")
    seen = np.isfinite(uv).all(-1)
    frames = np.arange(uv.shape[0])
    obs = schema.observations_dataset(
        uv, np.where(seen, sigma_px, np.nan),
        np.where(seen, int(schema.Source.IMPORTED), int(schema.Source.NONE)),
        frames=frames, fps=float(fps) if fps else 1.0, cameras=rig.names, markers=markers,
        title=f"imported from {Path(points).name}", source_file=str(Path(points).name),
        pixel_convention_of_file=convention,
        undistorted=int(undistorted), **attrs)
    return Recording(rig=rig, observations=obs, dlt_coefficients=coefs,
                     landmarks=tuple(landmarks), origin=origin, custom_markers=custom)
