"""Square-root kernels: triangular factors from QR, a vectorised rank-one Cholesky up/downdate.

Every function here works on lower-triangular factors ``L`` of covariances ``L @ L.T`` and never
forms the covariance. Failures raise :class:`~batbench.errors.FactorizationError` naming the
filter step; nothing is repaired silently.

The QR factorisations call LAPACK through SciPy: ``dtpqrt`` (QR of a triangular block stacked on
a dense block, which skips the zeros of a noise factor) and ``dtpmqrt`` (applies the same
orthogonal transform to further columns: the "array" form of the Kalman update).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.linalg import blas, lapack

from batbench.errors import FactorizationError

__all__ = [
    "solve_triangular",
    "check_nonsingular",
    "cholupdate",
    "condition_estimate",
    "joint_factor_from_rows",
    "lower_factor_from_rows",
]

_EPS = np.finfo(float).eps
_BLOCK = 16  # block size of dtpqrt: 8 to 16 is fastest at the bat's sizes (n = 106, n_z = 256)


@lru_cache(maxsize=32)
def _strict_upper_flat(n: int) -> np.ndarray:
    """Flat indices of the entries above the diagonal of a C-ordered ``(n, n)`` array."""
    index = np.ravel_multi_index(np.triu_indices(n, 1), (n, n))
    index.flags.writeable = False
    return index


def has_upper_entries(square: np.ndarray) -> bool:
    """Whether any of ``square (..., n, n)`` has a nonzero above its diagonal.

    ``np.triu`` builds a mask each call; a gather of cached indices is several times faster.
    """
    n = square.shape[-1]
    flat = np.ascontiguousarray(square).reshape(-1, n * n)
    return bool(flat[:, _strict_upper_flat(n)].any())


def solve_triangular(
    factor: np.ndarray,
    rhs: np.ndarray,
    *,
    lower: bool,
    transpose: bool = False,
    right: bool = False,
) -> np.ndarray:
    """Solve ``op(A) X = B`` (or ``X op(A) = B`` with ``right``) for triangular ``A``, by BLAS.

    Calls ``dtrsv`` / ``dtrsm`` directly: LAPACK ``dtrtrs`` (behind
    ``scipy.linalg.solve_triangular``) is threaded by OpenBLAS even for 3 x 3 systems and then
    stalls for milliseconds on a busy machine, which dominates a small filter's step.

    Parameters
    ----------
    factor : (n, n) ndarray
        Triangular ``A`` (the other triangle is ignored).
    rhs : (n,) or (n, k) ndarray, or (k, n) with ``right``
        Right-hand side ``B``.
    lower : bool
        Whether ``A`` is lower triangular.
    transpose : bool, default False
        Use ``A^T`` instead of ``A``.
    right : bool, default False
        Solve ``X op(A) = B`` (``rhs`` must be 2-D).

    Returns
    -------
    ndarray
        ``X``, a new array of the shape of ``rhs``.

    Examples
    --------
    >>> solve_triangular(np.array([[2.0, 0.0], [1.0, 1.0]]), np.array([2.0, 3.0]), lower=True)
    array([1., 2.])
    """
    factor = np.asarray(factor, dtype=float)
    rhs = np.asarray(rhs, dtype=float)
    if not factor.flags.f_contiguous:  # a C-ordered A is a Fortran-ordered A^T
        factor, lower, transpose = factor.T, not lower, not transpose
    if rhs.ndim == 1:
        if right:
            raise ValueError("right-side solves need a 2-D right-hand side")
        return blas.dtrsv(factor, rhs, lower=int(lower), trans=int(transpose))
    return blas.dtrsm(
        1.0, factor, rhs, side=int(right), lower=int(lower), trans_a=int(transpose)
    )


def condition_estimate(chol_factor: np.ndarray) -> float:
    """Cheap estimate of the 2-norm condition number of ``L @ L.T`` from the diagonal of ``L``.

    Parameters
    ----------
    chol_factor : (n, n) ndarray
        Lower-triangular factor ``L``.

    Returns
    -------
    float
        ``(max |L_ii| / min |L_ii|) ** 2``, a lower bound of ``cond(L @ L.T)``; ``inf`` when a
        diagonal entry is zero, ``nan`` when one is not finite.

    Examples
    --------
    >>> condition_estimate(np.diag([1.0, 1e-3]))
    1000000.0
    """
    diagonal = np.abs(np.diagonal(chol_factor))
    if diagonal.size == 0:
        return 1.0
    if not np.all(np.isfinite(diagonal)):
        return float("nan")
    smallest = diagonal.min()
    if smallest == 0:
        return float("inf")
    return float((diagonal.max() / smallest) ** 2)


def check_nonsingular(
    chol_factor: np.ndarray, *, step: str, what: str, diagonal_only: bool = False
) -> None:
    """Raise unless ``chol_factor`` is finite with a diagonal above ``n * eps * max|diag|``.

    Parameters
    ----------
    chol_factor : (n, n) ndarray
        Lower-triangular factor.
    step, what : str
        Filter step and the name of the covariance, for the error message.
    diagonal_only : bool, default False
        Check only the diagonal for finiteness (when the rest is finite by construction).

    Raises
    ------
    FactorizationError
        If the factor is not finite or singular to working precision (its covariance has a
        condition number of about ``1 / (n eps)**2`` or more).
    """
    diagonal = np.abs(np.diagonal(chol_factor))
    if diagonal.size == 0:
        return
    if not np.all(np.isfinite(diagonal if diagonal_only else chol_factor)):
        raise FactorizationError(
            f"{step}: the {what} factor is not finite (NaN or inf in the sigma points or the "
            "noise factor). Check the model functions and the noise.",
            step=step,
            condition_estimate=float("nan"),
        )
    if not diagonal.min() > diagonal.size * _EPS * diagonal.max():
        raise FactorizationError(
            f"{step}: the {what} covariance is singular to working precision (diagonal of its "
            f"factor spans {diagonal.min():.3g} .. {diagonal.max():.3g}). Add process or "
            "measurement noise in the degenerate directions, or use more sigma points than "
            "state dimensions.",
            step=step,
            condition_estimate=condition_estimate(chol_factor),
        )


def _upper_to_lower(upper: np.ndarray, *, clean: bool = True) -> np.ndarray:
    """Lower factor with a non-negative diagonal from an upper-triangular QR factor ``R``.

    ``clean=False`` when the entries below the diagonal are known zeros (``dtpqrt`` leaves
    those of its triangular block untouched).
    """
    signs = np.where(np.diagonal(upper) < 0, -1.0, 1.0)
    signed = upper * signs[:, None]
    return (np.triu(signed) if clean else signed).T


def _as_fortran(array: np.ndarray) -> np.ndarray:
    return np.asarray(array, dtype=float, order="F")


def lower_factor_from_rows(
    rows: np.ndarray,
    *,
    lower_block: np.ndarray | None = None,
    step: str = "lower_factor_from_rows",
    allow_singular: bool = False,
    owned_rows: bool = False,
) -> np.ndarray:
    """Lower factor ``L`` with ``L @ L.T = rows.T @ rows + lower_block @ lower_block.T``, by QR.

    Parameters
    ----------
    rows : (m, d) array_like
        Dense rows, e.g. weighted sigma-point deviations ``sqrt(w_i) (y_i - mean)``.
    lower_block : (d, d) array_like, optional
        A lower-triangular factor added to the sum (e.g. a noise factor); its zeros are skipped
        and its upper triangle is ignored.
    step : str
        Name of the filter step, used in errors.
    allow_singular : bool, default False
        Return a singular (positive semi-definite) factor instead of raising.
    owned_rows : bool, default False
        ``rows`` is a Fortran-ordered scratch array the caller gives up: it is overwritten
        instead of copied.

    Returns
    -------
    (d, d) ndarray
        Lower triangular with a non-negative diagonal (positive unless ``allow_singular``).

    Raises
    ------
    FactorizationError
        If the result is not finite, or singular to working precision and not
        ``allow_singular``.

    Examples
    --------
    >>> rows = np.array([[3.0, 0.0], [4.0, 1.0]])
    >>> factor = lower_factor_from_rows(rows)
    >>> bool(np.allclose(factor @ factor.T, rows.T @ rows))
    True
    """
    rows = np.asarray(rows, dtype=float)
    owned_rows = owned_rows and rows.flags.f_contiguous
    if rows.ndim != 2:
        raise ValueError(f"rows must be a 2-D array (m, d); got shape {rows.shape}")
    n_col = rows.shape[1]
    if lower_block is None:
        top = np.zeros((n_col, n_col), order="F")
    else:
        # own C-ordered copy (so reshape is a view), its upper triangle ignored: zeroed
        lower = np.array(lower_block, dtype=float, order="C")
        lower.reshape(-1)[_strict_upper_flat(n_col)] = 0.0
        top = lower.T  # Fortran-ordered upper triangle
    if rows.shape[0] == 0 or n_col == 0:
        upper = top
    else:
        upper, _, _, info = lapack.dtpqrt(
            0, min(_BLOCK, n_col), top, rows if owned_rows else np.array(rows, order="F"),
            overwrite_a=1, overwrite_b=1,
        )
        if info != 0:  # pragma: no cover - LAPACK argument errors only
            raise FactorizationError(
                f"{step}: LAPACK dtpqrt failed (info={info}).", step=step,
                condition_estimate=float("nan"),
            )
    lower = _upper_to_lower(upper, clean=False)  # top was upper triangular
    if not allow_singular or not np.all(np.isfinite(lower)):
        check_nonsingular(lower, step=step, what="result")
    return lower


def joint_factor_from_rows(
    output_rows: np.ndarray,
    input_rows: np.ndarray,
    *,
    output_noise: np.ndarray | None,
    step: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Factor the joint covariance of outputs and inputs by one orthogonal transformation.

    With ``Y = output_rows`` ``(m, k)``, ``X = input_rows`` ``(m, n)`` and ``N = output_noise``
    the joint covariance ``[[Y'Y + N N', Y'X], [X'Y, X'X]]`` has the lower factor
    ``[[S_out, 0], [cross, S_cond]]`` where

    - ``S_out`` ``(k, k)`` factors the output covariance ``P_yy`` (innovation or predicted),
    - ``cross`` ``(n, k)`` equals ``P_xy S_out^-T``, so the gain is ``cross @ inv(S_out)``,
    - ``S_cond`` ``(n, n)`` factors ``P_xx - P_xy P_yy^-1 P_yx`` (posterior or backward
      conditional covariance).

    This is the array form of the Kalman update (Kailath, Sayed & Hassibi 2000, §12): one QR of
    ``[[N', 0], [Y, X]]`` computed as ``dtpqrt`` on the output columns, ``dtpmqrt`` on the
    input columns and a small QR of the remainder. No gain is formed, nothing is inverted.

    Returns
    -------
    S_out : (k, k) ndarray
        Lower triangular, non-negative diagonal, checked non-singular.
    cross : (n, k) ndarray
    S_cond : (n, n) ndarray
        Lower triangular, non-negative diagonal; may be singular.
    """
    n_row, n_out = output_rows.shape
    n_in = input_rows.shape[1]
    if output_noise is None:
        top = np.zeros((n_out, n_out), order="F")
    else:
        top = np.array(output_noise.T, order="F")
    cross_rows = np.zeros((n_out, n_in), order="F")
    remainder = np.array(input_rows, order="F")
    if n_row and n_out:
        block = min(_BLOCK, n_out)
        upper, reflectors, block_factor, info = lapack.dtpqrt(
            0, block, top, np.array(output_rows, order="F"), overwrite_a=1, overwrite_b=1
        )
        if info == 0:
            cross_rows, remainder, info = lapack.dtpmqrt(
                0, reflectors, block_factor, cross_rows, remainder, side="L", trans="T",
                overwrite_a=1, overwrite_b=1,
            )
        if info != 0:  # pragma: no cover - LAPACK argument errors only
            raise FactorizationError(
                f"{step}: LAPACK dtpqrt/dtpmqrt failed (info={info}).", step=step,
                condition_estimate=float("nan"),
            )
    else:
        upper = top
    signs = np.where(np.diagonal(upper) < 0, -1.0, 1.0)
    chol_output = (upper * signs[:, None]).T  # top was upper triangular
    check_nonsingular(chol_output, step=step, what="output")
    cross = (cross_rows * signs[:, None]).T
    chol_conditional = _lower_from_dense_rows(remainder, n_in)
    if not (np.all(np.isfinite(chol_conditional)) and np.all(np.isfinite(cross))):
        raise FactorizationError(
            f"{step}: the conditional or cross-covariance factor is not finite; check the "
            "sigma points and the model functions.",
            step=step,
            condition_estimate=float("nan"),
        )
    return chol_output, cross, chol_conditional


