"""Where a track starts: the frame and 2D points of ``initialize()``, and the filter state of
their fit.

:func:`start_track` does :meth:`batbench.Tracker.initialize`'s work: :func:`start_points`
resolves what it was given (clicks, the observations' stored clicks, or a frame's own points)
to one frame's points, and :func:`state_from_fit` turns their pose fit (paper eq. 2-6) into
the filter's initial state (at the start, and at a restart after a divergence).
"""

from __future__ import annotations

import numpy as np

from batbench.filtering import Gaussian
from batbench.schema import Source
from batbench.tracker import validate
from batbench.tracker.observations import clicks_as_arrays, first_good_frame
from batbench.visibility import marker_visibility

__all__ = ["start_points", "start_track", "state_from_fit"]


def start_points(frame, clicks, sigma, *, observations, click_observations, model, rig,
                 click_sigma_px: float, frame_index, first_good):
    """The 2D points an initialisation fits, and their frame.

    Parameters
    ----------
    frame : int or None
        The frame asked for (a frame number).
    clicks : xarray.Dataset, (C, M, 2) array_like or None
        As :meth:`batbench.Tracker.initialize` takes them. None: the observations' stored
        clicks (``click_observations``) when they are of ``frame`` (or no frame was asked
        for), else the points of ``frame`` (default: ``first_good()``).
    sigma : (C, M) array_like, float or None
        Click standard deviations, px (default: the clicks' own, or ``click_sigma_px``).
    observations : tuple
        ``(frames (F,), uv (F, C, M, 2), sigma (F, C, M), source (F, C, M))`` in model
        marker order.
    click_observations : tuple or None
        ``(frame, uv (C, M, 2), sigma (C, M))``: the observations' stored clicks.
    model : ArticulatedModel
    rig : CameraRig
    click_sigma_px : float
    frame_index : callable
        ``frame_index(frame) -> int``: a frame number's position (raises for a frame not in
        the sequence).
    first_good : callable
        ``first_good() -> int``: the position to start at when none is asked for.

    Returns
    -------
    uv : (C, M, 2) ndarray
        px, NaN = none (a new array).
    sigma : (C, M) ndarray
        px.
    index : int
        The frame position.
    """
    C, M = len(rig), model.n_marker
    frames, obs_uv, obs_sigma, _ = observations
    if sigma is not None:
        sigma = validate.check_sigma(sigma, "initialize(sigma=...)", (C, M), allow_nan=True)
    if clicks is None:
        if click_observations is not None and (frame is None or
                                               frame == click_observations[0]):
            cf, uv, sig = click_observations
            return uv.copy(), sig.copy() if sigma is None else sigma, frame_index(cf)
        index = first_good() if frame is None else frame_index(frame)
        uv = obs_uv[index].copy()
        sig = np.where(np.isfinite(obs_sigma[index]), obs_sigma[index],
                       click_sigma_px) if sigma is None else sigma
        return uv, sig, index
    uv, sig, frame = clicks_as_arrays(clicks, frame, model, rig, click_sigma_px)
    if sigma is not None:
        sig = np.broadcast_to(np.asarray(sigma, float), (C, M)).copy()
    index = frame_index(0 if frame is None and frames[0] == 0 else
                        (frames[0] if frame is None else frame))
    return uv, sig, index


