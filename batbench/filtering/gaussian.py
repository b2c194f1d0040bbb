"""A Gaussian held by its mean and the lower Cholesky factor of its covariance."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from batbench.errors import FactorizationError, InputError
from batbench.filtering.linalg import has_upper_entries

__all__ = ["Gaussian"]


@dataclass(frozen=True)
class Gaussian:
    """A Gaussian ``N(mean, chol_cov @ chol_cov.T)``, optionally a batch of them.

    The covariance is never stored: ``chol_cov`` is its lower-triangular factor with a
    non-negative diagonal (the filter's outputs have a positive one). Arrays are treated as
    read-only; every filtering function returns a new ``Gaussian``.

    Parameters
    ----------
    mean : (..., n) array_like
        Mean, in the units of the state.
    chol_cov : (..., n, n) array_like
        Lower-triangular factor ``L`` of the covariance ``L @ L.T``, same units as ``mean``.
        Entries above the diagonal must be exactly zero. Leading (batch) axes, e.g. time, must
        match those of ``mean``.

    Raises
    ------
    InputError
        If the shapes disagree, a value is not finite, the factor is not lower triangular or has
        a negative diagonal entry.

    Examples
    --------
    >>> g = Gaussian([1.0, 2.0], [[2.0, 0.0], [1.0, 3.0]])
    >>> g.std.tolist()
    [2.0, 3.1622776601683795]
    >>> g.covariance.tolist()
    [[4.0, 2.0], [2.0, 10.0]]
    """

    mean: np.ndarray
    chol_cov: np.ndarray

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=float)
        chol_cov = np.asarray(self.chol_cov, dtype=float)
        if mean.ndim < 1:
            raise InputError(f"Gaussian mean must have shape (..., n); got a scalar {mean!r}.")
        n_state = mean.shape[-1]
        if chol_cov.shape != mean.shape + (n_state,):
            raise InputError(
                f"Gaussian chol_cov must have shape {mean.shape + (n_state,)} to match mean "
                f"{mean.shape}; got {chol_cov.shape}."
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(chol_cov))):
            raise InputError("Gaussian mean and chol_cov must be finite (no NaN or inf).")
        if chol_cov.size and has_upper_entries(chol_cov):
            raise InputError(
                "Gaussian chol_cov must be lower triangular (zeros above the diagonal); pass "
                "np.linalg.cholesky(cov) or use Gaussian.from_covariance."
            )
        if np.any(np.diagonal(chol_cov, axis1=-2, axis2=-1) < 0):
            raise InputError(
                "Gaussian chol_cov must have a non-negative diagonal; flip the sign of the "
                "columns with a negative diagonal entry (the covariance is unchanged)."
            )
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "chol_cov", chol_cov)

    @classmethod
    def from_covariance(cls, mean, covariance) -> Gaussian:
        """Build a Gaussian from a dense covariance (at the edge of a program, not inside a filter).

        Parameters
        ----------
        mean : (n,) array_like
        covariance : (n, n) array_like
            Symmetric positive definite.

        Raises
        ------
        FactorizationError
            If ``covariance`` is not positive definite (step ``"Gaussian.from_covariance"``).
        """
        covariance = np.asarray(covariance, dtype=float)
        try:
            chol_cov = np.linalg.cholesky(covariance)
        except np.linalg.LinAlgError:
            eigenvalues = np.linalg.eigvalsh(covariance)
            raise FactorizationError(
                f"covariance is not positive definite (smallest eigenvalue {eigenvalues[0]:.3g}); "
                "pass a symmetric positive definite matrix.",
                step="Gaussian.from_covariance",
                condition_estimate=np.inf,
            ) from None
        return cls(mean, chol_cov)

    @classmethod
    def _from_trusted_factor(cls, mean: np.ndarray, chol_cov: np.ndarray) -> Gaussian:
        """Wrap arrays a filter step just built (finite, lower, positive diagonal) unchecked.

        The filter's own results are lower triangular by construction and their diagonal has
        been checked; skipping the O(n^2) validation saves a tenth of a bat-sized step.
        """
        gaussian = object.__new__(cls)
        object.__setattr__(gaussian, "mean", mean)
        object.__setattr__(gaussian, "chol_cov", chol_cov)
        return gaussian

    @classmethod
    def stack(cls, gaussians: Sequence[Gaussian]) -> Gaussian:
        """Stack Gaussians of the same dimension along a new leading (batch) axis."""
        return cls(
            np.stack([g.mean for g in gaussians]), np.stack([g.chol_cov for g in gaussians])
        )

    @property
    def n_state(self) -> int:
        """Dimension ``n`` of the state."""
        return self.mean.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading axes, ``()`` for a single Gaussian."""
        return self.mean.shape[:-1]

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations ``(..., n)``: row norms of the factor."""
        return np.sqrt(np.sum(self.chol_cov**2, axis=-1))

    @property
    def covariance(self) -> np.ndarray:
        """Dense covariance ``(..., n, n)``, for inspection and export; filters never use it."""
        return self.chol_cov @ np.swapaxes(self.chol_cov, -1, -2)

    def __len__(self) -> int:
        if not self.batch_shape:
            raise TypeError("a single Gaussian has no length; it has no batch axis")
        return self.batch_shape[0]

    def __getitem__(self, index) -> Gaussian:
        if not self.batch_shape:
            raise TypeError("a single Gaussian cannot be indexed; it has no batch axis")
        mean = self.mean[index]
        if mean.ndim < 1 or mean.shape[-1] != self.n_state:
            raise IndexError("index the batch axes only, never the state axis")
        return Gaussian(mean, self.chol_cov[index])
