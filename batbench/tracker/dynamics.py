"""State layout, the transition of eq. 7, process noise and the quaternion constraint.

The filter state is ``[q, (scale), dq/dt, (d2q/dt2)]``: the pose, optionally the animal's size
factor held as a near-constant state (paper §3.3.1: ``q_{n+1} = q_n + n`` with a small variance
``n``), then the pose's rate of change (and its acceleration for the constant-acceleration
model). What the cameras see (pose and size) comes first: the measurement reads only the first
``n_measured`` entries, so the filter evaluates it on ``2 n_measured + 1`` sigma points instead
of ``2 n_state + 1`` (:func:`batbench.filtering.update`, ``n_measured_states``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import expm

from batbench.errors import FactorizationError, InputError
from batbench.filtering import Gaussian, LinearTransition

__all__ = ["StateLayout", "transition_matrix", "chol_process_noise", "PoseConstraint",
           "estimate_process_noise", "estimate_noise_correlation", "estimate_pose_prior",
           "reversion_frequency", "FilterDynamics", "filter_dynamics"]


@dataclass(frozen=True)
class StateLayout:
    """Where each part of the filter state lives.

    Attributes
    ----------
    n_q : int
        Length of the pose vector.
    order : int
        1 for constant velocity (q, v), 2 for constant acceleration (q, v, a).
    has_scale : bool
    """

    n_q: int
    order: int = 1
    has_scale: bool = True

    @property
    def n_state(self) -> int:
        return self.n_q * (self.order + 1) + int(self.has_scale)

    @property
    def n_measured(self) -> int:
        """Leading entries the cameras see: the pose and the size factor."""
        return self.n_q + int(self.has_scale)

    @property
    def q(self) -> slice:
        return slice(0, self.n_q)

    @property
    def velocity(self) -> slice:
        return slice(self.n_measured, self.n_measured + self.n_q)

    @property
    def acceleration(self) -> slice | None:
        start = self.n_measured + self.n_q
        return slice(start, start + self.n_q) if self.order == 2 else None

    @property
    def quaternion(self) -> slice:
        return slice(3, 7)

    @property
    def scale_index(self) -> int | None:
        return self.n_q if self.has_scale else None

    def names(self, dof_names) -> list[str]:
        """State entry names: dofs, ``scale``, ``d_<dof>`` rates, ``dd_<dof>`` accelerations."""
        names = list(dof_names) + (["scale"] if self.has_scale else [])
        names += [f"d_{n}" for n in dof_names]
        if self.order == 2:
            names += [f"dd_{n}" for n in dof_names]
        return names

    def scale_of(self, x):
        """Size factor of states ``(..., n_state)``, or None when not estimated."""
        return x[..., self.scale_index] if self.has_scale else None


def reversion_frequency(sigma_accel, stationary_std):
    """Natural frequency (rad/s) of a critically damped joint with the given stationary spread.

    The mean-reverting model of a joint angle ``q`` about its typical value ``m`` is the
    critically damped oscillator driven by white-noise acceleration of density ``s**2``::

        d2q/dt2 = -w**2 (q - m) - 2 w dq/dt + s * white noise

    Its stationary variance is ``s**2 / (4 w**3)``; this solves that for ``w``. As ``w -> 0`` it
    becomes the constant-velocity model of eq. 7, whose variance grows without bound.

    Parameters
    ----------
    sigma_accel : array_like
        ``s``, acceleration-noise density (rad s^-1.5), as in :class:`ProcessNoise`.
    stationary_std : array_like
        Spread of the joint about its typical value (rad).
    """
    s, sd = np.asarray(sigma_accel, float), np.asarray(stationary_std, float)
    return np.cbrt(s**2 / (4.0 * sd**2))


def _check_reversion(layout, reversion):
    if reversion is None:
        return None
    w = np.asarray(reversion, float)
    if w.shape != (layout.n_q,) or not np.all(np.isfinite(w) & (w >= 0)):
        raise InputError(f"reversion must hold one finite frequency >= 0 (rad/s) per pose entry, "
                         f"shape ({layout.n_q},); got shape {w.shape}")
    if layout.order != 1 and np.any(w > 0):
        raise InputError("mean reversion is defined for the constant-velocity model only; use "
                         "dynamics='constant_velocity' or TrackerConfig(revert_to_prior=False)")
    return w if np.any(w > 0) else None


def _check_correlation(layout, correlation):
    if correlation is None:
        return None
    C = np.asarray(correlation, float)
    if C.shape != (layout.n_q, layout.n_q) or not np.allclose(C, C.T) or not np.allclose(
            np.diag(C), 1.0):
        raise InputError(f"the acceleration-noise correlation must be a symmetric "
                         f"({layout.n_q}, {layout.n_q}) matrix with a unit diagonal; got shape "
                         f"{C.shape}")
    try:
        np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        raise InputError("the acceleration-noise correlation is not positive definite; shrink "
                         "it towards the identity (estimate_noise_correlation's shrinkage)"
                         ) from None
    return None if np.array_equal(C, np.eye(layout.n_q)) else C


def _discretize(layout, dt, sigma, scale_sigma, reversion, correlation):
    """Exact ``F`` and ``Q`` of the continuous model, by Van Loan's matrix exponential.

    The model is ``dx/dt = A x + white noise`` of density ``D``: each pose entry integrates its
    rate (and the rate its acceleration), mean-reverting entries are pulled back by
    ``-w^2 q - 2 w dq/dt``, and the noise drives the highest derivative with density
    ``diag(s) C diag(s)`` (``C`` the correlation) and the size factor as a random walk.
    """
    n, N = layout.n_q, layout.n_state
    idx = np.arange(n)
    q, v = idx, layout.velocity.start + idx
    A = np.zeros((N, N))
    A[q, v] = 1.0
    top = v
    if layout.order == 2:
        acc = layout.acceleration.start + idx
        A[v, acc] = 1.0
        top = acc
    if reversion is not None:
        A[v, q] = -reversion**2
        A[v, v] = -2.0 * reversion
    s = np.asarray(sigma, float)
    density = np.outer(s, s) * (np.eye(n) if correlation is None else correlation)
    D = np.zeros((N, N))
    D[np.ix_(top, top)] = density
    if layout.has_scale:
        D[layout.scale_index, layout.scale_index] = scale_sigma**2
    M = np.zeros((2 * N, 2 * N))
    M[:N, :N] = -A
    M[:N, N:] = D
    M[N:, N:] = A.T
    E = expm(M * dt)
    F = E[N:, N:].T
    Q = F @ E[:N, N:]
    return F, 0.5 * (Q + Q.T)


def transition_matrix(layout: StateLayout, dt: float, reversion=None) -> np.ndarray:
    """Linear transition ``F (n_state, n_state)`` of the constant-velocity/acceleration model.

    With ``reversion (n_q,)`` (rad/s, 0 = none) the entries with a positive frequency follow the
    critically damped mean-reverting model of :func:`reversion_frequency` instead (exact
    discretisation); the pull towards the typical value ``m`` is the offset ``(I - F) m`` of the
    affine transition.
    """
    w = _check_reversion(layout, reversion)
    if w is not None:
        return _discretize(layout, dt, np.zeros(layout.n_q), 0.0, w, None)[0]
    n = layout.n_q
    q, v, a = layout.q, layout.velocity, layout.acceleration
    F = np.eye(layout.n_state)
    F[q, v] = dt * np.eye(n)
    if layout.order == 2:
        F[q, a] = 0.5 * dt**2 * np.eye(n)
        F[v, a] = dt * np.eye(n)
    return F


def chol_process_noise(layout: StateLayout, dt: float, sigma_per_dof, scale_sigma=0.0, *,
                       reversion=None, correlation=None):
    """Lower factor of the process noise of continuous white noise on the highest derivative.

    For constant velocity and one DOF with density ``s**2`` the covariance of (q, v) over ``dt``
    is ``s**2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]``; its Cholesky factor is written in closed form.
    The constant-acceleration model uses the 3x3 analogue (factored numerically: it is tiny).
    With mean reversion or correlated noise the covariance is the exact discretisation of the
    continuous model (Van Loan), factored by Cholesky.

    Parameters
    ----------
    layout : StateLayout
    dt : float
        Time step, seconds.
    sigma_per_dof : (n_q,) array_like
        Square root of the acceleration (or jerk) density of each pose entry.
    scale_sigma : float
        Random-walk density of the size factor, per sqrt(second).
    reversion : (n_q,) array_like, optional
        Natural frequencies (rad/s) of mean-reverting entries, 0 for none (see
        :func:`transition_matrix`).
    correlation : (n_q, n_q) array_like, optional
        Correlation of the pose entries' acceleration noise (the off-diagonal part of the
        paper's covariance M_a); default independent.

    Returns
    -------
    (n_state, n_state) ndarray
    """
    s = np.asarray(sigma_per_dof, dtype=float)
    w = _check_reversion(layout, reversion)
    C = _check_correlation(layout, correlation)
    if w is not None or C is not None:
        Q = _discretize(layout, dt, s, scale_sigma, w, C)[1]
        try:
            return np.linalg.cholesky(Q)
        except np.linalg.LinAlgError:
            raise FactorizationError(
                f"the process noise over one frame ({dt:g} s) is not positive definite: the "
                "frame rate is far too low for the motion model (bat flights are filmed at "
                "hundreds of frames per second); check the frame rate (--fps)",
                "process noise", np.linalg.cond(Q)) from None
    L = np.zeros((layout.n_state, layout.n_state))
    idx = np.arange(layout.n_q)
    q, v = idx, layout.velocity.start + idx  # rows (and columns) of pose and rate entries
    if layout.order == 1:
        L[q, q] = s * np.sqrt(dt**3 / 3)
        L[v, q] = s * np.sqrt(3.0) / 2 * np.sqrt(dt)
        L[v, v] = s * np.sqrt(dt / 4)
    else:
        block = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                          [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                          [dt**3 / 6, dt**2 / 2, dt]])
        c = np.linalg.cholesky(block)
        entries = (q, v, layout.acceleration.start + idx)
        for i in range(3):
            for j in range(i + 1):
                L[entries[i], entries[j]] = s * c[i, j]
    if layout.has_scale:
        L[layout.scale_index, layout.scale_index] = scale_sigma * np.sqrt(dt)
    return L


@dataclass(frozen=True)
class PoseConstraint:
    """Project a state onto the unit-quaternion constraint (mean and covariance) and, with
    ``lower``/``upper``, its mean onto the joint limits.

    The mean's quaternion is divided by its norm and its rate's radial part is removed. The
    covariance is mapped by the Jacobian of that projection, ``J = (I - u u^T) / |q|`` on the
    quaternion block (and ``I - u u^T`` on its rate), which makes it singular along ``u``; a small
    radial standard deviation ``radial_std`` is kept so the factor stays positive definite (the
    filter's factors must be, and FK ignores the quaternion's norm anyway). The new factor comes
    from a QR decomposition of the mapped factor, never from forming the covariance.

    With ``lower``/``upper`` (``(n_q,)``, radians for joints) the mean's pose is also clipped
    to the joint limits. This keeps a weakly observed joint from sliding into a mirror
    solution the limits exclude (e.g. hip rotation plus 180 degrees with a negative knee
    flexion, which puts the ankle in the same place); the tracker counts such frames.
    """

    layout: StateLayout
    radial_std: float = 1e-4
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None

    def clip_count(self, g: Gaussian) -> int:
        """How many pose entries of ``g``'s mean lie outside the joint limits."""
        if self.lower is None:
            return 0
        q = g.mean[self.layout.q]
        return int(np.sum((q < self.lower) | (q > self.upper)))

    def __call__(self, g: Gaussian) -> Gaussian:
        qs = self.layout.quaternion
        rate = self.layout.velocity.start
        mean = np.array(g.mean, dtype=float)
        quat = mean[qs]
        norm = np.linalg.norm(quat)
        u = quat / norm
        mean[qs] = u
        vs = slice(qs.start + rate, qs.stop + rate)
        mean[vs] -= u * (u @ mean[vs])
        if self.lower is not None:
            # joint limits: estimate projection of the mean onto the box (Simon & Chia 2002,
            # with the identity weight); the covariance is left as it is
            mean[self.layout.q] = np.clip(mean[self.layout.q], self.lower, self.upper)
        P_perp = np.eye(4) - np.outer(u, u)
        S = np.array(g.chol_cov, dtype=float)
        S[qs] = P_perp @ S[qs] / norm
        S[vs] = P_perp @ S[vs]
        extra = np.zeros((g.n_state, 2))
        extra[qs, 0] = self.radial_std * u
        extra[vs, 1] = self.radial_std * u
        r = np.linalg.qr(np.concatenate([S, extra], axis=1).T, mode="r")
        L = r.T
        signs = np.where(np.diag(L) < 0, -1.0, 1.0)
        return Gaussian(mean, L * signs)