def state_from_fit(fit, model, layout, *, radial_std: float, rate_std, dt: float) -> Gaussian:
    """The filter state of a pose fit: its covariance (eq. 6), rates at their prior spread.

    Parameters
    ----------
    fit : InitialFit
        ``q (n_q,)``, ``scale`` and their covariance ``cov (n_q + 1, n_q + 1)``.
    model : ArticulatedModel
    layout : StateLayout
    radial_std : float
        The quaternion's radial standard deviation kept by the pose constraint
        (:class:`~batbench.tracker.dynamics.PoseConstraint`), so the factor exists.
    rate_std : (n_q,) ndarray
        The rates' prior standard deviations (state units per second).
    dt : float
        Frame interval, s (the acceleration's spread, second order).

    Returns
    -------
    Gaussian
        ``(n_state,)`` mean and lower Cholesky factor.
    """
    n_q, lay = model.n_q, layout
    cov = np.zeros((lay.n_state, lay.n_state))
    cov[:n_q, :n_q] = fit.cov[:n_q, :n_q]
    quat = model.quaternion_slice
    u = fit.q[quat]
    cov[quat, quat] += radial_std ** 2 * np.outer(u, u)
    cov[lay.velocity, lay.velocity] = np.diag(rate_std**2)
    if lay.order == 2:
        a_std = 10 * rate_std / np.sqrt(dt)
        cov[lay.acceleration, lay.acceleration] = np.diag(a_std**2)
    mean = np.zeros(lay.n_state)
    mean[:n_q] = fit.q
    if lay.has_scale:
        si = lay.scale_index
        mean[si] = fit.scale
        cov[:n_q, si] = cov[si, :n_q] = fit.cov[:n_q, n_q]
        cov[si, si] = fit.cov[n_q, n_q]
    return Gaussian.from_covariance(mean, cov)


def start_track(tracker, frame, clicks, sigma, q_guess):
    """Initialise ``tracker`` (:meth:`batbench.Tracker.initialize`): fit the start's points
    and make the fit its first posterior; everything tracked before is cleared.

    Clicks that leave a joint undetermined are an error naming what to click (unless
    ``config.allow_unobserved``); a start on imported points leaves such joints to the prior
    (later frames see them) and says so. A re-fit with the stored clicks (a correction at the
    initial frame) keeps the rule of the first fit. Corrections made at the initial frame
    replace its points; the points as given are kept for ``undo()``.

    Returns
    -------
    InitialFit
    """
    t = tracker

    def first_good():
        # the earliest frame observed nearly as well as the best one, said in the messages
        index, count, best = first_good_frame(t._obs[1], t.config.min_markers_init)
        t.messages.append(f"starting at frame {int(t._obs[0][index])}: {count} markers seen "
                          f"in two or more cameras (the best frame has {best})")
        return index

    uv, sig, index = start_points(
        frame, clicks, sigma, observations=t._obs, click_observations=t._click_obs,
        model=t.model, rig=t.rig, click_sigma_px=t.config.click_sigma_px,
        frame_index=t._frame_index, first_good=first_good)
    again = clicks is not None and t._init_clicks is not None and \
        clicks is t._init_clicks[1]
    clicked = t._init_clicked if again else clicks is not None or (
        t._click_obs is not None and (frame is None or frame == t._click_obs[0]))
    t._init_clicked = clicked
    if clicks is None or not again:
        t._given_clicks = (index, uv.copy(), sig.copy())   # before corrections: undo()
    t._corrections.apply(index, uv, sig)       # corrections made at the initial frame
    fit = t._fit_pose(uv, sig, q_guess=q_guess,
                      allow_unobserved=t.config.allow_unobserved or not clicked)
    for d in fit.dropped:
        t.messages.append(f"frame {int(t._obs[0][index])}: dropped the view of {d}")
    t._last_fit, t._init_clicks = fit, (index, uv, sig)
    posterior = t._state_from_fit(fit)
    # everything goes, frames before the start too (a track_before_start() filled them)
    t._clear_after(-1)
    t._index = t._init_index = index
    t._restarts, t._restart_attempts = [], []
    a = t._arrays
    a["observed_uv"][index] = uv
    a["observed_sigma"][index] = np.where(np.isfinite(uv[..., 0]), sig, np.nan)
    a["observed_source"][index] = np.where(np.isfinite(uv[..., 0]), Source.USER,
                                           Source.NONE)
    a["visible"][index] = marker_visibility(t.model, fit.q, t.rig, scale=fit.scale)
    t._write_posterior(index, posterior, uv)
    t._stage = "updated"
    return fit
