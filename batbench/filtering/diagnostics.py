"""Consistency diagnostics: NEES, NIS and their chi-square acceptance intervals.

A consistent filter's normalised estimation error squared (NEES, against a known truth) is
chi-square distributed with ``n_x`` degrees of freedom and its normalised innovation squared
(NIS) with ``n_observed``; the average over ``n_sample`` independent samples, times
``n_sample``, is chi-square with the summed degrees of freedom (Bar-Shalom, Li & Kirubarajan
2001, §5.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from batbench.errors import InputError
from batbench.filtering.gaussian import Gaussian

__all__ = ["ChiSquareInterval", "chi_square_interval", "nees", "nis"]


def _whitened_norm_squared(error: np.ndarray, chol_cov: np.ndarray) -> np.ndarray:
    """``|L^-1 e|^2`` over leading axes by forward substitution (vectorised over the batch)."""
    n_dim = error.shape[-1]
    whitened = np.empty_like(error)
    for i in range(n_dim):  # loop over the (small) state dimension, not over samples
        partial = np.einsum("...j,...j->...", chol_cov[..., i, :i], whitened[..., :i])
        whitened[..., i] = (error[..., i] - partial) / chol_cov[..., i, i]
    return np.sum(whitened**2, axis=-1)


def nees(truth, estimate: Gaussian) -> np.ndarray:
    """Normalised estimation error squared ``(x - m)^T P^-1 (x - m)``, via the factor.

    Parameters
    ----------
    truth : (..., n_x) array_like
        True states.
    estimate : Gaussian
        ``(..., n_x)`` estimates with the same leading axes.

    Returns
    -------
    (...) ndarray
        Dimensionless; chi-square(n_x) for a consistent estimator.

    Examples
    --------
    >>> float(nees([2.0, 0.0], Gaussian([0.0, 0.0], np.diag([2.0, 1.0]))))
    1.0
    """
    truth = np.asarray(truth, dtype=float)
    if truth.shape != estimate.mean.shape:
        raise InputError(
            f"truth {truth.shape} and estimate mean {estimate.mean.shape} must have one shape."
        )
    return _whitened_norm_squared(truth - estimate.mean, estimate.chol_cov)


def nis(innovation, chol_innovation_cov) -> np.ndarray:
    """Normalised innovation squared ``nu^T S^-1 nu`` from the innovation factor.

    Parameters
    ----------
    innovation : (..., n_z) array_like
    chol_innovation_cov : (..., n_z, n_z) array_like
        Lower factor of the innovation covariance.

    Returns
    -------
    (...) ndarray
        Chi-square(n_z) for a consistent filter.

    Examples
    --------
    >>> float(nis([3.0], [[2.0]]))
    2.25
    """
    innovation = np.asarray(innovation, dtype=float)
    chol_innovation_cov = np.asarray(chol_innovation_cov, dtype=float)
    if chol_innovation_cov.shape != innovation.shape + innovation.shape[-1:]:
        raise InputError(
            f"chol_innovation_cov must have shape {innovation.shape + innovation.shape[-1:]}; "
            f"got {chol_innovation_cov.shape}."
        )
    return _whitened_norm_squared(innovation, chol_innovation_cov)


@dataclass(frozen=True)
class ChiSquareInterval:
    """Two-sided acceptance interval of an *average* of chi-square statistics.

    Attributes
    ----------
    lower, upper : float
        Bounds of the average statistic.
    degrees_of_freedom : float
        Degrees of freedom of the summed statistic.
    probability : float
        Probability of the interval for a consistent filter.
    """

    lower: float
    upper: float
    degrees_of_freedom: float
    probability: float

    def contains(self, average) -> bool:
        """Whether ``average`` lies inside ``[lower, upper]``."""
        return bool(self.lower <= float(average) <= self.upper)


def chi_square_interval(
    degrees_of_freedom, *, n_sample: int = 1, probability: float = 0.95
) -> ChiSquareInterval:
    """Interval for the average of ``n_sample`` chi-square statistics.

    Parameters
    ----------
    degrees_of_freedom : float or array_like
        Degrees of freedom of each statistic (``n_x`` for NEES, ``n_observed`` for NIS); an
        array is summed (statistics with different degrees of freedom, e.g. NIS with missing
        rows), and ``n_sample`` is then its size.
    n_sample : int, default 1
        Number of statistics averaged, when ``degrees_of_freedom`` is a scalar.
    probability : float, default 0.95

    Returns
    -------
    ChiSquareInterval
        Bounds ``chi2.ppf((1 -+ probability) / 2, total_dof) / n_sample``.

    Examples
    --------
    >>> interval = chi_square_interval(2, n_sample=50)
    >>> round(interval.lower, 3), round(interval.upper, 3)
    (1.484, 2.591)
    """
    dof = np.asarray(degrees_of_freedom, dtype=float)
    if dof.ndim:
        n_sample = dof.size
        total = float(dof.sum())
    else:
        total = float(dof) * n_sample
    if not (n_sample >= 1 and total > 0 and 0 < probability < 1):
        raise InputError(
            "chi_square_interval needs n_sample >= 1, positive degrees of freedom and "
            f"0 < probability < 1; got n_sample={n_sample}, dof={total}, p={probability}."
        )
    tail = (1.0 - probability) / 2.0
    lower, upper = stats.chi2.ppf([tail, 1.0 - tail], total) / n_sample
    return ChiSquareInterval(float(lower), float(upper), total, probability)
