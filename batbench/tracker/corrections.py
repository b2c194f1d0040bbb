"""The user's input to a track: corrections (with undo) and initialisation clicks.

A correction (paper §3.6) replaces one marker's measurement in one camera at one frame; it is
kept for the life of the track, applied again whenever that frame is (re-)measured or
(re-)fitted, and saved with the track as the ``correction_*`` variables. :class:`Corrections`
is the tracker's store of them, oldest first, so :meth:`Corrections.pop` is the undo.
:func:`write_clicks` writes the clicks of an initialisation into a track Dataset.

Indices here are frame *positions* in the track (0-based rows of its ``frame`` axis), camera
and marker *indices* (the rig's and the model's order); pixels are OpenCV pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from batbench import schema
from batbench.errors import InputError
from batbench.schema import Source

__all__ = ["Correction", "Corrections", "write_clicks"]

#: the track Dataset's dimension of the corrections
CORRECTION_DIM = "correction"


@dataclass(frozen=True)
class Correction:
    """One correction.

    Attributes
    ----------
    frame : int
        Frame position in the track.
    camera, marker : int
        Camera (rig order) and marker (model order) indices.
    uv : (float, float)
        The corrected position, OpenCV px (after snapping).
    sigma : float
        Its standard deviation, px.
    snapped : bool
        Moved onto an image feature.
    """

    frame: int
    camera: int
    marker: int
    uv: tuple[float, float]
    sigma: float
    snapped: bool


class Corrections:
    """The corrections of one track, oldest first.

    Parameters
    ----------
    items : iterable of Correction, optional
    """

    def __init__(self, items=()):
        self._items: list[Correction] = list(items)

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self):
        return iter(self._items)

    def add(self, correction: Correction) -> None:
        """Keep a new correction (the latest)."""
        self._items.append(correction)

    def pop(self) -> Correction:
        """Remove and return the latest correction (the undo)."""
        if not self._items:
            raise InputError("there is no correction to undo")
        return self._items.pop()

    def apply(self, index: int, uv: np.ndarray, sigma: np.ndarray, source=None) -> None:
        """Put the corrections of frame position ``index`` into one frame's arrays, in place.

        Parameters
        ----------
        index : int
        uv : (C, M, 2) ndarray
            px.
        sigma : (C, M) ndarray
            px.
        source : (C, M) int8 ndarray, optional
            Set to ``Source.USER`` where corrected.

        Later corrections of the same marker and camera win (they are applied in order).
        """
        for c in self._items:
            if c.frame == index:
                uv[c.camera, c.marker], sigma[c.camera, c.marker] = c.uv, c.sigma
                if source is not None:
                    source[c.camera, c.marker] = Source.USER

    def time_reversed(self, start: int, first: int) -> Corrections:
        """The corrections of positions ``first..start`` for the same frames in reverse order
        (position ``start`` becomes 0): what a backward pass from ``start`` needs."""
        return Corrections(replace(c, frame=start - c.frame) for c in self._items
                           if first <= c.frame <= start)

    def describe(self, frames, camera_names, marker_names) -> tuple:
        """``(frame number, camera name, marker name, uv, sigma, snapped)`` per correction,
        oldest first (``frames``: the track's frame numbers by position)."""
        return tuple((int(frames[c.frame]), camera_names[c.camera], marker_names[c.marker],
                      c.uv, c.sigma, c.snapped) for c in self._items)

    def write(self, ds, frames, camera_names, marker_names) -> None:
        """Replace ``ds``'s ``correction_*`` variables by these corrections (none: removed).

        The variables run along the dimension ``correction``: ``correction_frame`` (frame
        number), ``correction_camera``, ``correction_marker`` (names), ``correction_uv`` px,
        ``correction_sigma`` px, ``correction_snapped`` (0/1).
        """
        for name in [v for v in ds.data_vars if v.startswith("correction_")]:
            del ds[name]
        if not self._items:
            return
        c, dim = self._items, CORRECTION_DIM
        ds["correction_frame"] = (dim, np.array([frames[k.frame] for k in c], np.int64),
                                  {"long_name": "frame of a user correction"})
        ds["correction_camera"] = (dim, np.array([camera_names[k.camera] for k in c], str),
                                   {"long_name": "camera of a user correction"})
        ds["correction_marker"] = (dim, np.array([marker_names[k.marker] for k in c], str),
                                   {"long_name": "marker corrected"})
        ds["correction_uv"] = ((dim, schema.UV_AXIS), np.array([k.uv for k in c]),
                               {"long_name": "corrected 2D position",
                                **schema.pixel_attrs("correction_uv")})
        ds["correction_sigma"] = (dim, np.array([k.sigma for k in c]),
                                  {"long_name": "standard deviation of the correction",
                                   **schema.pixel_attrs("correction_sigma")})
        ds["correction_snapped"] = (dim, np.array([int(k.snapped) for k in c], np.int8),
                                    {"long_name": "snapped to an image corner (1) or not (0)",
                                     "units": "1"})


def write_clicks(ds, frame: int, uv: np.ndarray, sigma: np.ndarray) -> None:
    """Write an initialisation's clicks into a track Dataset, in place.

    As ``click_uv(camera, marker, uv_axis)`` px and ``click_sigma(camera, marker)`` px (NaN
    where not clicked), with the attribute ``click_frame`` (the observations file's names).

    Parameters
    ----------
    ds : xarray.Dataset
    frame : int
        Frame number clicked.
    uv : (C, M, 2) ndarray
        OpenCV px in model marker order, NaN = not clicked.
    sigma : (C, M) ndarray
        px.
    """
    for name in ("click_uv", "click_sigma"):
        dims, units, long_name = schema.VARIABLES[name]
        value = uv if name == "click_uv" else np.where(np.isfinite(uv[..., 0]), sigma, np.nan)
        ds[name] = (dims, value.copy(), {"units": units, "long_name": long_name,
                                         **schema.pixel_attrs(name)})
    ds.attrs["click_frame"] = int(frame)
