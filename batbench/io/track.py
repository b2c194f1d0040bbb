"""Track files: NetCDF with CF attributes, readable by plain xarray and netCDF4."""

from __future__ import annotations

from pathlib import Path

import xarray as xr

from batbench.errors import FormatError
from batbench.io.sequence import read_netcdf, write_netcdf

__all__ = ["save_track", "open_track"]

_REQUIRED = ("q", "joint_angle", "marker_xyz")


#: bytes: a variable larger than this is written a block of frames at a time
CHUNK_BYTES = 32 * 2**20


def save_track(ds: xr.Dataset, path, *, chunk_bytes: int = CHUNK_BYTES) -> Path:
    """Write a track Dataset to NetCDF-4 atomically (a temporary file, then a rename).

    An interrupted write never leaves a half-written file in place of a good one; variables are
    zlib-compressed losslessly (:func:`batbench.io.sequence.write_netcdf`). A per-frame variable
    larger than ``chunk_bytes`` (a long flight's ``chol_cov``: 92 kB a frame for bat52) is
    written in blocks of frames through dask, so it is never held whole in memory; the file
    holds the same values. Its HDF5 chunks are those blocks: with netCDF's default chunks
    ((667, 36, 36) for chol_cov) every block rewrote compressed chunks it shared with the next,
    and saving 2000 frames took 15 s of CPU instead of 1.9 s.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blocked = _in_frame_blocks(ds, chunk_bytes)
    chunks = {name: (var.chunks[0][0], *var.shape[1:]) for name, var in blocked.data_vars.items()
              if var.chunks is not None and ds[name].chunks is None}
    write_netcdf(blocked, path, chunks=chunks)
    return path


def _in_frame_blocks(ds: xr.Dataset, chunk_bytes: int) -> xr.Dataset:
    """``ds`` with its per-frame variables over ``chunk_bytes`` as dask arrays in frame blocks
    (read lazily from ``ds``'s own arrays)."""
    big = {name: var for name, var in ds.data_vars.items()
           if var.dims[:1] == ("frame",) and var.nbytes > chunk_bytes and var.chunks is None}
    if not big:
        return ds
    out = ds.copy(deep=False)
    for name, var in big.items():
        per_frame = max(1, var.nbytes // max(var.sizes["frame"], 1))
        out[name] = var.chunk({"frame": max(1, int(chunk_bytes // per_frame))})
    return out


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