def estimate_process_noise(q_tracks, fps, dof_names, *, groups=True):
    """Estimate the acceleration-noise density of each DOF (or group) from tracked flights.

    Under the continuous white-noise-acceleration model the second difference of a pose entry,
    ``q[k+1] - 2 q[k] + q[k-1]``, has variance ``(2/3) s**2 dt**3``; this inverts that relation
    (the paper estimated M_a from 135 tracked flights).

    Parameters
    ----------
    q_tracks : sequence of (n_frame, n_q) array_like
        Tracked (or simulated) poses; NaN frames are skipped.
    fps : float
        Frame rate, frames per second.
    dof_names : sequence of str
    groups : bool
        Return one value per process-noise group (the RMS of its DOFs) instead of per DOF.

    Returns
    -------
    dict
        ``{dof_or_group: s}`` in the units of :class:`ProcessNoise`.
    """
    from batbench.tracker.config import dof_group

    dt = 1.0 / fps
    second = [np.diff(np.asarray(q, float), n=2, axis=0) for q in q_tracks]
    d2 = np.concatenate(second, axis=0)
    var = np.nanmean(d2**2, axis=0)
    s = np.sqrt(var * 3.0 / (2.0 * dt**3))
    if not groups:
        return dict(zip(dof_names, s, strict=True))
    out: dict[str, list] = {}
    for name, value in zip(dof_names, s, strict=True):
        out.setdefault(dof_group(name), []).append(value)
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in out.items()}


