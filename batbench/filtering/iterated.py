"""Iterated posterior linearisation of the measurement update, in square-root form.

When the prior is wide compared with what one measurement tells (a weakly determined state at
the start of a track), one unscented update linearises the measurement function over the
prior's whole spread, where it may be far from linear. Iterated posterior linearisation
(García-Fernández, Svensson, Morelande & Särkkä 2015, "Posterior linearization filter") instead
linearises it by statistical linear regression over the *current posterior approximation* and
redoes the linear update of the prior with it, until the posterior stops moving. For a linear
measurement it equals the Kalman update after one iteration.

This version drops the regression's residual covariance (the linearisation error), so the
posterior it returns is that of the final linearisation; it is meant for the few steps where the
prior is wide, not to replace :func:`~batbench.filtering.update`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from batbench.errors import InputError
from batbench.filtering.gaussian import Gaussian
from batbench.filtering.linalg import lower_factor_from_rows, solve_triangular
from batbench.filtering.sigma_points import ScaledUnscentedTransform, checked_leading_count

__all__ = ["IteratedUpdateResult", "iterated_update"]

_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class IteratedUpdateResult:
    """Outcome of :func:`iterated_update`.

    Attributes
    ----------
    posterior : Gaussian
    nis : float
        Normalised innovation squared of the final linearisation.
    log_likelihood : float
    n_observed : int
        Measurement rows used.
    iterations : int
        Linearisations done (1 means the first one had converged).
    """

    posterior: Gaussian
    nis: float
    log_likelihood: float
    n_observed: int
    iterations: int


def iterated_update(prior: Gaussian, measurement, measurement_function, measurement_std, *,
                    scheme=None, mask=None, max_iterations=5, tolerance=1e-3,
                    constraint=None, n_measured_states=None) -> IteratedUpdateResult:
    """Measurement update by iterated posterior linearisation.

    Parameters
    ----------
    prior : Gaussian
        ``(n_x,)`` predicted state.
    measurement : (n_z,) array_like
        NaN marks a missing row.
    measurement_function : callable
        Batched ``(n_sigma, n_x) -> (n_sigma, n_z)``.
    measurement_std : (n_z,) or (n_z, n_z) array_like
        Standard deviation of the additive noise of each row, or a lower Cholesky factor of
        its covariance (correlated noise: whitening is then a triangular solve with the
        factor of the used rows).
    scheme : sigma-point scheme, optional
        Default :class:`ScaledUnscentedTransform`.
    mask : (n_z,) bool array_like, optional
        Rows to use (default: the finite ones).
    max_iterations : int
    tolerance : float
        Stop when the mean moves by less than this many prior standard deviations.
    constraint : callable, optional
        ``Gaussian -> Gaussian`` applied to each posterior approximation before it is used
        to linearise again, and to the result.
    n_measured_states : int, optional
        The measurement reads only the first ``k`` state entries (see
        :func:`~batbench.filtering.update`): the regression then uses the ``2 k + 1`` sigma
        points that probe them, and the linearisation has no columns for the other entries
        (they are exactly zero: ``Psi^T P^-1`` with ``Psi`` in the span of the factor's first
        ``k`` columns), so the update works in ``k`` dimensions.

    Returns
    -------
    IteratedUpdateResult
    """
    scheme = scheme or ScaledUnscentedTransform()
    z = np.asarray(measurement, dtype=float)
    std = np.asarray(measurement_std, dtype=float)
    used = np.isfinite(z) if mask is None else np.asarray(mask, dtype=bool)
    full = std.ndim == 2
    if (std.shape != (z.size, z.size) if full else z.shape != std.shape) or \
            z.shape != used.shape:
        raise InputError(f"measurement (n_z,), measurement_std (n_z,) or (n_z, n_z) and mask "
                         f"(n_z,) do not fit: {z.shape}, {std.shape}, {used.shape}")
    if not used.any():
        post = prior if constraint is None else constraint(prior)
        return IteratedUpdateResult(post, 0.0, 0.0, 0, 0)
    diag = np.diagonal(std) if full else std
    if not (np.isfinite(z[used]).all() and (diag[used] > 0).all()):
        raise InputError("every used measurement row needs a finite value and a positive std")
    m0, S0 = prior.mean, prior.chol_cov
    n_state = m0.size
    k = checked_leading_count(n_measured_states, n_state, name="n_measured_states")
    if type(scheme) is not ScaledUnscentedTransform:
        k = n_state  # the reduced point set is the scaled unscented transform's
    prior_std = np.maximum(prior.std, 1e-300)
    zu = z[used]
    if full:      # the factor of the used rows' covariance, and whitening by solving with it
        Lu = lower_factor_from_rows(std[used].T, step="iterated update: measurement noise")

        def whiten(x):
            return solve_triangular(Lu, x, lower=True)

        log_noise = float(np.sum(np.log(np.abs(np.diag(Lu)))))
    else:
        su = std[used]

        def whiten(x):
            return x / (su[:, None] if x.ndim == 2 else su)

        log_noise = float(np.sum(np.log(su)))
    current = prior
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        sp = scheme.sigma_points(current, n_leading=k) if k < n_state else scheme.sigma_points(
            current)
        Z = np.asarray(measurement_function(sp.points), dtype=float)[:, used]
        wm, wc = sp.weights.mean, sp.weights.covariance
        z_bar = wm @ Z
        dX = sp.points - current.mean
        dZ = Z - z_bar
        cross = (dX * wc[:, None]).T @ dZ                             # Psi (n_x, n_z)
        # A = Psi^T P^-1 with P = S S^T: two triangular solves; only its first k columns
        tmp = solve_triangular(current.chol_cov, cross, lower=True)
        A = solve_triangular(current.chol_cov, tmp, lower=True, transpose=True)[:k].T
        b = z_bar - A @ current.mean[:k]
        # linear update of the PRIOR with z = A x[:k] + b + v, whitened by the noise std
        Aw = whiten(A)
        r = whiten(zu - b - A @ m0[:k])                               # whitened innovation
        B = Aw @ S0[:k, :k]                                           # (n_z, k)
        R = np.linalg.qr(np.vstack([np.eye(k), B]), mode="r")         # I + B^T B = R^T R
        R = R * np.where(np.diag(R) < 0, -1.0, 1.0)[:, None]
        y = solve_triangular(R, B.T @ r, lower=False, transpose=True)
        gain_term = solve_triangular(R, y, lower=False)
        mean = m0 + S0[:, :k] @ gain_term
        # S0 blockdiag(R^-1, I), transposed, re-triangularised by QR
        factor_T = np.concatenate([solve_triangular(R, S0[:, :k].T, lower=False, transpose=True),
                                   S0[:, k:].T])
        chol = lower_factor_from_rows(factor_T, step="iterated update")
        new = Gaussian(mean, chol)
        if constraint is not None:
            new = constraint(new)
        moved = np.max(np.abs(new.mean - current.mean) / prior_std)
        current = new
        if moved < tolerance:
            break
    nis = float(r @ r - y @ y)
    logdet = 2.0 * np.sum(np.log(np.abs(np.diag(R)))) + 2.0 * log_noise
    log_likelihood = -0.5 * (nis + logdet + zu.size * _LOG_2PI)
    return IteratedUpdateResult(current, nis, float(log_likelihood), int(zu.size), iterations)
