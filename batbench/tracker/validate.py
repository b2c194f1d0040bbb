"""Checks of the Tracker's public arguments, made before anything is stored or computed.

Issue 15: a ``correct()`` with marker 99 or sigma -1 used to be stored first and to break every
later ``run``/``ds``/``save``; a camera of -1 silently meant the last camera. Each public method
of :class:`~batbench.tracker.Tracker` calls one of these functions first, so that a bad argument
raises a named error and leaves the tracker as it was.

Decisions (as a user would want them):

- Cameras and markers are names or non-negative positions; negative positions (Python's "from
  the end") are refused, because a click on "camera -1" is a typo, not a wish.
- A click's standard deviation must be at least :data:`MIN_SIGMA_PX` (0.1 px) and finite: no
  human click or corner refinement is better than a tenth of a pixel, and a sigma of 0 makes
  the filter trust a wrong click absolutely (10 px off gave 5.9 degrees RMS).
- The track's own diagnostics are checked after tracking (:func:`track_warnings`): most frames
  without any measurement means the points were never where the model projects (typically the
  pixel origin, ``--origin``), and an initial fit at its size bound or far from its clicks
  (over :data:`MAX_FIT_SIGMA` sigma RMS) means the start is wrong.
"""

from __future__ import annotations

import numpy as np

from batbench.errors import InputError, TrackQualityError
from batbench.tracker.initialize import SCALE_BOUNDS

__all__ = [
    "MIN_SIGMA_PX",
    "MAX_FIT_SIGMA",
    "MAX_UNMEASURED_FRACTION",
    "check_fps",
    "camera_index",
    "marker_index",
    "check_sigma",
    "check_correction",
    "initial_fit_warnings",
    "track_warnings",
    "raise_or_record",
    "measurement_gaps",
    "record_gaps",
    "describe_gaps",
]

#: smallest standard deviation of a click or correction, px
MIN_SIGMA_PX = 0.1
#: an initial fit whose whitened click residual (RMS) is above this is wrong
MAX_FIT_SIGMA = 5.0
#: a track in which more than this fraction of the tracked frames used no measurement is wrong
MAX_UNMEASURED_FRACTION = 0.5


def check_fps(fps, what: str = "fps") -> float:
    """A frame rate as a positive finite float (frames per second).

    Raises
    ------
    InputError
        For 0, negative, NaN, infinite, non-numeric values.
    """
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number of frames per second; got {fps!r}") \
            from None
    if isinstance(fps, bool) or not (np.isfinite(value) and value > 0):
        raise InputError(f"{what} must be a positive finite number of frames per second "
                         f"(e.g. 1000); got {fps!r}")
    return value


def _index(value, names, kind: str) -> int:
    names = [str(n) for n in names]
    if isinstance(value, bool):
        raise InputError(f"{kind} must be a name or a position; got {value!r}")
    if isinstance(value, int | np.integer):
        if not 0 <= int(value) < len(names):
            raise InputError(f"{kind} {int(value)} does not exist: positions are 0 to "
                             f"{len(names) - 1} ({', '.join(names)})")
        return int(value)
    if isinstance(value, str):
        if value not in names:
            raise InputError(f"unknown {kind} {value!r}; {kind}s are {', '.join(names)}")
        return names.index(value)
    raise InputError(f"{kind} must be a name or a position; got {type(value).__name__} "
                     f"{value!r}")


def camera_index(camera, names) -> int:
    """Position of a camera given by name or position (``0 <= position < n``)."""
    return _index(camera, names, "camera")


def marker_index(marker, names) -> int:
    """Position of a marker given by name or position (``0 <= position < n``)."""
    return _index(marker, names, "marker")


def check_sigma(sigma, what: str = "sigma", shape=None, *, allow_nan: bool = False) -> np.ndarray:
    """Standard deviations in px, each finite and at least :data:`MIN_SIGMA_PX`.

    Parameters
    ----------
    sigma : float or array_like
    what : str
        For the message.
    shape : tuple of int, optional
        Shape to broadcast to (raises if it cannot).
    allow_nan : bool
        Accept NaN entries in an array (markers without a click); a scalar is never NaN.

    Returns
    -------
    ndarray
        A copy, float, of ``shape`` when given.
    """
    try:
        s = np.array(sigma, dtype=float)
        if shape is not None:
            s = np.broadcast_to(s, shape).copy()
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number of pixels or an array of shape {shape}; "
                         f"got {sigma!r}") from None
    ok = np.isfinite(s) & (s >= MIN_SIGMA_PX)
    if allow_nan and np.ndim(sigma) > 0:
        ok |= np.isnan(s)
    if not np.all(ok):
        bad = s[~ok].ravel()[:3]
        raise InputError(f"{what} must be finite standard deviations of at least "
                         f"{MIN_SIGMA_PX} px; got {bad.tolist()}")
    return s