def limb_of(name: str) -> str | None:
    """``"wing"`` or ``"leg"`` for a joint of bat52's groups, None for the body."""
    from batbench.tracker.config import dof_group

    group = dof_group(name)
    if group in ("shoulder", "elbow", "wrist", "thumb", "digits"):
        return "wing"
    return "leg" if group == "legs" else None


def estimate_noise_correlation(q_tracks, dof_names, *, shrinkage=0.3, limb=limb_of):
    """Estimate the correlation of the acceleration noise within each limb from tracked flights.

    The off-diagonal part of the paper's M_a: the correlation of the second differences of the
    joint angles of one limb, left and right pooled (a left wing and a right wing are two samples
    of one wing), shrunk towards independence, ``(1 - shrinkage) R + shrinkage I``. Only joints
    of the same limb are paired: joint angles are relative to the body, so their coordination
    does not depend on the heading, while the body's own entries (world position, quaternion)
    and the timing between wings and legs vary between flights.

    Parameters
    ----------
    q_tracks : sequence of (n_frame, n_q) array_like
        Tracked (or simulated) poses; frames with NaN are skipped.
    dof_names : sequence of str
        Side joints are named ``left_*`` / ``right_*``.
    shrinkage : float
        Weight of the identity, in (0, 1]; 1 gives independent noise.
    limb : callable
        Limb of a side-free joint name, or None to leave it uncorrelated.

    Returns
    -------
    tuple of (str, str, float)
        Side-free pairs for :class:`ProcessNoise` ``correlation``; pairs of a joint that does not
        move are left out.
    """
    if not 0 < shrinkage <= 1:
        raise InputError(f"shrinkage must lie in (0, 1]; got {shrinkage}")
    d2 = np.concatenate([np.diff(np.asarray(q, float), n=2, axis=0) for q in q_tracks])
    d2 = d2[np.isfinite(d2).all(axis=1)]
    names = list(dof_names)
    limbs: dict[str, list[str]] = {}
    for n in names:
        if n.startswith("left_") and f"right_{n[5:]}" in names and limb(n[5:]):
            limbs.setdefault(limb(n[5:]), []).append(n[5:])
    pairs = []
    for joints in limbs.values():
        samples = np.concatenate([d2[:, [names.index(f"{side}_{j}") for j in joints]]
                                  for side in ("left", "right")])
        moving = samples.std(axis=0) > 0
        R = np.corrcoef(samples[:, moving].T)
        kept = [j for j, m in zip(joints, moving, strict=True) if m]
        for a in range(len(kept)):
            for b in range(a + 1, len(kept)):
                pairs.append((kept[a], kept[b], float((1 - shrinkage) * R[a, b])))
    return tuple(pairs)


