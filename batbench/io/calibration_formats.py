"""Any calibration a lab has, recognised by its content: aniposelib/Pose2Sim ``calibration.toml``,
OpenCV FileStorage YAML/XML, Argus DLT coefficients (+ profile), easyWand/DLTdv DLT
coefficients (+ profile). Each result says which format was read and which pixel convention
was assumed (reference/formats.md §2.9); the rig is always in OpenCV pixels.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from batbench.cameras import CameraRig, dlt_change_convention, dlt_to_camera
from batbench.errors import CalibrationError
from batbench.io.dltdv import ARGUS_PROFILE_HINTS
from batbench.schema import PIXEL_CONVENTION

__all__ = ["LoadedCalibration", "read_any_calibration", "detect_calibration_format",
           "CALIBRATION_FORMATS"]

CALIBRATION_FORMATS = ("calibration.toml", "opencv-yaml", "argus-dlt", "easywand-dlt")


@dataclass(frozen=True)
class LoadedCalibration:
    """A calibration read by :func:`read_any_calibration`.

    Attributes
    ----------
    rig : CameraRig
        Cameras in file order, OpenCV pixels.
    format : str
        One of :data:`CALIBRATION_FORMATS`.
    pixel_convention : str
        The pixel convention the file was read as (and converted from).
    path : Path
    """

    rig: CameraRig
    format: str
    pixel_convention: str
    path: Path


def _numeric_rows(text: str) -> list[list[float]] | None:
    rows = []
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            rows.append([float(v) for v in line.replace(",", " ").replace(";", " ").split()])
        except ValueError:
            return None
    return rows


def detect_calibration_format(path) -> str:
    """The format of a calibration file, from its content (and, for a DLT, its name).

    Returns
    -------
    str
        One of :data:`CALIBRATION_FORMATS`.

    Raises
    ------
    CalibrationError
        A missing file, a camera profile alone (it has no camera positions), or content that is
        none of the formats.

    Notes
    -----
    Argus and easyWand DLT files hold the same 11 x C numbers, but assume different pixel
    conventions that the numbers cannot reveal; Argus names them ``*-dlt-coefficients.csv``
    and easyWand ``*dltCoefs.csv``, so the name decides (any other name: easyWand/DLTdv).

    Argus' other camera files are recognised and refused with what to give instead
    (:data:`batbench.io.dltdv.ARGUS_PROFILE_HINTS`): its ``*-sba-profile.txt`` (17 columns)
    holds the bundle adjustment's cameras before the wand scaling and alignment, so it is
    not read as a calibration (decision: its frame is not the calibrated one, and the DLT
    coefficients plus the 12-column ``*-clicker_profile.txt`` hold the same cameras in the
    calibrated frame); its per-camera profiles (10 columns) lack the image size.
    """
    from batbench.io.opencv_yaml import looks_like_opencv_storage

    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    if looks_like_opencv_storage(path):
        return "opencv-yaml"
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: a binary file, not a calibration batbench reads "
                               f"({', '.join(CALIBRATION_FORMATS)})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        doc = None
    if doc and any(isinstance(v, dict) and "matrix" in v for v in doc.values()):
        return "calibration.toml"
    rows = _numeric_rows(text)
    if rows:
        widths = {len(r) for r in rows}
        if len(rows) == 11 or len(rows) == 8:
            return "argus-dlt" if "dlt-coefficients" in path.name.lower() else "easywand-dlt"
        if widths == {12}:
            raise CalibrationError(f"{path}: this is a camera profile (camIdx f W H cx cy AR "
                                   "r2 r4 t1 t2 r6): it has no camera positions; give the DLT "
                                   "coefficients as the calibration and this file as --profile")
        if len(widths) == 1 and next(iter(widths)) in ARGUS_PROFILE_HINTS:
            raise CalibrationError(f"{path}: this looks like "
                                   f"{ARGUS_PROFILE_HINTS[next(iter(widths))]}")
    raise CalibrationError(f"{path}: not a calibration batbench recognises: "
                           f"{', '.join(CALIBRATION_FORMATS)} (aniposelib/Pose2Sim TOML, OpenCV "
                           "FileStorage YAML/XML, Argus or easyWand 11 x C DLT CSV)")


def read_any_calibration(path, *, profile=None, size=None,
                         translation_scale: float = 1.0) -> LoadedCalibration:
    """Read a calibration of any supported format, recognised by content.

    Parameters
    ----------
    path : str or Path
    profile : str or Path, keyword-only
        Camera profile for a DLT calibration (image sizes; Argus: distortion too).
    size : (width, height), keyword-only
        Image size for a DLT calibration without profile.
    translation_scale : float, keyword-only
        Translation units → metres for TOML and OpenCV files.

    Returns
    -------
    LoadedCalibration

    Raises
    ------
    CalibrationError
        As the format's reader does; for an easyWand DLT with a distorting profile (its
        distortion is defined on the digitised points: use ``--points`` with ``--profile``).
    """
    from batbench.io.argus import read_argus_calibration
    from batbench.io.calibration import read_calibration
    from batbench.io.dltdv import read_dlt_with_sizes
    from batbench.io.opencv_yaml import read_opencv_calibration

    path = Path(path)
    fmt = detect_calibration_format(path)
    if fmt == "calibration.toml":
        rig = read_calibration(path, translation_scale=translation_scale)
        return LoadedCalibration(rig, fmt, PIXEL_CONVENTION + " (aniposelib/Pose2Sim)", path)
    if fmt == "opencv-yaml":
        cal = read_opencv_calibration(path, translation_scale=translation_scale)
        return LoadedCalibration(cal.rig, fmt, f"{cal.pixel_convention}; {cal.convention}",
                                 path)
    if fmt == "argus-dlt":
        cal = read_argus_calibration(path, profile=profile, size=size)
        return LoadedCalibration(cal.rig, fmt, cal.pixel_convention, path)
    coefs, profiles, sizes = read_dlt_with_sizes(
        path, profile=profile, size=size,
        missing_size_hint="a DLT needs the image size (its y axis starts at the bottom edge): "
                          "give the camera profile or the size W H")
    n_cam = coefs.shape[0]
    if profiles is not None and any(p.has_distortion for p in profiles):
        raise CalibrationError(
            f"{profile}: easyWand distortion is defined on DLTdv's digitised pixels "
            "(bottom-left, 1-based), so it cannot be attached to a camera for other "
            "points; undistort the video first, or track DLTdv points with --points "
            f"{path.name} --profile {Path(profile).name}")
    heights = np.array([h for _, h in sizes], dtype=float)
    coefs_cv = dlt_change_convention(coefs, image_height=heights, from_origin="bottom-left",
                                     from_index_base=1)
    rig = CameraRig([dlt_to_camera(coefs_cv[c], sizes[c], name=f"cam{c + 1}",
                                   origin="top-left", index_base=0) for c in range(n_cam)])
    return LoadedCalibration(rig, fmt, "easyWand/DLTdv 5-7: origin bottom-left, first pixel "
                                       "centre 1; converted to OpenCV pixels", path)