def _lower_from_dense_rows(rows: np.ndarray, n_col: int) -> np.ndarray:
    """Lower factor of ``rows.T @ rows`` (may be singular) by LAPACK ``dgeqrf``."""
    if rows.shape[0] == 0:
        return np.zeros((n_col, n_col))
    packed, _, _, info = lapack.dgeqrf(rows, overwrite_a=1)
    if info != 0:  # pragma: no cover - LAPACK argument errors only
        raise FactorizationError(
            f"LAPACK dgeqrf failed (info={info}).", step="QR", condition_estimate=float("nan")
        )
    upper = np.zeros((n_col, n_col))
    n_filled = min(rows.shape[0], n_col)
    upper[:n_filled] = packed[:n_filled]
    return _upper_to_lower(upper)


def cholupdate(
    chol_factor: np.ndarray,
    vector: np.ndarray,
    *,
    weight: float = 1.0,
    step: str = "cholupdate",
) -> np.ndarray:
    """Rank-one update or downdate: ``L' L'^T = L L^T + weight * v v^T``, without forming it.

    Vectorised form of method C1 of Gill, Golub, Murray & Saunders (1974): with
    ``p = sqrt(|weight|) L^-1 v`` and ``a_j = 1 + sign(weight) * sum_{i<=j} p_i^2``,
    ``I + sign * p p^T = M D M^T`` with ``M`` unit lower triangular, ``M_ij = p_i beta_j``
    (``i > j``), ``beta_j = sign * p_j / a_j`` and ``D_jj = a_j / a_{j-1}``, so
    ``L' = L M D^(1/2)``: one triangular solve and one reverse cumulative sum, O(n^2) with no
    Python loop. For a downdate ``a_j`` is accumulated from the end, ``a_j = a_n + sum_{i>j}
    p_i^2``, so that only the margin ``a_n = 1 - |p|^2`` is subject to cancellation.

    Parameters
    ----------
    chol_factor : (n, n) array_like
        Lower-triangular ``L`` with a positive diagonal.
    vector : (n,) array_like
        ``v``, in the units of the covariance's square root.
    weight : float, default 1.0
        Positive to update, negative to downdate.
    step : str
        Name of the filter step, used in errors.

    Returns
    -------
    (n, n) ndarray
        Lower triangular ``L'`` with a positive diagonal.

    Raises
    ------
    FactorizationError
        If ``L`` is singular, or a downdate would leave a covariance that is not positive
        definite to working precision (``1 - |p|^2 <= n * eps``). ``condition_estimate`` is
        then ``cond(L L^T) / max(1 - |p|^2, 0)``.

    Examples
    --------
    >>> factor = cholupdate(np.eye(2), np.array([1.0, 1.0]))
    >>> factor.round(6).tolist()
    [[1.414214, 0.0], [0.707107, 1.224745]]
    >>> bool(np.allclose(cholupdate(factor, np.array([1.0, 1.0]), weight=-1.0), np.eye(2)))
    True
    """
    chol_factor = np.asarray(chol_factor, dtype=float)
    vector = np.asarray(vector, dtype=float)
    n_state = chol_factor.shape[0]
    if chol_factor.shape != (n_state, n_state) or vector.shape != (n_state,):
        raise ValueError(
            f"cholupdate needs a square factor (n, n) and a vector (n,); got "
            f"{chol_factor.shape} and {vector.shape}"
        )
    if weight == 0 or not np.any(vector):
        return chol_factor.copy()
    if not np.all(np.isfinite(vector)):
        raise FactorizationError(
            f"{step}: the update vector is not finite.", step=step,
            condition_estimate=float("nan"),
        )
    check_nonsingular(chol_factor, step=step, what="input")
    sign = 1.0 if weight > 0 else -1.0
    whitened = solve_triangular(chol_factor, np.sqrt(abs(weight)) * vector, lower=True)
    squares = whitened * whitened
    if sign > 0:
        accumulated = 1.0 + np.cumsum(squares)
    else:
        margin = 1.0 - squares.sum()
        if not margin > n_state * _EPS:
            raise FactorizationError(
                f"{step}: the rank-one downdate would leave a covariance that is not positive "
                f"definite (1 - |L^-1 v|^2 = {margin:.3g}). The sigma-point covariance weights "
                "imply a negative variance: use weights with a non-negative zeroth covariance "
                "weight (ScaledUnscentedTransform(alpha=1, beta=2, kappa=0)) or a less "
                "nonlinear model.",
                step=step,
                condition_estimate=(
                    condition_estimate(chol_factor) / margin if margin > 0 else float("inf")
                ),
            )
        accumulated = np.empty(n_state)
        accumulated[-1] = margin
        accumulated[:-1] = margin + np.cumsum(squares[:0:-1])[::-1]
    previous = np.empty(n_state)
    previous[0] = 1.0
    previous[1:] = accumulated[:-1]
    scale = np.sqrt(accumulated / previous)
    beta = sign * whitened / accumulated
    weighted_columns = chol_factor * whitened
    tail_sums = np.zeros_like(chol_factor)  # tail_sums[:, j] = sum_{i > j} L[:, i] p_i
    tail_sums[:, :-1] = np.cumsum(weighted_columns[:, :0:-1], axis=1)[:, ::-1]
    updated = (chol_factor + tail_sums * beta) * scale
    check_nonsingular(updated, step=step, what="updated")
    return updated
