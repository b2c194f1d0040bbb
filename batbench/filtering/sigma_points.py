"""Sigma-point schemes: where to put the points of an unscented transform, and their weights."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np

from batbench.errors import InputError
from batbench.filtering.gaussian import Gaussian

__all__ = ["ScaledUnscentedTransform", "SigmaPoints", "SigmaPointScheme", "SigmaWeights"]


@dataclass(frozen=True)
class SigmaWeights:
    """Weights of the ``n_sigma`` points of a sigma-point scheme.

    Attributes
    ----------
    mean : (n_sigma,) ndarray
        Weights of the sample mean; they sum to one.
    covariance : (n_sigma,) ndarray
        Weights of the sample covariance. Negative entries are applied as Cholesky downdates.
    """

    mean: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class SigmaPoints:
    """Sigma points of a Gaussian with their weights.

    Attributes
    ----------
    points : (n_sigma, n) ndarray
        One point per row, in the units of the Gaussian.
    weights : SigmaWeights
    """

    points: np.ndarray
    weights: SigmaWeights


class SigmaPointScheme(Protocol):
    """What the filter needs of a scheme: sigma points and weights of a Gaussian."""

    def sigma_points(self, gaussian: Gaussian) -> SigmaPoints: ...


@dataclass(frozen=True)
class ScaledUnscentedTransform:
    """The scaled unscented transform (Julier 2002; van der Merwe & Wan 2001).

    With ``lambda = alpha**2 * (n + kappa) - n`` and spread ``c = sqrt(n + lambda)``, the
    ``2 n + 1`` points of ``N(m, L L^T)`` are ``m``, ``m + c L[:, j]`` and ``m - c L[:, j]``
    (``j = 0 .. n-1``, in that order, as filterpy's ``MerweScaledSigmaPoints``), with weights

    - ``mean[0] = lambda / (n + lambda)``,
    - ``covariance[0] = mean[0] + 1 - alpha**2 + beta``,
    - ``mean[i] = covariance[i] = 1 / (2 (n + lambda))`` for ``i >= 1``.

    Parameters
    ----------
    alpha : float, default 1.0
        Spread of the points, > 0.
    beta : float, default 2.0
        Prior knowledge of the distribution (2 is optimal for a Gaussian).
    kappa : float, default 0.0
        Secondary scaling; ``n + kappa`` must be > 0.

    Notes
    -----
    **Why the defaults are alpha = 1, beta = 2, kappa = 0.** The often-quoted ``alpha = 1e-3``
    gives ``mean[0] = 1 - 1/alpha**2 = -1e6`` and ``covariance[0]`` about ``-1e6``. A square-root
    filter applies a negative weight as a rank-one Cholesky *downdate*; with a weight that large,
    cancellation in the mean at n of about 100 leaves a downdate vector of the size of the
    covariance itself and the downdate fails (or, in a dense filter, the covariance silently loses
    its positive definiteness). With the defaults ``lambda = 0``: ``mean[0] = 0``,
    ``covariance[0] = beta = 2 >= 0``, so no downdate is ever needed and the square-root filter
    only performs QR factorisations. The price is the spread ``c = sqrt(n)``: the points sit
    ``sqrt(n)`` standard deviations from the mean along each axis of the factor. That is
    unavoidable: any choice with ``mean[0] >= 0`` has ``c >= sqrt(n)``. If the model cannot be
    evaluated that far out, choose a smaller ``alpha``; the filter then downdates and raises
    :class:`~batbench.errors.FactorizationError` naming the step where the covariance the
    transform implies is not positive definite. ``alpha = 1, beta = 0, kappa = 0`` is the
    spherical-radial cubature rule.

    Examples
    --------
    >>> scheme = ScaledUnscentedTransform()
    >>> weights = scheme.weights(2)
    >>> weights.mean.tolist(), weights.covariance.tolist()
    ([0.0, 0.25, 0.25, 0.25, 0.25], [2.0, 0.25, 0.25, 0.25, 0.25])
    >>> scheme.sigma_points(Gaussian([0.0, 1.0], [[1.0, 0.0], [0.0, 2.0]])).points.tolist()[:3]
    [[0.0, 1.0], [1.4142135623730951, 1.0], [0.0, 3.8284271247461903]]
    """

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise InputError(f"alpha must be a positive number; got {self.alpha!r}.")
        if not (np.isfinite(self.beta) and np.isfinite(self.kappa)):
            raise InputError(f"beta and kappa must be finite; got {self.beta!r}, {self.kappa!r}.")

    def n_sigma(self, n_state: int) -> int:
        """Number of sigma points, ``2 n + 1``."""
        return 2 * n_state + 1

    def _spread_squared(self, n_state: int) -> float:
        scaled = self.alpha**2 * (n_state + self.kappa)  # n + lambda
        if not scaled > 0:
            raise InputError(
                f"n + kappa must be > 0 for the scaled unscented transform; got n={n_state}, "
                f"kappa={self.kappa}. Use kappa > -n."
            )
        return float(scaled)

    def spread(self, n_state: int) -> float:
        """Distance ``c = sqrt(n + lambda)`` of the points from the mean, in standard deviations."""
        return float(np.sqrt(self._spread_squared(n_state)))

    def weights(self, n_state: int) -> SigmaWeights:
        """Mean and covariance weights ``(2 n + 1,)`` for a state of dimension ``n_state``.

        The arrays are shared between calls and read-only.
        """
        return _scaled_weights(self.alpha, self.beta, self.kappa, n_state)

    def sigma_points(self, gaussian: Gaussian, *, n_leading: int | None = None) -> SigmaPoints:
        """Sigma points ``(2 n + 1, n)`` of one Gaussian and their weights.

        Parameters
        ----------
        gaussian : Gaussian
            ``(n,)``.
        n_leading : int, optional
            For a function of the first ``k = n_leading`` entries only: the ``2 k + 1`` points
            ``m``, ``m +- c L[:, j]`` (``j < k``), with the weights of the other ``2 (n - k)``
            added to the centre's. ``L`` is lower triangular, so those other points equal ``m``
            on the first ``k`` entries: the function's unscented mean and covariance are the
            same, for ``(2 n + 1) / (2 k + 1)`` times fewer evaluations.

        Examples
        --------
        >>> g = Gaussian([0.0, 1.0], [[1.0, 0.0], [0.5, 2.0]])
        >>> reduced = ScaledUnscentedTransform().sigma_points(g, n_leading=1)
        >>> reduced.points.shape, reduced.weights.covariance.tolist()
        ((3, 2), [2.5, 0.25, 0.25])
        """
        if gaussian.batch_shape:
            raise InputError(
                f"sigma_points takes a single Gaussian; got a batch of shape "
                f"{gaussian.batch_shape}."
            )
        n_state = gaussian.n_state
        n_leading = checked_leading_count(n_leading, n_state, name="n_leading")
        points = np.empty((2 * n_leading + 1, n_state))
        points[0] = gaussian.mean
        plus, minus = points[1 : n_leading + 1], points[n_leading + 1 :]
        # row j = c L[:, j]
        np.multiply(gaussian.chol_cov[:, :n_leading].T, self.spread(n_state), out=plus)
        np.subtract(gaussian.mean, plus, out=minus)
        plus += gaussian.mean
        if n_leading == n_state:
            return SigmaPoints(points, self.weights(n_state))
        return SigmaPoints(points, _folded_weights(self.alpha, self.beta, self.kappa, n_state,
                                                   int(n_leading)))


@lru_cache(maxsize=64)
def _scaled_weights(alpha: float, beta: float, kappa: float, n_state: int) -> SigmaWeights:
    spread_squared = ScaledUnscentedTransform(alpha, beta, kappa)._spread_squared(n_state)
    lambda_ = spread_squared - n_state  # n + lambda = alpha^2 (n + kappa), formed exactly
    mean = np.full(2 * n_state + 1, 0.5 / spread_squared)
    covariance = mean.copy()
    mean[0] = lambda_ / spread_squared
    covariance[0] = mean[0] + 1.0 - alpha**2 + beta
    mean.flags.writeable = False
    covariance.flags.writeable = False
    return SigmaWeights(mean, covariance)


def checked_leading_count(count, n_state: int, *, name: str) -> int:
    """``count`` as an int in ``1 .. n_state`` (``None``: all ``n_state``), else InputError."""
    if count is None:
        return n_state
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or not (
            1 <= count <= n_state):
        raise InputError(f"{name} must be an integer from 1 to the state size {n_state} (the "
                         f"function reads x[:{name}]); got {count!r}.")
    return int(count)


@lru_cache(maxsize=64)
def _folded_weights(alpha: float, beta: float, kappa: float, n_state: int,
                    n_leading: int) -> SigmaWeights:
    """Weights of the ``2 k + 1`` leading points: the other ``2 (n - k)`` join the centre."""
    full = _scaled_weights(alpha, beta, kappa, n_state)
    folded = []
    for weights in (full.mean, full.covariance):
        reduced = np.full(2 * n_leading + 1, weights[1])
        reduced[0] = weights[0] + 2 * (n_state - n_leading) * weights[1]
        reduced.flags.writeable = False
        folded.append(reduced)
    return SigmaWeights(*folded)
