"""Track files: NetCDF with CF attributes, readable by plain xarray and netCDF4."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import xarray as xr

from batbench.errors import FormatError

__all__ = ["save_track", "open_track"]

_REQUIRED = ("q", "joint_angle", "marker_xyz")


def save_track(ds: xr.Dataset, path) -> Path:
    """Write a track Dataset to NetCDF atomically (a temporary file, then a rename).

    An interrupted write never leaves a half-written file in place of a good one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def open_track(path) -> xr.Dataset:
    """Load a track written by batbench (``Tracker.save``) into memory.

    Raises
    ------
    FormatError
        If the file is missing, not NetCDF, or lacks the track variables.
    """
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such track file")
    try:
        ds = xr.load_dataset(path, engine="netcdf4")
    except (OSError, ValueError) as exc:
        raise FormatError(f"{path}: not a readable NetCDF file ({exc})") from None
    missing = [v for v in _REQUIRED if v not in ds]
    if missing:
        raise FormatError(f"{path}: not a batbench track (missing {', '.join(missing)})")
    return ds