def estimate_pose_prior(q_tracks, dof_names, fps, *, margin=1.0, floor_deg=0.0,
                        rate_floor_deg_per_s=0.0):
    """Estimate the typical posture (mean and spread of each joint angle and of its rate).

    Parameters
    ----------
    q_tracks : sequence of (n_frame, n_q) array_like
        Tracked (or simulated) poses, radians for joints; NaN frames are skipped.
    dof_names : sequence of str
        Names of the pose entries; the first 7 (body position and quaternion) get no prior.
    fps : float
        Frame rate of the tracks, frames per second (rates are first differences times it).
    margin : float
        Factor on both spreads (the prior should be wider than the flights it came from).
    floor_deg, rate_floor_deg_per_s : float
        Least spreads, degrees and degrees per second (for joints the flights barely move).

    Returns
    -------
    dict
        ``{joint: (mean_deg, std_deg, rate_std_deg_per_s)}``, ready for :class:`PosePrior`.
    """
    tracks = [np.asarray(t, float)[:, 7:] for t in q_tracks]
    q = np.concatenate(tracks, axis=0)
    rate = np.concatenate([np.diff(t, axis=0) * fps for t in tracks], axis=0)
    mean = np.degrees(np.nanmean(q, axis=0))
    std = np.maximum(margin * np.degrees(np.nanstd(q, axis=0)), floor_deg)
    rate_std = np.maximum(margin * np.degrees(np.sqrt(np.nanmean(rate**2, axis=0))),
                          rate_floor_deg_per_s)
    return {n: (float(m), float(s), float(r))
            for n, m, s, r in zip(dof_names[7:], mean, std, rate_std, strict=True)}