def check_correction(rig, marker_names, camera, marker, uv, sigma, *, default_sigma):
    """Validated ``(camera, marker, uv, sigma)`` of a correction, before it is stored.

    Parameters
    ----------
    rig : CameraRig
    marker_names : sequence of str
    camera : str or int
    marker : str or int
    uv : (2,) array_like
        OpenCV pixels; must lie inside the camera's image.
    sigma : float or None
        Pixels; None takes ``default_sigma``.

    Returns
    -------
    (int, int, (2,) ndarray, float)
    """
    c = camera_index(camera, rig.names)
    m = marker_index(marker, marker_names)
    try:
        uv = np.asarray(uv, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"correction of {marker_names[m]!r}: uv must be two numbers (u, v) "
                         f"in pixels; got {uv!r}") from None
    cam = rig[c]
    if uv.shape != (2,) or not np.isfinite(uv).all() or not cam.in_image(uv[None])[0]:
        raise InputError(f"correction of {marker_names[m]!r} in camera {cam.name!r}: "
                         f"{uv.tolist()} is not a point inside the {cam.size[0]}x{cam.size[1]} "
                         "image")
    s = float(check_sigma(default_sigma if sigma is None else sigma, "correction sigma"))
    return c, m, uv, s


def initial_fit_warnings(fit) -> list[str]:
    """What is wrong with an initial fit (empty when nothing): at a scale bound, or residuals
    over :data:`MAX_FIT_SIGMA` sigma."""
    out = []
    lo, hi = SCALE_BOUNDS
    if np.isclose(fit.scale, lo, rtol=0, atol=1e-3) or np.isclose(fit.scale, hi, rtol=0,
                                                                     atol=1e-3):
        out.append(f"the initial fit's size factor {fit.scale:.3f} is at its bound [{lo}, "
                   f"{hi}]: the animal is much smaller or larger than the model (or the "
                   "calibration's units are not metres)")
    if not fit.rms_whitened <= MAX_FIT_SIGMA:
        out.append(f"the initial fit misses its clicks by {fit.rms_whitened:.1f} sigma (RMS; "
                   f"over {MAX_FIT_SIGMA:g}): check the marker map, the pixel origin "
                   "(--origin) and the calibration")
    return out


def track_warnings(ds, data_points=None) -> list[str]:
    """What a track's own diagnostics say is wrong (empty when nothing).

    Parameters
    ----------
    ds : xarray.Dataset
        A track (``q``, ``n_measurements``, ``attrs["initial_frame"]`` optional).
    data_points : (n_frame,) array_like of int, optional
        The 2D points the data had in each frame (``Tracker.data_points``). Frames without
        any (the animal out of view) are predicted by the motion model and say nothing about
        a disagreement of points and calibration, so they are not counted; without it every
        tracked frame is.
    """
    out = []
    tracked = np.asarray(ds["q"].notnull().all("dof").values)
    if data_points is not None:
        tracked = tracked & (np.asarray(data_points) > 0)
    n_meas = np.asarray(ds["n_measurements"].values)
    first = np.flatnonzero(tracked)
    if first.size > 1:
        after = tracked.copy()
        after[first[0]] = False            # the initial frame is a fit, not an update
        n = int(after.sum())
        none = int((after & (n_meas == 0)).sum())
        if none > MAX_UNMEASURED_FRACTION * n:
            what = "tracked frames with points" if data_points is not None else "tracked frames"
            out.append(f"{none} of {n} {what} used no measurement at all (every point "
                       "was far from the prediction or outside the image): the points and the "
                       "calibration disagree; check the pixel origin (--origin) and the "
                       "calibration")
    return out


def raise_or_record(ds, warnings, *, force: bool) -> None:
    """Raise :class:`TrackQualityError` for ``warnings``, or (``force``) record them in
    ``ds.attrs["warnings"]`` (one per line) and return."""
    if not warnings:
        return
    if not force:
        raise TrackQualityError("; ".join(warnings) + ". Pass --force (force=True) to go on "
                                "anyway; the warning is then recorded in the track")
    old = ds.attrs.get("warnings", "")
    ds.attrs["warnings"] = "\n".join([w for w in [old] if w] + list(warnings))


def measurement_gaps(ds) -> list[tuple[int, int]]:
    """Runs of tracked frames that used no measurement at all, as ``(first, last)`` frame
    numbers (inclusive); the initial frame (a fit, not an update) is never part of one.

    Through a gap the pose is predicted by the motion model only; its standard deviations say
    how little that is worth (:func:`batbench.tracker.dynamics.forget_rates`).
    """
    tracked = np.asarray(ds["q"].notnull().all("dof").values)
    none = tracked & (np.asarray(ds["n_measurements"].values) == 0)
    first = np.flatnonzero(tracked)
    if first.size:
        none[first[0]] = False
    frames = np.asarray(ds["frame"].values)
    out, start = [], None
    for k, flag in enumerate(np.append(none, False)):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            out.append((int(frames[start]), int(frames[k - 1])))
            start = None
    return out


def record_gaps(ds) -> list[tuple[int, int]]:
    """Write :func:`measurement_gaps` into ``ds.attrs``: ``gaps`` ("100-129 200-204", "" for
    none) and ``n_gap_frames``; returns the gaps."""
    gaps = measurement_gaps(ds)
    ds.attrs["gaps"] = " ".join(f"{a}-{b}" for a, b in gaps)
    ds.attrs["n_gap_frames"] = int(sum(b - a + 1 for a, b in gaps))
    return gaps


def describe_gaps(gaps) -> str:
    """One line for a summary: "2 gaps without measurements (35 frames: 100-129, 200-204)"."""
    if not gaps:
        return "no gaps without measurements"
    n = sum(b - a + 1 for a, b in gaps)
    listed = ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in gaps[:5])
    more = f" and {len(gaps) - 5} more" if len(gaps) > 5 else ""
    return (f"{len(gaps)} gap{'s' if len(gaps) > 1 else ''} without measurements ({n} frame"
            f"{'s' if n > 1 else ''}: {listed}{more}; predicted by the motion model only)")
