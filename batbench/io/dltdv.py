"""DLTdv / easyWand files: DLT coefficients, camera profiles, digitised points, 3D results, and
batbench marker maps.

Formats: reference/formats.md §2.1–2.3. DLTdv 5–7 pixels have their origin at the lower left
and the first pixel centre at 1; DLTdv8 at the upper left, 1-based (§2.9). The importers here
convert points to OpenCV pixels **once**, and record the convention they assumed; DLT
coefficients stay as in the file (convert them with
:func:`batbench.cameras.dlt_change_convention` or :func:`batbench.cameras.dlt_to_camera`).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from batbench.cameras import (
    distort_normalized,
    pixels_from_opencv,
    pixels_to_opencv,
    undistort_normalized,
)
from batbench.errors import CalibrationError, FormatError, InputError
from batbench.io.files import atomic_write_text, read_text

__all__ = [
    "DltdvPoints",
    "DltdvXyz",
    "DltdvResiduals",
    "EasyWandProfile",
    "read_dlt_coefficients",
    "write_dlt_coefficients",
    "read_easywand_profile",
    "DltWithSizes",
    "read_dlt_with_sizes",
    "undistort_easywand",
    "distort_easywand",
    "read_dltdv_points",
    "write_dltdv_points",
    "read_dltdv_xyz",
    "read_dltdv_residuals",
    "read_dltdv_offsets",
    "write_dltdv_xyzpts",
    "write_dltdv_xyzres",
    "read_marker_map",
    "CustomMarker",
]


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _read_text(path: Path, what: str) -> str:
    return read_text(path, what)


def _parse_table(path: Path, text: str, *, n_header: int) -> tuple[list[str], np.ndarray]:
    """Header line(s) and a float table of a CSV, parsed strictly.

    Rules (issue 15: nothing silently repaired): every row is a frame, so a row is never
    dropped. ``NaN`` (any case) and empty cells are missing values; any other cell must be a
    finite number, else a :class:`FormatError` names its line, column and header. Lines whose
    first character is ``#`` are comments *only before the header* (tools write preambles
    there); a ``#`` line or a blank line among the rows is an error, because dropping it would
    shift every later frame. Blank lines at the end are ignored. One trailing comma on every
    row (one extra empty column) is accepted.
    """
    lines = text.splitlines()
    start = 0
    while start < len(lines) and lines[start].lstrip().startswith("#"):
        start += 1
    lines = lines[start:]
    while lines and not lines[-1].strip():
        lines.pop()
    if len(lines) < n_header or (n_header and not lines[0].strip()):
        raise FormatError(f"{path}: empty file (expected a header line)")
    header = [h.strip() for h in lines[0].split(",")] if n_header else []
    body = lines[n_header:]
    n_col = len(header) if n_header else len(body[0].split(",")) if body else 0
    if header and header[-1] == "" and n_col > 1:      # "a,b,c," header
        header, n_col = header[:-1], n_col - 1
    if not body:
        return header, np.empty((0, n_col))
    data = np.empty((len(body), n_col))
    for r, line in enumerate(body):
        lineno = start + n_header + r + 1
        if not line.strip() or line.lstrip().startswith("#"):
            kind = "blank" if not line.strip() else "a '#' comment"
            raise FormatError(f"{path}, line {lineno}: {kind} line among the data rows; every "
                              "row is a frame, so removing it would shift the later frames. "
                              "Delete the line or put NaN in its cells")
        fields = line.split(",")
        if len(fields) == n_col + 1 and not fields[-1].strip():
            fields = fields[:-1]
        if len(fields) != n_col:
            raise FormatError(f"{path}, line {lineno}: {len(fields)} columns, but the header "
                              f"has {n_col}; rows do not all have the same number of columns")
        cells = [f.strip() or "nan" for f in fields]
        try:
            row = np.array(cells, dtype=float)
        except ValueError:
            row = None
        bad = None
        if row is None:
            for j, cell in enumerate(cells):
                try:
                    float(cell)
                except ValueError:
                    bad = j
                    break
        elif np.isinf(row).any():
            bad = int(np.flatnonzero(np.isinf(row))[0])
        if bad is not None:
            name = f" ({header[bad]})" if header else ""
            raise FormatError(f"{path}, line {lineno}, column {bad + 1}{name}: "
                              f"{fields[bad].strip()!r} is not a finite number (write NaN or "
                              "leave the cell empty for a missing value)")
        data[r] = row
    return header, data


def _fmt(x: float) -> str:
    return "NaN" if not np.isfinite(x) else f"{x:.6f}"


def _write_csv(path, header: Sequence[str], data: np.ndarray) -> None:
    rows = [",".join(header)]
    rows += [",".join(_fmt(v) for v in row) for row in np.asarray(data, dtype=float)]
    atomic_write_text(path, "\n".join(rows) + "\n")


# --------------------------------------------------------------------------------------------
# DLT coefficients
# --------------------------------------------------------------------------------------------


def read_dlt_coefficients(path) -> np.ndarray:
    """Read an 11 × C DLT coefficient CSV (no header; one column per camera).

    Parameters
    ----------
    path : str or Path
        e.g. easyWand's ``<name>_dltCoefs.csv`` or Argus' ``-dlt-coefficients.csv``.

    Returns
    -------
    (C, 11) ndarray
        One row per camera, in file-column order. The pixel convention is the one the
        coefficients were fitted in (DLTdv 5–7 / easyWand: bottom-left, 1-based).

    Raises
    ------
    CalibrationError
        8 rows (a 2D DLT, unsupported), any other row count than 11, text or non-finite values.
    """
    path = Path(path)
    text = _read_text(path, "DLT coefficient")
    try:
        rows = [[float(v) for v in ln.replace(";", ",").split(",") if v.strip() != ""]
                for ln in text.splitlines() if ln.strip()]
    except ValueError:
        raise CalibrationError(f"{path}: DLT coefficients must be numbers only (11 rows x one "
                               "column per camera, no header)") from None
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise CalibrationError(f"{path}: rows have different numbers of columns {sorted(widths)}")
    c = np.array(rows, dtype=float)
    if c.shape[0] == 8:
        raise CalibrationError(f"{path}: 8 coefficient rows is a 2D (planar) DLT, which batbench "
                               "does not support; use an 11-row 3D DLT calibration")
    if c.shape[0] != 11:
        raise CalibrationError(f"{path}: expected 11 coefficient rows (one column per camera); "
                               f"got {c.shape[0]} rows x {c.shape[1]} columns")
    if not np.all(np.isfinite(c)):
        raise CalibrationError(f"{path}: non-finite DLT coefficient")
    return c.T.copy()


def write_dlt_coefficients(path, coefs) -> None:
    """Write ``(C, 11)`` coefficients as the 11 × C CSV of DLTdv/easyWand (full precision)."""
    c = np.asarray(coefs, dtype=float)
    if c.ndim != 2 or c.shape[1] != 11:
        raise CalibrationError(f"coefficients must have shape (C, 11); got {c.shape}")
    text = "\n".join(",".join(repr(float(v)) for v in row) for row in c.T) + "\n"
    atomic_write_text(path, text)


# --------------------------------------------------------------------------------------------
# easyWand camera profiles
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EasyWandProfile:
    """One row of an easyWand/DLTdv camera profile: ``camIdx f W H cx cy AR r2 r4 t1 t2 r6``.

    Attributes
    ----------
    camera_index : int
        1-based camera number.
    focal : float
        Focal length, px.
    width, height : int
        Image size, px (files in the wild have typos here: check against the video).
    cx, cy : float
        Principal point, px, in the pixel convention of the digitised points.
    aspect_ratio : float
        Pixel aspect ratio ``fy / fx``; ``fy = focal * aspect_ratio``.
    r2, r4, r6 : float
        Radial coefficients (OpenCV ``k1``, ``k2``, ``k3``).
    t1, t2 : float
        Tangential coefficients (OpenCV ``p1``, ``p2``).
    """

    camera_index: int
    focal: float
    width: int
    height: int
    cx: float
    cy: float
    aspect_ratio: float
    r2: float
    r4: float
    t1: float
    t2: float
    r6: float

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix ``(3, 3)`` in the profile's pixel convention."""
        return np.array([[self.focal, 0.0, self.cx],
                         [0.0, self.focal * self.aspect_ratio, self.cy],
                         [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """Distortion in OpenCV order ``k1 k2 p1 p2 k3``, ``(5,)``."""
        return np.array([self.r2, self.r4, self.t1, self.t2, self.r6])

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is nonzero."""
        return bool(np.any(self.dist))


ARGUS_PROFILE_HINTS = {
    17: ("an Argus *-sba-profile.txt (fx cx cy AR s r2 r4 t1 t2 r6 q0 qi qj qk tx ty tz per "
         "camera). Argus' wand module writes it straight from its bundle adjustment, before the "
         "wand length scales and the reference points align the scene (argus_gui wand.py), so "
         "its camera positions are not those of the calibration; give the "
         "*-dlt-coefficients.csv as the calibration and the 12-column *-clicker_profile.txt as "
         "--profile"),
    10: ("an Argus per-camera *-camera-N-profile.txt (camIdx f cx cy AR r2 r4 t1 t2 r6), which "
         "has no image size; give the 12-column *-clicker_profile.txt Argus writes beside it "
         "(camIdx f W H cx cy AR r2 r4 t1 t2 r6) as --profile"),
}
"""What a whitespace table of 17 or 10 columns per row is, and what to give instead."""


def read_easywand_profile(path) -> list[EasyWandProfile]:
    """Read an easyWand/DLTdv camera profile (whitespace separated, 12 columns per row).

    Returns
    -------
    list of EasyWandProfile
        One per row, in file order.

    Raises
    ------
    CalibrationError
        A row without 12 numbers, or a non-positive focal length.
    """
    path = Path(path)
    out = []
    for lineno, line in enumerate(_read_text(path, "camera profile").splitlines(), start=1):
        fields = line.replace(",", " ").split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != 12:
            hint = ARGUS_PROFILE_HINTS.get(len(fields))
            raise CalibrationError(f"{path}, line {lineno}: a profile row has 12 columns "
                                   f"(camIdx f W H cx cy AR r2 r4 t1 t2 r6); got {len(fields)}"
                                   + (f": this looks like {hint}" if hint else ""))
        try:
            v = [float(x) for x in fields]
        except ValueError:
            raise CalibrationError(f"{path}, line {lineno}: non-numeric profile value") from None
        if not np.all(np.isfinite(v)) or v[1] <= 0 or v[6] <= 0:
            raise CalibrationError(f"{path}, line {lineno}: focal length and aspect ratio must "
                                   f"be positive finite numbers; got f={v[1]}, AR={v[6]}")
        out.append(EasyWandProfile(int(v[0]), v[1], int(v[2]), int(v[3]), *v[4:]))
    if not out:
        raise CalibrationError(f"{path}: no profile rows")
    return out


class DltWithSizes(NamedTuple):
    """DLT coefficients with the image size of every camera (from :func:`read_dlt_with_sizes`).

    Attributes
    ----------
    coefs : (C, 11) ndarray
        As :func:`read_dlt_coefficients` returns them (the file's pixel convention).
    profiles : list of EasyWandProfile or None
        One per camera, in file order, when a profile was given.
    sizes : list of (width, height)
        Image size of every camera, px.
    """

    coefs: np.ndarray
    profiles: list[EasyWandProfile] | None
    sizes: list[tuple[int, int]]


def read_dlt_with_sizes(path, *, profile=None, size=None, missing_size_hint: str) -> DltWithSizes:
    """Read DLT coefficients and the per-camera image sizes from a profile or one given size.

    A DLT in DLTdv/easyWand/Argus pixels has its y axis at the bottom edge, so converting it to
    OpenCV pixels needs every camera's image height: the profile's sizes win; else ``size``
    serves all cameras; else it is an error, before any work is done.

    Parameters
    ----------
    path : str or Path
        The 11 x C coefficient CSV (see :func:`read_dlt_coefficients`).
    profile : str or Path, optional
        easyWand/DLTdv camera profile, one row per camera.
    size : (width, height), optional
        Image size of every camera, px, when no profile is given.
    missing_size_hint : str, keyword-only
        What the caller's user should do when neither gives the size (it follows
        ``"<path>: "`` in the error), e.g. which command-line options to pass.

    Returns
    -------
    DltWithSizes

    Raises
    ------
    CalibrationError
        As :func:`read_dlt_coefficients` and :func:`read_easywand_profile`; a profile whose
        camera count differs from the coefficients'; no image size.
    """
    coefs = read_dlt_coefficients(path)
    n_cam = coefs.shape[0]
    profiles = read_easywand_profile(profile) if profile is not None else None
    if profiles is not None and len(profiles) != n_cam:
        raise CalibrationError(f"{profile}: {len(profiles)} camera profiles but {path} has "
                               f"{n_cam} cameras")
    if profiles is not None:
        sizes = [(p.width, p.height) for p in profiles]
    elif size is not None:
        sizes = [tuple(int(v) for v in size)] * n_cam
    else:
        raise CalibrationError(f"{path}: {missing_size_hint}")
    return DltWithSizes(coefs, profiles, sizes)


def _profile_arrays(uv: np.ndarray, profile) -> tuple[np.ndarray, np.ndarray]:
    """K ``(..., 3, 3)`` and dist ``(..., 8)`` broadcastable against ``uv (..., 2)``."""
    if isinstance(profile, EasyWandProfile):
        K = profile.K
        d = np.pad(profile.dist, (0, 3))
        return K, d
    profiles = list(profile)
    if uv.ndim < 3 or uv.shape[-3] != len(profiles):
        raise InputError(f"with {len(profiles)} profiles uv must have shape (..., "
                         f"{len(profiles)}, N, 2); got {uv.shape}")
    K = np.stack([p.K for p in profiles])[:, None]
    d = np.stack([np.pad(p.dist, (0, 3)) for p in profiles])[:, None]
    return K, d


def _fixed_point_undistort(xy_d: np.ndarray, d8: np.ndarray, n_iter: int) -> np.ndarray:
    """Bouguet's ``comp_distortion_oulu`` fixed point (as MATLAB toolboxes run it), n_iter times."""
    k1, k2, p1, p2, k3 = (d8[..., i] for i in range(5))
    xd, yd = xy_d[..., 0], xy_d[..., 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(n_iter):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return np.stack([x, y], axis=-1)


def undistort_easywand(uv, profile, *, n_iter: int | None = None) -> np.ndarray:
    """Remove easyWand lens distortion from digitised pixels.

    easyWand (and DLTdv8's undistortion transforms built from a profile) model distortion in
    pixel space about the profile's principal point, normalised by its focal length, with the
    Bouguet/OpenCV radial-tangential polynomial; the DLT coefficients then map world points to
    *undistorted* pixels.

    Parameters
    ----------
    uv : (..., 2) or (..., C, N, 2) array_like
        Distorted pixels in the profile's convention (that of the digitised points, e.g.
        DLTdv bottom-left 1-based) — apply this before any pixel-convention conversion.
    profile : EasyWandProfile or sequence of C EasyWandProfile
        One profile for all pixels, or one per camera (then ``uv`` has a camera axis at -3).

    n_iter : int, keyword-only
        ``None`` (default) inverts the distortion to machine precision (Newton). An integer
        runs that many iterations of the Bouguet fixed point instead, as MATLAB
        undistortion transforms do (easyWand's ``camud`` data records ``n_iter``, e.g. 3);
        on the cave-bat wand the two differ by < 0.01 px in median DLT residual.

    Returns
    -------
    ndarray, same shape as ``uv``
        Undistorted pixels; NaN where the distortion cannot be inverted.

    Notes
    -----
    Checked on real data (tests/test_realdata_triangulation.py): undistorting the 2018-07-28
    cave-bat wand points with their profile brings the median DLTdv residual with that night's
    easyWand DLT from 1.15 px to 0.36 px (easyWand reports 0.34–0.41 px), while applying the
    polynomial the other way round makes it 2.1 px.
    """
    uv = np.asarray(uv, dtype=float)
    K, d = _profile_arrays(uv, profile)
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (uv[..., 0] - K[..., 0, 2]) / K[..., 0, 0]
    if n_iter is None:
        xy = undistort_normalized(np.stack([x, y], axis=-1), d)
    else:
        xy = _fixed_point_undistort(np.stack([x, y], axis=-1), d, int(n_iter))
    return np.stack([xy[..., 0] * K[..., 0, 0] + K[..., 0, 2],
                     xy[..., 1] * K[..., 1, 1] + K[..., 1, 2]], axis=-1)


def distort_easywand(uv, profile) -> np.ndarray:
    """Apply easyWand lens distortion to undistorted pixels (inverse of
    :func:`undistort_easywand`, same parameters)."""
    uv = np.asarray(uv, dtype=float)
    K, d = _profile_arrays(uv, profile)
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (uv[..., 0] - K[..., 0, 2]) / K[..., 0, 0]
    xy = distort_normalized(np.stack([x, y], axis=-1), d)
    return np.stack([xy[..., 0] * K[..., 0, 0] + K[..., 0, 2],
                     xy[..., 1] * K[..., 1, 1] + K[..., 1, 2]], axis=-1)


# --------------------------------------------------------------------------------------------
# digitised points
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DltdvPoints:
    """Digitised 2D points read from a DLTdv ``xypts.csv``.

    Attributes
    ----------
    names : tuple of str
        Point (landmark) names in file order (``pt1``, … or DLTdv8 point names).
    uv : (frame, camera, point, 2) ndarray
        OpenCV pixels (top-left origin, 0-based); NaN where not digitised. Row ``r`` of the
        file is frame ``r`` (0-based here).
    origin_assumed : str
        The pixel origin the file was read as (``"bottom-left"`` or ``"top-left"``).
    index_base_assumed : int
        The first-pixel-centre coordinate the file was read as (1 for DLTdv).
    image_height : (camera,) ndarray or None
        Heights used for a bottom-left conversion (None for top-left files).
    layout : str
        ``"DLTdv"`` or ``"Argus"`` (Argus Clicker's ``{track}_cam_{n}_x/_y`` columns, whose
        x is 0-based; they are read as DLTdv 5-7 pixels after adding 1 to x, so
        ``origin_assumed``/``index_base_assumed`` and :meth:`file_uv` are DLTdv 5-7's).
    """

    names: tuple[str, ...]
    uv: np.ndarray
    origin_assumed: str
    index_base_assumed: int
    image_height: np.ndarray | None
    layout: str = "DLTdv"

    @property
    def pixel_convention(self) -> str:
        """The convention the file's pixels were read as, in words."""
        if self.layout == "Argus":
            return "Argus: origin bottom-left, x from 0 (first pixel centre 0), y = H - row"
        return f"origin {self.origin_assumed}, first pixel centre {self.index_base_assumed}"

    @property
    def n_cameras(self) -> int:
        """Number of cameras."""
        return self.uv.shape[1]

    def file_uv(self) -> np.ndarray:
        """The points back in the file's convention, ``(frame, camera, point, 2)``.

        That is the convention the lab's DLT coefficients were fitted in, for
        :func:`batbench.cameras.dlt_triangulate` with the file's coefficients.
        """
        h = None if self.image_height is None else self.image_height[:, None]
        return pixels_from_opencv(self.uv, image_height=h, origin=self.origin_assumed,
                                  index_base=self.index_base_assumed)


_XY_RE = re.compile(r"^(?P<name>.+)_cam(?P<cam>\d+)_(?P<axis>[XYUVxyuv])$")
_ARGUS_XY_RE = re.compile(r"^(?P<name>.+)_cam_(?P<cam>\d+)_(?P<axis>[xy])$")


def _argus_layout(path: Path, header: list[str], n_cameras: int):
    """The column order and track names of an Argus Clicker ``-xypts.csv``, or None.

    Argus names columns ``{track}_cam_{n}_x/_y`` and writes them in ``sorted()`` order of the
    names (``cam_10`` before ``cam_2``; reference/formats.md §2.4). Returns the column index of
    every (track, camera, axis) in DLTdv order — tracks in order of first appearance, cameras
    by number — and the track names; raises :class:`FormatError` when the Argus names do not
    give every track both axes of cameras 1..``n_cameras`` exactly once.
    """
    matches = [_ARGUS_XY_RE.match(h) for h in header]
    if not header or not all(matches):
        return None
    where: dict[tuple[str, int, str], int] = {}
    names: list[str] = []
    for j, m in enumerate(matches):
        key = (m["name"], int(m["cam"]), m["axis"])
        if key in where:
            raise FormatError(f"{path}: column {header[j]!r} appears twice")
        where[key] = j
        if m["name"] not in names:
            names.append(m["name"])
    order = []
    for name in names:
        for cam in range(1, n_cameras + 1):
            for axis in "xy":
                if (name, cam, axis) not in where:
                    raise FormatError(
                        f"{path}: an Argus points file (columns {{track}}_cam_{{n}}_x/_y) "
                        f"without '{name}_cam_{cam}_{axis}': every track needs x and y of "
                        f"cameras 1..{n_cameras} (check the camera count against the "
                        "calibration)")
                order.append(where[(name, cam, axis)])
    if len(order) != len(header):
        raise FormatError(f"{path}: {len(header)} Argus columns, but {len(names)} track(s) of "
                          f"{n_cameras} cameras make {len(order)}; check the camera count "
                          "against the calibration")
    return order, names


def read_dltdv_points(
    path,
    *,
    n_cameras: int,
    origin: str = "bottom-left",
    index_base: int = 1,
    image_height=None,
) -> DltdvPoints:
    """Read a DLTdv ``xypts.csv`` (or Argus Clicker ``-xypts.csv``) as OpenCV pixels.

    An Argus file is recognised by its ``{track}_cam_{n}_x/_y`` column names, reordered by
    camera number (Argus writes ``cam_10`` before ``cam_2``) and read in Argus' fixed
    convention (origin bottom-left, x from 0; reference/formats.md §2.9), which
    ``origin``/``index_base`` must then leave at their defaults.

    Parameters
    ----------
    path : str or Path
    n_cameras : int, keyword-only
        Number of cameras (the file does not say; take it from the calibration).
    origin : {"bottom-left", "top-left"}, keyword-only
        Pixel origin of the file: DLTdv 5–7 bottom-left (default), DLTdv8 top-left.
    index_base : {1, 0}, keyword-only
        Coordinate of the first pixel centre (DLTdv: 1, MATLAB).
    image_height : int or sequence of int, keyword-only
        Image height(s) in px, one per camera or one for all; needed for bottom-left files.

    Returns
    -------
    DltdvPoints

    Raises
    ------
    FormatError
        When the column count does not fit ``n_cameras`` (saying both), or the header does not
        follow ``{name}_cam{j}_X/_Y`` (≤ 8.3) or ``{name}_cam{j}_U/_V`` (8.4) in point-major,
        camera-minor order.
    InputError
        A bottom-left file without ``image_height``.
    """
    path = Path(path)
    if n_cameras < 1:
        raise InputError(f"n_cameras must be positive; got {n_cameras}")
    header, data = _parse_table(path, _read_text(path, "DLTdv points"), n_header=1)
    if data.shape[0] == 0:
        raise FormatError(f"{path}: the points file has a header but no rows (no frames)")
    argus = _argus_layout(path, header, n_cameras)
    if argus is not None:
        if (origin, index_base) != ("bottom-left", 1):
            raise FormatError(f"{path}: an Argus points file is always in Argus' convention "
                              "(origin bottom-left, x from 0); it cannot be read as origin "
                              f"{origin!r}, first pixel centre {index_base}: leave --origin at "
                              "its default")
        order, names = argus
        data = data[:, order].copy()
        # Argus x is OpenCV's x (0-based), its y is H - OpenCV y, which is DLTdv 5-7's y:
        # shift x by one to DLTdv 5-7's convention and read on as such (file_uv() then gives
        # the DLTdv pixels that an easyWand DLT expects)
        data[:, 0::2] += 1.0
        header = [f"{n}_cam{c}_{a}" for n in names for c in range(1, n_cameras + 1)
                  for a in "XY"]
    per_point = 2 * n_cameras
    if len(header) == 0 or len(header) % per_point:
        raise FormatError(
            f"{path}: {len(header)} columns do not fit {n_cameras} camera(s) "
            f"(expected a multiple of 2 x {n_cameras} = {per_point}: u and v per camera per "
            "point); check n_cameras against the calibration"
        )
    n_points = len(header) // per_point
    names = []
    for p in range(n_points):
        block = header[p * per_point:(p + 1) * per_point]
        name = block[0][:-7] if len(block[0]) > 7 else block[0]
        for j, col in enumerate(block):
            m = _XY_RE.match(col)
            want_cam = j // 2 + 1
            want_axis = ("XU" if j % 2 == 0 else "YV")
            if (m is None or m["name"] != name or int(m["cam"]) != want_cam
                    or m["axis"].upper() not in want_axis):
                raise FormatError(
                    f"{path}: column {p * per_point + j + 1} is {col!r}; expected "
                    f"'{name}_cam{want_cam}_{want_axis[0]}' (or _{want_axis[1]}) — DLTdv "
                    "columns are point-major, camera-minor, u then v"
                )
        names.append(name)
    if len(set(names)) != len(names):
        raise FormatError(f"{path}: repeated point names {names}")
    raw = data.reshape(data.shape[0], n_points, n_cameras, 2).transpose(0, 2, 1, 3)
    heights = None
    if origin == "bottom-left":
        if image_height is None:
            raise InputError(
                f"{path}: converting bottom-left (DLTdv 5-7) pixels to OpenCV needs "
                "image_height (per camera); pass origin='top-left' for DLTdv8 files"
            )
        heights = np.broadcast_to(np.asarray(image_height, dtype=float), (n_cameras,)).copy()
    uv = pixels_to_opencv(raw, image_height=None if heights is None else heights[:, None],
                          origin=origin, index_base=index_base)
    return DltdvPoints(tuple(names), uv, origin, index_base, heights,
                       "Argus" if argus is not None else "DLTdv")


def write_dltdv_points(
    path,
    names: Sequence[str],
    uv,
    *,
    origin: str = "top-left",
    index_base: int = 1,
    image_height=None,
    axis_labels: str = "UV",
) -> None:
    """Write OpenCV pixels ``uv (frame, camera, point, 2)`` as a DLTdv ``xypts.csv``.

    ``origin``/``index_base`` give the convention to write (DLTdv8: top-left, 1-based, the
    default); ``axis_labels`` ``"UV"`` (DLTdv 8.4) or ``"XY"`` (≤ 8.3). ``%.6f``, ``NaN``.
    """
    uv = np.asarray(uv, dtype=float)
    if uv.ndim != 4 or uv.shape[-1] != 2 or uv.shape[2] != len(names):
        raise InputError(f"uv must have shape (frame, camera, {len(names)}, 2); got {uv.shape}")
    if axis_labels not in ("UV", "XY"):
        raise InputError(f"axis_labels must be 'UV' or 'XY'; got {axis_labels!r}")
    n_cam = uv.shape[1]
    h = None
    if image_height is not None:
        h = np.broadcast_to(np.asarray(image_height, dtype=float), (n_cam,))[:, None]
    out = pixels_from_opencv(uv, image_height=h, origin=origin, index_base=index_base)
    header = [f"{n}_cam{j + 1}_{a}" for n in names for j in range(n_cam) for a in axis_labels]
    _write_csv(path, header, out.transpose(0, 2, 1, 3).reshape(uv.shape[0], -1))


# --------------------------------------------------------------------------------------------
# 3D results
# --------------------------------------------------------------------------------------------


class DltdvXyz(NamedTuple):
    """Points of a DLTdv ``xyzpts.csv`` (or ``xyzCI.csv``, ``xyzFilt.csv``).

    ``names`` in file order; ``xyz (frame, point, 3)``, metres for easyWand calibrations
    (for ``xyzCI`` the 95 % half-widths); NaN missing.
    """

    names: tuple[str, ...]
    xyz: np.ndarray


class DltdvResiduals(NamedTuple):
    """A DLTdv ``xyzres.csv``: ``names`` and ``residual (frame, point)`` px (``dltres``)."""

    names: tuple[str, ...]
    residual: np.ndarray


_XYZ_RE = re.compile(r"^(?P<name>.+?)(?:filt)?_(?P<axis>[XYZxyz])(?:\+-CI)?$")


def read_dltdv_xyz(path) -> DltdvXyz:
    """Read a DLTdv ``xyzpts.csv`` (``{name}_X,_Y,_Z``), ``xyzCI.csv`` (``{name}_X+-CI`` …) or
    ``xyzFilt.csv`` (``{name}filt_X`` …).

    Returns
    -------
    DltdvXyz
        ``names`` and ``xyz (frame, point, 3)``.

    Raises
    ------
    FormatError
        When the header is not X, Y, Z triplets of one name each.
    """
    path = Path(path)
    header, data = _parse_table(path, _read_text(path, "DLTdv 3D"), n_header=1)
    if len(header) == 0 or len(header) % 3:
        raise FormatError(f"{path}: {len(header)} columns are not X, Y, Z triplets")
    names = []
    for p in range(len(header) // 3):
        cols = header[3 * p:3 * p + 3]
        ms = [_XYZ_RE.match(c) for c in cols]
        if (any(m is None for m in ms) or [m["axis"].upper() for m in ms] != ["X", "Y", "Z"]
                or len({m["name"] for m in ms}) != 1):
            raise FormatError(f"{path}: columns {cols} are not '{{name}}_X, _Y, _Z'")
        names.append(ms[0]["name"])
    xyz = data.reshape(data.shape[0], len(names), 3)
    return DltdvXyz(tuple(names), xyz)


def read_dltdv_residuals(path) -> DltdvResiduals:
    """Read a DLTdv ``xyzres.csv`` (``{name}_dltres``; bare names, as Argus writes, too)."""
    path = Path(path)
    header, data = _parse_table(path, _read_text(path, "DLTdv residual"), n_header=1)
    names = tuple(h[:-7] if h.endswith("_dltres") else h for h in header)
    return DltdvResiduals(names, data)


def read_dltdv_offsets(path) -> np.ndarray:
    """Read a DLTdv ``offsets.csv`` (``cam{j}_offset``): ``(frame, camera)`` frame offsets.

    Offsets may be fractional (DLTdv interpolates sub-frame). batbench's importers assume
    zero offsets; check with this before triangulating.
    """
    path = Path(path)
    header, data = _parse_table(path, _read_text(path, "DLTdv offsets"), n_header=1)
    for j, h in enumerate(header):
        if h.lower() not in (f"cam{j + 1}_offset", f"camera_{j + 1}"):
            raise FormatError(f"{path}: column {j + 1} is {h!r}; expected 'cam{j + 1}_offset'")
    return data


def write_dltdv_xyzpts(path, names: Sequence[str], xyz) -> None:
    """Write ``xyz (frame, point, 3)`` as a DLTdv ``xyzpts.csv`` (``%.6f``, ``NaN``)."""
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 3 or xyz.shape[1:] != (len(names), 3):
        raise InputError(f"xyz must have shape (frame, {len(names)}, 3); got {xyz.shape}")
    header = [f"{n}_{a}" for n in names for a in "XYZ"]
    _write_csv(path, header, xyz.reshape(xyz.shape[0], -1))


def write_dltdv_xyzres(path, names: Sequence[str], residual) -> None:
    """Write ``residual (frame, point)`` px as a DLTdv ``xyzres.csv`` (``{name}_dltres``)."""
    residual = np.asarray(residual, dtype=float)
    if residual.ndim != 2 or residual.shape[1] != len(names):
        raise InputError(f"residual must have shape (frame, {len(names)}); got {residual.shape}")
    _write_csv(path, [f"{n}_dltres" for n in names], residual)


# --------------------------------------------------------------------------------------------
# marker maps
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CustomMarker:
    """A landmark the model lacks, declared in a marker map as riding on a segment.

    Attributes
    ----------
    name : str
        The marker's name in the track (``marker_xyz`` etc.).
    segment : str
        ``"body"`` or a side and segment name of the model (``"left_radius"``).
    offset : (3,) tuple of float or None
        Position in the segment's frame from its base, metres; None = estimate it.
    """

    name: str
    segment: str
    offset: tuple[float, float, float] | None = None


def read_marker_map(
    path,
    *,
    valid_markers: Sequence[str] | None = None,
    point_names: Sequence[str] | None = None,
    segments: Sequence[str] | None = None,
) -> dict[str, str | CustomMarker]:
    """Read a marker map: TOML ``[markers]`` with ``pt1 = "left_d3_tip"`` lines.

    A landmark the model lacks is declared as a custom marker on a segment:
    ``pt7 = { segment = "body", name = "sternum" }`` (position estimated from the recording), or
    with ``offset = [x, y, z]`` (metres, the segment's frame, from the segment's base).

    Parameters
    ----------
    path : str or Path
    valid_markers : sequence of str, keyword-only
        The model's marker names; when given, string values outside it raise.
    point_names : sequence of str, keyword-only
        The points file's landmark names; when given, keys outside it raise.
    segments : sequence of str, keyword-only
        The model's segment labels (``ArticulatedModel.segment_labels``); when given, custom
        markers on other segments raise.

    Returns
    -------
    dict
        Landmark name → model marker name or :class:`CustomMarker`, in file order.

    Raises
    ------
    FormatError
        Not TOML, no ``[markers]`` table, a value that is neither a marker name nor a custom
        marker table, two landmarks mapped to one marker, or unknown names (all of them listed,
        with the valid ones).
    """
    path = Path(path)
    try:
        doc = tomllib.loads(_read_text(path, "marker map"))
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"{path}: not valid TOML ({exc})") from None
    table = doc.get("markers")
    if not isinstance(table, dict):
        raise FormatError(f'{path}: no [markers] table (expected lines like pt1 = "left_d3_tip")')
    mapping: dict[str, str | CustomMarker] = {}
    for k, v in table.items():
        if isinstance(v, str):
            mapping[k] = v
        elif isinstance(v, dict):
            mapping[k] = _custom_marker(path, k, v, segments)
        else:
            raise FormatError(
                f"{path}: entry {k} = {v!r} is neither a model marker name (pt1 = "
                '"left_d3_tip") nor a custom marker table (pt7 = { segment = "body", name = '
                '"sternum" })')
    seen: dict[str, str] = {}
    for k, v in mapping.items():
        name = v.name if isinstance(v, CustomMarker) else v
        if name in seen:
            raise FormatError(f"{path}: landmarks {seen[name]!r} and {k!r} both map to marker "
                              f"{name!r}")
        seen[name] = k
    if valid_markers is not None:
        valid = set(valid_markers)
        unknown = [v for v in mapping.values() if isinstance(v, str) and v not in valid]
        if unknown:
            raise FormatError(f"{path}: unknown marker name(s) {unknown}; valid markers are "
                              f"{list(valid_markers)}; declare a landmark the model lacks as "
                              '{ segment = "...", name = "..." }')
        clash = [v.name for v in mapping.values() if isinstance(v, CustomMarker)
                 and v.name in valid]
        if clash:
            raise FormatError(f"{path}: custom marker name(s) {clash} are the model's own "
                              "markers; map the landmark to the name as a string instead")
    if point_names is not None:
        unknown = [k for k in mapping if k not in set(point_names)]
        if unknown:
            raise FormatError(f"{path}: landmark(s) {unknown} are not in the points file, "
                              f"which has {list(point_names)}")
    return mapping


def _custom_marker(path, key, entry: dict, segments) -> CustomMarker:
    extra = sorted(set(entry) - {"segment", "name", "offset"})
    if extra or not isinstance(entry.get("segment"), str):
        raise FormatError(f"{path}: custom marker {key} needs segment = \"...\" (and name, "
                          f"optionally offset = [x, y, z] m); got {entry!r}")
    name = entry.get("name", key)
    if not isinstance(name, str) or not name:
        raise FormatError(f"{path}: custom marker {key}: name must be a string, got {name!r}")
    segment = entry["segment"]
    if segments is not None and segment not in segments:
        raise FormatError(f"{path}: custom marker {key} ({name!r}) is on segment {segment!r}, "
                          f"which the model does not have; segments are {', '.join(segments)}")
    offset = entry.get("offset")
    if offset is not None:
        ok = isinstance(offset, list) and len(offset) == 3 and all(
            isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x)
            for x in offset)
        if not ok:
            raise FormatError(f"{path}: custom marker {key} ({name!r}): offset must be "
                              f"[x, y, z] in metres, got {offset!r}")
        offset = tuple(float(x) for x in offset)
    return CustomMarker(name=name, segment=segment, offset=offset)
