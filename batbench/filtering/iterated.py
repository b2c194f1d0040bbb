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
from scipy.linalg import solve_triangular

from batbench.errors import InputError
from batbench.filtering.gaussian import Gaussian
from batbench.filtering.linalg import lower_factor_from_rows
from batbench.filtering.sigma_points import ScaledUnscentedTransform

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
                    constraint=None) -> IteratedUpdateResult:
    """Measurement update by iterated posterior linearisation.

    Parameters
    ----------
    prior : Gaussian
        ``(n_x,)`` predicted state.
    measurement : (n_z,) array_like
        NaN marks a missing row.
    measurement_function : callable
        Batched ``(n_sigma, n_x) -> (n_sigma, n_z)``.
    measurement_std : (n_z,) array_like
        Standard deviation of the additive noise of each row.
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

    Returns
    -------
    IteratedUpdateResult
    """
    scheme = scheme or ScaledUnscentedTransform()
    z = np.asarray(measurement, dtype=float)
    std = np.asarray(measurement_std, dtype=float)
    used = np.isfinite(z) if mask is None else np.asarray(mask, dtype=bool)
    if z.shape != std.shape or z.shape != used.shape:
        raise InputError(f"measurement, measurement_std and mask must have the same shape "
                         f"(n_z,); got {z.shape}, {std.shape}, {used.shape}")
    if not used.any():
        post = prior if constraint is None else constraint(prior)
        return IteratedUpdateResult(post, 0.0, 0.0, 0, 0)
    if not (np.isfinite(z[used]).all() and (std[used] > 0).all()):
        raise InputError("every used measurement row needs a finite value and a positive std")
    m0, S0 = prior.mean, prior.chol_cov
    prior_std = np.maximum(prior.std, 1e-300)
    zu, su = z[used], std[used]
    current = prior
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        sp = scheme.sigma_points(current)
        Z = np.asarray(measurement_function(sp.points), dtype=float)[:, used]
        wm, wc = sp.weights.mean, sp.weights.covariance
        z_bar = wm @ Z
        dX = sp.points - current.mean
        dZ = Z - z_bar
        cross = (dX * wc[:, None]).T @ dZ                             # Psi (n_x, n_z)
        # A = Psi^T P^-1 with P = S S^T: two triangular solves
        tmp = solve_triangular(current.chol_cov, cross, lower=True, check_finite=False)
        A = solve_triangular(current.chol_cov.T, tmp, lower=False, check_finite=False).T
        b = z_bar - A @ current.mean
        # linear update of the PRIOR with z = A x + b + v, whitened by the noise std
        Aw = A / su[:, None]
        r = (zu - b - A @ m0) / su                                    # whitened innovation
        B = Aw @ S0                                                   # (n_z, n_x)
        R = np.linalg.qr(np.vstack([np.eye(m0.size), B]), mode="r")   # I + B^T B = R^T R
        R = R * np.where(np.diag(R) < 0, -1.0, 1.0)[:, None]
        y = solve_triangular(R, B.T @ r, trans="T", lower=False, check_finite=False)
        gain_term = solve_triangular(R, y, lower=False, check_finite=False)
        mean = m0 + S0 @ gain_term
        factor_T = solve_triangular(R, S0.T, trans="T", lower=False, check_finite=False)
        chol = lower_factor_from_rows(factor_T, step="iterated update")  # (S0 R^-1)(...)^T
        new = Gaussian(mean, chol)
        if constraint is not None:
            new = constraint(new)
        moved = np.max(np.abs(new.mean - current.mean) / prior_std)
        current = new
        if moved < tolerance:
            break
    nis = float(r @ r - y @ y)
    logdet = 2.0 * np.sum(np.log(np.abs(np.diag(R)))) + 2.0 * np.sum(np.log(su))
    log_likelihood = -0.5 * (nis + logdet + zu.size * _LOG_2PI)
    return IteratedUpdateResult(current, nis, float(log_likelihood), int(zu.size), iterations)
