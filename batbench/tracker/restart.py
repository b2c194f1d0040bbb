"""Divergence and the re-initialisation policy: when a lost filter restarts from a frame's
own points.

:func:`divergence` flags a frame where the filter has lost the animal. After
``TrackerConfig.restart_after`` frames in a row whose points the gate mostly rejected
(:func:`lost_frames`), or :data:`LONG_DIVERGED_RUN` diverged in a row, the tracker re-fits the
pose to the last frame's own 2D points (from their triangulation, not from the diverged
estimate) and restarts the filter there with the fit's covariance; the smoother treats the
frames before and after as separate pieces. :func:`restart_due` says when to try,
:func:`restart_fit` whether the frame's fit is worth a restart, :func:`restart_at` does it.
"""

from __future__ import annotations

import numpy as np

from batbench.tracker.initialize import InitializationError
from batbench.tracker.measurement import chi2_quantile

__all__ = ["LONG_DIVERGED_RUN", "divergence", "lost_frames", "restart_at", "restart_due",
           "restart_fit"]


def divergence(nis: float, n_measurements: int, n_rejected: int,
               probability: float) -> str | None:
    """Why an updated frame counts as diverged, or None when it does not.

    Parameters
    ----------
    nis : float
        The update's normalised innovation squared.
    n_measurements : int
        Scalar measurements the update used (two per point).
    n_rejected : int
        Points the outlier gate rejected.
    probability : float
        ``TrackerConfig.divergence_probability``: the NIS's chi-square quantile above which
        the innovation fails.

    Returns
    -------
    str or None
        The reason, for the tracker's messages.
    """
    n, rejected = n_measurements, n_rejected
    if n and nis > chi2_quantile(probability, n):
        return f"innovation failed the gate (NIS {nis:.0f} for {n} measurements)"
    if rejected >= 4 and 2 * rejected > rejected + n // 2:
        # most points far from the prediction: the filter has lost the animal, even though
        # the few points it kept agree with it
        return f"the outlier gate rejected {rejected} of {rejected + n // 2} points"
    return None


#: diverged frames in a row that call for a restart whatever the gate rejected
LONG_DIVERGED_RUN = 20


def lost_frames(diverged, n_rejected, n_measurements) -> np.ndarray:
    """Diverged frames whose points the outlier gate mostly rejected (three quarters or more).

    Parameters
    ----------
    diverged, n_rejected, n_measurements : (n_frame,) array_like
        The track's arrays of those names (``n_measurements``: two per point kept).

    Returns
    -------
    (n_frame,) ndarray of bool

    Notes
    -----
    A filter that has lost the animal predicts it elsewhere and its gate throws out nearly
    every point (after a 30-frame blackout, 79-100% of them; after a 4.5 cm jump, all).
    A real animal that the rigid model misfits for a few frames fails the innovation test
    with most points kept (on the four Brown flights through the lab-like rig, at most 64%
    rejected), and the filter comes back by itself.
    """
    rejected = np.asarray(n_rejected)
    kept = np.asarray(n_measurements) // 2
    return np.asarray(diverged, bool) & (rejected > 0) & (4 * rejected >= 3 * (rejected + kept))


def restart_due(diverged, n_rejected, n_measurements, i: int, *, init_index: int,
                restart_after: int, tried) -> bool:
    """Whether to try a restart at frame position ``i``, just updated.

    Parameters
    ----------
    diverged, n_rejected, n_measurements : (n_frame,) array_like
        The track's arrays of those names; only the frames up to ``i`` are read, and of
        those only the last :data:`LONG_DIVERGED_RUN` at most.
    i : int
        The frame position just updated.
    init_index : int
        The initial frame's position.
    restart_after : int
        Lost frames in a row (:func:`lost_frames`) that call for a restart (0: never).
    tried : iterable of int
        Frame positions already restarted, or tried and refused: one try per run of
        diverged frames.

    Returns
    -------
    bool
        True when the last ``restart_after`` frames up to ``i`` were all lost, or the last
        :data:`LONG_DIVERGED_RUN` (at least ``restart_after``) all diverged, all after the
        initial frame, and no restart was tried within the last ``restart_after``.

    Notes
    -----
    Restarting on any ``restart_after`` diverged frames (3) made every lab-like Brown
    flight's 95th percentiles worse (the hidden points' against the lab by 0.01-0.3 mm, the
    fully hidden ones' by 1.1-2.6 mm): their runs of 9-17 diverged frames end by themselves,
    and a restart re-fits one frame and keeps nothing of what it does not show.
    """
    k = restart_after
    if not k or any(r > i - k for r in tried):
        return False
    recent = slice(i - k + 1, i + 1)
    if i - k >= init_index and lost_frames(diverged[recent], n_rejected[recent],
                                           n_measurements[recent]).all():
        return True
    n = max(k, LONG_DIVERGED_RUN)
    return i - n >= init_index and bool(np.all(diverged[i - n + 1:i + 1]))


def restart_fit(fit_pose, uv, sigma, reprojection_error):
    """The frame's own fit if it explains the frame far better than the filter, else None.

    Parameters
    ----------
    fit_pose : callable
        ``fit_pose(uv, sigma) -> InitialFit`` (eq. 2-6, markers the recording lacks left to
        the prior); may raise :class:`InitializationError` (too few markers).
    uv : (C, M, 2) ndarray
        The frame's 2D points (corrections applied), px; NaN = none.
    sigma : (C, M) ndarray
        Their standard deviations, px.
    reprojection_error : (C, M) ndarray
        The filter's reprojection errors at the frame, px (NaN: not measured).

    Returns
    -------
    InitialFit or None
        The fit when its whitened RMS residual is under half the filter's on the points the
        filter used; None when the frame cannot be fitted, or when the filter has not lost
        the animal (the noise is off), which then keeps its memory.
    """
    try:
        fit = fit_pose(uv, sigma)
    except InitializationError:
        return None
    used = np.isfinite(uv).all(-1) & np.isfinite(reprojection_error)
    if not used.any():
        return None
    filtered_rms = np.sqrt(np.mean((reprojection_error[used] / sigma[used]) ** 2) / 2)
    if not fit.rms_whitened < 0.5 * filtered_rms:
        return None
    return fit


def restart_at(tracker, i: int) -> bool:
    """Re-initialise ``tracker`` at frame position ``i`` (just updated) from its observations.

    The frame's own points (its corrections applied) are fitted; when :func:`restart_fit`
    takes the fit, its filter state replaces the frame's posterior, the frame is recorded as
    restarted (``restarted``, and a message) and tracking goes on from it.

    Returns
    -------
    bool
        False when the fit was refused: the filter goes on as it was.
    """
    t = tracker
    _, obs_uv, obs_sigma, _ = t._obs
    uv = obs_uv[i].copy()
    sig = np.where(np.isfinite(obs_sigma[i]), obs_sigma[i], t.config.marker_sigma_px)
    t._corrections.apply(i, uv, sig)
    fit = restart_fit(lambda uv, sig: t._fit_pose(uv, sig, allow_unobserved=True),
                      uv, sig, t._arrays["reprojection_error"][i])
    if fit is None:
        return False
    post = t._state_from_fit(fit)
    t._restarts.append(i)
    t._arrays["restarted"][i] = 1
    t._write_posterior(i, post, uv)
    t.messages.append(f"frame {int(t._obs[0][i])}: re-initialised from its observations "
                      f"after {t.config.restart_after} diverged frames")
    return True
