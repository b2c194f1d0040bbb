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

import numpy as np

from batbench.filtering import Gaussian

__all__ = ["StateLayout", "transition_matrix", "chol_process_noise", "PoseConstraint",
           "estimate_process_noise"]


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


def transition_matrix(layout: StateLayout, dt: float) -> np.ndarray:
    """Linear transition ``F (n_state, n_state)`` of the constant-velocity/acceleration model."""
    n = layout.n_q
    q, v, a = layout.q, layout.velocity, layout.acceleration
    F = np.eye(layout.n_state)
    F[q, v] = dt * np.eye(n)
    if layout.order == 2:
        F[q, a] = 0.5 * dt**2 * np.eye(n)
        F[v, a] = dt * np.eye(n)
    return F


def chol_process_noise(layout: StateLayout, dt: float, sigma_per_dof, scale_sigma=0.0):
    """Lower factor of the process noise of continuous white noise on the highest derivative.

    For constant velocity and one DOF with density ``s**2`` the covariance of (q, v) over ``dt``
    is ``s**2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]``; its Cholesky factor is written in closed form.
    The constant-acceleration model uses the 3x3 analogue (factored numerically: it is tiny).

    Parameters
    ----------
    layout : StateLayout
    dt : float
        Time step, seconds.
    sigma_per_dof : (n_q,) array_like
        Square root of the acceleration (or jerk) density of each pose entry.
    scale_sigma : float
        Random-walk density of the size factor, per sqrt(second).

    Returns
    -------
    (n_state, n_state) ndarray
    """
    s = np.asarray(sigma_per_dof, dtype=float)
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
