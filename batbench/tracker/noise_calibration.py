"""The data's 2D noise matched to the filter: a calibration before tracking, a level that follows.

The bundle adjustment of personalisation gives each camera's noise about the rigid animal, and
so their ratios; but each of its frames fits the pose freely, while the filter is held by its
dynamics and meets errors its pose cannot absorb (a calibration's, the skin's), correlated
across cameras. Two corrections, both on the data's own points (imported or simulated; clicks
and corrections keep their sigma):

* :func:`calibrate_noise` (:meth:`batbench.Tracker.calibrate_noise`) tracks the first frames
  and scales every data point's sigma, and the skin's 3D noise, by the square root of the mean
  NIS per measurement (:func:`nis_factor`), a few times, then resets the tracker;
* :func:`followed_noise_scale` moves a factor on those sigmas frame by frame after the NIS of
  the frame before (``TrackerConfig.noise_level_frames``), as the flight's noise changes.
"""

from __future__ import annotations

import numpy as np

from batbench.schema import Source
from batbench.tracker.calls import TrackerStateError

__all__ = ["DATA_SOURCES", "calibrate_noise", "followed_noise_scale", "nis_factor"]

#: 2D points that are data (a points file, a simulation), as opposed to a user's clicks: the
#: noise estimated from the recording applies to them
DATA_SOURCES = (Source.IMPORTED, Source.SIMULATED)


def nis_factor(nis, n_measurements) -> float | None:
    """The variance factor that makes the filter's NIS per measurement 1 on average.

    Parameters
    ----------
    nis, n_measurements : (n_frame,) array_like
        Each tracked frame's NIS and its number of scalar measurements.

    Returns
    -------
    float or None
        The mean NIS per measurement over the frames (those above its 99th percentile left
        out), clipped to 0.05..50; None with fewer than 5 frames that have one.
    """
    per = np.asarray(nis) / np.asarray(n_measurements)
    per = per[np.isfinite(per)]
    if per.size < 5:
        return None
    factor = float(np.mean(per[per <= np.percentile(per, 99)]))
    return float(np.clip(factor, 0.05, 50.0))


def calibrate_noise(tracker, n_frames: int = 80, *, iterations: int = 3) -> float:
    """Scale ``tracker``'s data noise until its NIS per measurement is 1; returns the factor.

    The first ``n_frames`` are tracked from ``initialize()`` ``iterations`` times; after each
    run the data points' sigmas (and the skin's 3D variances) are scaled by
    :func:`nis_factor`'s square root (its value) and the tracker is reset to before
    ``initialize()``. The messages of those runs are dropped; the noise reached is reported.

    Parameters
    ----------
    tracker : Tracker
        Not yet initialised (stage "new"). Its observations' ``sigma`` array and its skin
        variances are changed in place.
    n_frames : int
    iterations : int

    Returns
    -------
    float
        The overall factor applied to the sigmas.
    """
    t = tracker
    if t.stage != "new":
        raise TrackerStateError("calibrate_noise() is for a tracker not yet initialised")
    _, _, sigma_obs, source = t._obs
    data = np.isin(source, DATA_SOURCES)
    n_messages = len(t.messages)
    total = 1.0
    for _ in range(iterations):
        t.initialize()
        end = min(t._init_index + n_frames, t.n_frames)
        t.run(stop=None if end == t.n_frames else int(t._obs[0][end]), progress=False,
              before_start=False)
        a = t._arrays
        rows = slice(t._init_index + 1, end)
        factor = nis_factor(a["nis"][rows], a["n_measurements"][rows])
        t._clear_after(-1)
        t._index = t._init_index = None
        t._stage = "new"
        if factor is None:
            break
        sigma_obs[data] *= np.sqrt(factor)
        if t._skin_var is not None:
            t._skin_var = t._skin_var * factor
        t._skin_cache = None
        total *= np.sqrt(factor)
    del t.messages[n_messages:]
    cams = [np.nanmedian(sigma_obs[:, c][data[:, c]]) if data[:, c].any() else np.nan
            for c in range(len(t.rig))]
    t.messages.append("2D noise per camera matched to the filter's innovations: "
                      + ", ".join(f"{n} {s:.2f} px"
                                  for n, s in zip(t.rig.names, cams, strict=True)))
    skin = t._skin_var
    if skin is not None and np.any(skin > 0):
        t.messages.append("skin sliding (3D, shared by a marker's cameras): median "
                          f"{1e3 * np.median(np.sqrt(skin)):.2f} mm, largest "
                          f"{1e3 * np.sqrt(skin.max()):.2f} mm ("
                          f"{t.model.marker_names[int(np.argmax(skin))]})")
    return total


def followed_noise_scale(before, n_measurements, nis, frames: int) -> float:
    """The factor on the data's 2D sigmas of a frame, after the frame before.

    The noise *variance* level moves by ``exp(clip(log(NIS / n), -1, 1) / frames)`` a frame
    (a geometric average over about ``frames`` frames), kept within 1..100.

    Parameters
    ----------
    before : float
        The previous frame's factor (NaN: none yet, taken as 1).
    n_measurements : int
        The previous frame's scalar measurements.
    nis : float
        Its NIS (NaN: no update).
    frames : int
        ``TrackerConfig.noise_level_frames``.

    Returns
    -------
    float
        The factor on the sigmas (the square root of the variance level).
    """
    level = 1.0 if not np.isfinite(before) else float(before) ** 2
    if n_measurements > 0 and np.isfinite(nis) and nis > 0:
        step = np.clip(np.log(nis / n_measurements), -1.0, 1.0) / frames
        level = float(np.clip(level * np.exp(step), 1.0, 100.0))
    return float(np.sqrt(level))