def forget_rates(gaussian: Gaussian, layout: StateLayout, rate_std) -> Gaussian:
    """The state after a frame without any measurement: rates no better known than in flight.

    Constant-velocity extrapolation of a flapping wing is right for a few frames only: the
    wing reverses every half wingbeat. Through a blackout of all markers the propagated
    covariance therefore grew far too slowly (issue 15: truth within 2 sigma for 88%, then
    43% of a 30-frame blackout). After a frame with no measurement, each rate's variance is
    raised to at least ``rate_std**2``, its spread in flight (the pose prior's rate spread, the
    one the filter starts from); the pose then spreads at that rate, and the mean-reverting
    joints level off at the pose prior's spread. Correlations are kept (a diagonal is added).
    Frames with measurements never pass through here, so their numbers are unchanged.

    Parameters
    ----------
    gaussian : Gaussian
        State ``(n_state,)`` after a frame without measurements.
    layout : StateLayout
    rate_std : (n_q,) array_like
        Spread of the rates in flight (units of the pose entries per second).

    Returns
    -------
    Gaussian
        The same object when every rate is already that uncertain.
    """
    rate_var = np.asarray(rate_std, dtype=float) ** 2
    v = layout.velocity
    var = np.sum(gaussian.chol_cov[v] ** 2, axis=1)
    add = np.maximum(rate_var - var, 0.0)
    if not np.any(add > 0):
        return gaussian
    cov = gaussian.chol_cov @ gaussian.chol_cov.T
    idx = np.arange(v.start, v.stop)
    cov[idx, idx] += add
    return Gaussian.from_covariance(gaussian.mean, cov)


