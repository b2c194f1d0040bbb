"""Track files: NetCDF with CF attributes, readable by plain xarray and netCDF4."""

from __future__ import annotations

from pathlib import Path

import xarray as xr

from batbench.errors import FormatError
from batbench.io.sequence import read_netcdf, write_netcdf

__all__ = ["save_track", "open_track"]

_REQUIRED = ("q", "joint_angle", "marker_xyz")


def save_track(ds: xr.Dataset, path) -> Path:
    """Write a track Dataset to NetCDF-4 atomically (a temporary file, then a rename).

    An interrupted write never leaves a half-written file in place of a good one; variables are
    zlib-compressed losslessly (:func:`batbench.io.sequence.write_netcdf`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_netcdf(ds, path)
    return path


def open_track(path) -> xr.Dataset:
    """Load a track written by batbench (``Tracker.save``) into memory.

    Raises
    ------
    FormatError
        If the file is missing, not NetCDF, or lacks the track variables.
    """
    path = Path(path)
    ds = read_netcdf(path, error=FormatError, what="track file")
    missing = [v for v in _REQUIRED if v not in ds]
    if missing:
        raise FormatError(f"{path}: not a batbench track (missing {', '.join(missing)})")
    return ds
