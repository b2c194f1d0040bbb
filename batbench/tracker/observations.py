"""The tracker's input as arrays: observations and clicks in the model's marker order.

An Observations Dataset (DESIGN.md: ``uv(frame, camera, marker, uv_axis)``, ``sigma``,
``source``, optional ``click_uv``/``click_sigma``) may name any subset of the model's markers
in any order; the tracker works on arrays over all the model's markers, NaN where a marker is
not observed. :func:`align_observations` makes them once, :func:`clicks_as_arrays` does the
same for the clicks given to ``Tracker.initialize``, and :func:`first_good_frame` chooses
where to start.

Shapes: ``F`` frames, ``C`` cameras (the rig's order, which the data must match), ``M`` model
markers; pixels are OpenCV pixels.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import xarray as xr

from batbench import schema
from batbench.errors import InputError
from batbench.schema import Source
from batbench.tracker.initialize import InitializationError

__all__ = ["AlignedObservations", "align_observations", "clicks_as_arrays",
           "first_good_frame", "marker_columns"]


class AlignedObservations(NamedTuple):
    """Observations over the model's markers.

    Attributes
    ----------
    arrays : tuple
        ``(frames (F,), uv (F, C, M, 2) px, sigma (F, C, M) px, source (F, C, M) int8)``; a
        point without a source is ``Source.IMPORTED``, one without a sigma has
        ``marker_sigma_px``.
    available : (M,) bool ndarray
        The markers the data has at all.
    clicks : tuple or None
        ``(frame number, uv (C, M, 2), sigma (C, M))`` of the data's ``click_uv``, if any.
    """

    arrays: tuple
    available: np.ndarray
    clicks: tuple | None


def marker_columns(ds, what: str, error, rig, model) -> list[int]:
    """Model-marker columns of a Dataset's markers, after checking its cameras and names.

    Raises ``error`` (an exception class) naming what is wrong: cameras other than the rig's
    (same names, same order), or markers the model lacks.
    """
    cams = [str(c) for c in ds[schema.CAMERA].values]
    if cams != list(rig.names):
        raise error(f"the {what}' cameras {cams} do not match the calibration's "
                    f"{list(rig.names)} (same names, same order)")
    markers = [str(m) for m in ds[schema.MARKER].values]
    unknown = [m for m in markers if m not in model.marker_names]
    if unknown:
        raise error(f"{what} name markers {unknown} that model {model.name!r} does "
                    "not have; map them with a marker map")
    return [model.marker_names.index(m) for m in markers]


def align_observations(obs, model, rig, config, *, n_frames=None) -> AlignedObservations:
    """An Observations Dataset as arrays in model-marker order.

    Parameters
    ----------
    obs : xarray.Dataset or None
        None: no observations; then ``n_frames`` frames of NaN (image mode).
    model : ArticulatedModel
    rig : CameraRig
    config : TrackerConfig
        ``marker_sigma_px`` (a point without sigma), ``click_sigma_px`` (a click without).
    n_frames : int, optional
        Frames of a sequence without observations.
    """
    M, C = model.n_marker, len(rig)
    if obs is None:
        if n_frames is None:
            raise InputError("Tracker without observations needs a sequence with frames")
        n = n_frames
        return AlignedObservations(
            (np.arange(n), np.full((n, C, M, 2), np.nan), np.full((n, C, M), np.nan),
             np.zeros((n, C, M), np.int8)), np.ones(M, bool), None)
    cols = marker_columns(obs, "observations", InputError, rig, model)
    available = np.zeros(M, bool)       # the markers the recording has at all
    available[cols] = True
    frames = np.asarray(obs[schema.FRAME].values)
    n = frames.size
    uv = np.full((n, C, M, 2), np.nan)
    sigma = np.full((n, C, M), np.nan)
    source = np.zeros((n, C, M), np.int8)
    uv[:, :, cols] = obs["uv"].transpose(schema.FRAME, schema.CAMERA, schema.MARKER,
                                         schema.UV_AXIS).values
    if "sigma" in obs:
        sigma[:, :, cols] = obs["sigma"].transpose(schema.FRAME, schema.CAMERA,
                                                   schema.MARKER).values
    if "source" in obs:
        source[:, :, cols] = obs["source"].transpose(schema.FRAME, schema.CAMERA,
                                                     schema.MARKER).values
    seen = np.isfinite(uv).all(-1)
    source[seen & (source == Source.NONE)] = Source.IMPORTED
    sigma = np.where(seen & ~np.isfinite(sigma), config.marker_sigma_px, sigma)
    clicks = None
    if "click_uv" in obs:
        cuv = np.full((C, M, 2), np.nan)
        csig = np.full((C, M), config.click_sigma_px)
        cuv[:, cols] = obs["click_uv"].transpose(schema.CAMERA, schema.MARKER,
                                                 schema.UV_AXIS).values
        if "click_sigma" in obs:
            csig[:, cols] = obs["click_sigma"].transpose(schema.CAMERA, schema.MARKER).values
        clicks = (int(obs.attrs.get("click_frame", frames[0])), cuv, csig)
    return AlignedObservations((frames, uv, sigma, source), available, clicks)


def clicks_as_arrays(clicks, frame, model, rig, click_sigma_px: float):
    """Clicks given to ``Tracker.initialize`` as ``(uv (C, M, 2), sigma (C, M), frame)``.

    Parameters
    ----------
    clicks : xarray.Dataset or (C, M, 2) array_like
        A Dataset with ``uv(camera, marker, uv_axis)`` (optional ``sigma``; or the
        observations layout with a frame axis), or an array in model marker order.
    frame : int or None
        The frame of a Dataset with a frame axis (default its first); passed through
        otherwise.
    click_sigma_px : float
        Sigma of a click without one, px.

    Returns
    -------
    uv, sigma, frame
        ``frame`` as given, or the one a Dataset's frame axis gave.
    """
    C, M = len(rig), model.n_marker
    if isinstance(clicks, xr.Dataset):
        ds = clicks
        if schema.FRAME in ds["uv"].dims:
            if frame is None:
                frame = int(ds[schema.FRAME].values[0])
            ds = ds.sel({schema.FRAME: frame})
        uv = np.full((C, M, 2), np.nan)
        sig = np.full((C, M), click_sigma_px)
        cols = marker_columns(ds, "clicks", InitializationError, rig, model)
        uv[:, cols] = ds["uv"].transpose(schema.CAMERA, schema.MARKER, schema.UV_AXIS).values
        if "sigma" in ds:
            s = ds["sigma"].transpose(schema.CAMERA, schema.MARKER).values
            sig[:, cols] = np.where(np.isfinite(s), s, click_sigma_px)
        return uv, sig, frame
    uv = np.array(clicks, dtype=float)
    if uv.shape != (C, M, 2):
        raise InitializationError(f"clicks must be (n_camera={C}, n_marker={M}, 2) in "
                                  f"model marker order; got {uv.shape}")
    return uv, np.full((C, M), click_sigma_px), frame


def first_good_frame(uv, min_markers_init: int) -> tuple[int, int, int]:
    """The earliest frame observed nearly as well as the best one.

    "Observed" counts the markers seen in two or more cameras; the frame chosen is the first
    with at least ``min(min_markers_init, 80% of the best frame's count)``, so that few
    leading frames are lost to a start on the single best frame.

    Parameters
    ----------
    uv : (F, C, M, 2) ndarray
        px, NaN = not seen.
    min_markers_init : int

    Returns
    -------
    index, count, best : int
        The frame's position, its markers seen twice, and the best frame's.
    """
    seen = np.isfinite(uv).all(-1).sum(1) >= 2          # (F, M)
    count = seen.sum(1)
    best = int(count.max()) if count.size else 0
    need = min(min_markers_init, int(np.ceil(0.8 * best)))
    if best < 3:
        raise InitializationError(
            f"no frame has three markers seen in two or more cameras (the best has {best}); "
            "pass frame= and clicks=")
    index = int(np.flatnonzero(count >= need)[0])
    return index, int(count[index]), best