class FilterDynamics(NamedTuple):
    """The motion model of a tracker (:func:`filter_dynamics`).

    Attributes
    ----------
    transition : LinearTransition
        ``x_{k+1} = F x_k (+ offset)`` for one frame (eq. 7; the offset is the reversion
        towards the typical posture, None without it).
    chol_process_noise : (n_state, n_state) ndarray
        Lower Cholesky factor of the process noise of one frame step.
    joint_prior : tuple of ndarray
        ``(mean (n_joint,), std (n_joint,))`` rad: the pose prior of the joints (the neutral
        pose and ``joint_prior_std`` where the prior is silent), for the initial fit.
    initial_rate_std : (n_q,) ndarray
        Standard deviation of the rates at the start (per second).
    """

    transition: LinearTransition
    chol_process_noise: np.ndarray
    joint_prior: tuple
    initial_rate_std: np.ndarray


def filter_dynamics(model, layout: StateLayout, config, dt: float) -> FilterDynamics:
    """Transition (eq. 7, mean-reverting where the pose prior says) and process noise.

    Parameters
    ----------
    model : ArticulatedModel
    layout : StateLayout
    config : TrackerConfig
        With ``pose_prior`` and ``process_noise`` set (``Tracker`` fills the model's).
    dt : float
        Seconds per frame.
    """
    lay, names = layout, model.dof_names
    sig = np.array([config.process_noise.for_dof(n) for n in names])
    mean, std, rate_std = np.zeros(lay.n_q), np.full(lay.n_q, np.nan), np.full(lay.n_q, np.nan)
    pos, quat, joints = model.position_slice, model.quaternion_slice, model.joint_slice
    mean[joints], std[joints], rate_std[joints] = config.pose_prior.arrays(model.joint_names)
    has_prior = np.isfinite(std)
    mean = np.where(has_prior, mean, 0.0)        # the neutral pose where the prior is silent
    joint_prior = (mean[joints], np.where(has_prior, std, config.joint_prior_std)[joints])
    reversion = None
    if config.revert_to_prior and lay.order == 1 and has_prior.any():
        reversion = np.where(has_prior, reversion_frequency(sig, np.where(has_prior, std, 1)),
                             0.0)
    F = transition_matrix(lay, dt, reversion=reversion)
    offset = None
    if reversion is not None:            # the pull towards the typical posture, (I - F) m
        m = np.zeros(lay.n_state)
        m[lay.q] = mean
        offset = m - F @ m
    chol_q = chol_process_noise(lay, dt, sig, config.process_noise.scale, reversion=reversion,
                                correlation=config.process_noise.correlation_matrix(names))
    v_std = np.empty(lay.n_q)
    v_std[pos], v_std[quat], v_std[joints] = config.initial_velocity_std
    return FilterDynamics(LinearTransition(F, offset), chol_q, joint_prior,
                          np.where(has_prior, rate_std, v_std))
