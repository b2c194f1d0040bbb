"""Fusion of the Kalman and the optical-flow marker predictions (paper §3.3.3, eq. 9).

Both predictions are treated as unbiased Gaussian estimators of the same image point; their
optimal linear combination (the product of the two Gaussians) is

    mu* = M2 (M1 + M2)⁻¹ mu1 + M1 (M1 + M2)⁻¹ mu2
    M*  = M1 - M1 (M1 + M2)⁻¹ M1

(eq. 9). It is computed as ``K = M1 (M1 + M2)⁻¹``, ``mu* = mu1 + K (mu2 - mu1)``,
``M* = M1 - K M1`` (then symmetrised), which needs only ``M1 + M2`` to be invertible: either
covariance may be singular, even zero (a prediction that is certain wins).

**Missing values** (paper: "we treat these columns as having infinite covariance ... if an
element is missing in either measurement vector mu1 or mu2 then the combined estimate yields
the value of the other. When an element is missing in both ... it is also missing in their
combined estimate"). Here the element is a marker's image point: a point is missing from one
predictor when its ``uv`` has a NaN or its covariance a non-finite entry (``inf`` = infinite
covariance). The fused point is then the other predictor's point and covariance, unchanged;
missing from both, it is NaN. A point with only one coordinate known is treated as missing
as a whole: neither predictor produces half points.

Shapes: ``(..., N, 2)`` points in px and ``(..., N, 2, 2)`` covariances in px², with any
leading axes (cameras, frames); the two predictions broadcast against each other.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np

from batbench.errors import InputError, NumericalError

__all__ = ["FusedPrediction", "FusionSource", "fuse_predictions"]


class FusionSource(enum.IntEnum):
    """Which predictions a fused point comes from; the values of ``FusedPrediction.source``."""

    NONE = 0
    """Missing from both: the fused point is NaN."""
    KALMAN = 1
    """The Kalman prediction alone (flow missing)."""
    FLOW = 2
    """The optical-flow prediction alone (Kalman missing)."""
    BOTH = 3
    """Eq. 9 on both."""


class FusedPrediction(NamedTuple):
    """The combined prediction (eq. 9).

    Attributes
    ----------
    uv : (..., N, 2) float ndarray
        Fused mean, px; NaN where both inputs are missing.
    cov : (..., N, 2, 2) float ndarray
        Fused covariance, px² (symmetric); NaN where both inputs are missing.
    source : (..., N) int8 ndarray
        A :class:`FusionSource` per point.
    """

    uv: np.ndarray
    cov: np.ndarray
    source: np.ndarray


def _present(uv: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return np.isfinite(uv).all(axis=-1) & np.isfinite(cov).all(axis=(-2, -1))


def fuse_predictions(
    kalman_uv: np.ndarray, kalman_cov: np.ndarray, flow_uv: np.ndarray, flow_cov: np.ndarray
) -> FusedPrediction:
    """Combine the Kalman and optical-flow predictions of marker points (eq. 9).

    The operation is symmetric: swapping the two predictions gives the same result (up to
    rounding), with ``source`` KALMAN and FLOW swapped.

    Parameters
    ----------
    kalman_uv : (..., N, 2) float ndarray
        Kalman measurement prediction (mu1), px; NaN = missing.
    kalman_cov : (..., N, 2, 2) float ndarray
        Its covariance (M1), px²; non-finite = missing.
    flow_uv : (..., N, 2) float ndarray
        Optical-flow prediction (mu2), px; NaN = missing.
    flow_cov : (..., N, 2, 2) float ndarray
        Its covariance (M2), px²; non-finite = missing.

    Returns
    -------
    FusedPrediction

    Raises
    ------
    InputError
        Shapes that do not broadcast, or a present covariance that is not symmetric.
    NumericalError
        ``M1 + M2`` not positive definite for a point present in both (e.g. both
        covariances zero): the combination is undefined.

    Examples
    --------
    >>> import numpy as np
    >>> kal = np.array([[10.0, 20.0], [5.0, 5.0]]); kal_cov = np.tile(4.0 * np.eye(2), (2, 1, 1))
    >>> flo = np.array([[12.0, 20.0], [np.nan, np.nan]]); flo_cov = np.tile(np.eye(2), (2, 1, 1))
    >>> fused = fuse_predictions(kal, kal_cov, flo, flo_cov)
    >>> fused.uv.round(9).tolist(), fused.cov[0].round(9).tolist(), fused.source.tolist()
    ([[11.6, 20.0], [5.0, 5.0]], [[0.8, 0.0], [0.0, 0.8]], [3, 1])
    """
    arrays = [np.asarray(x, dtype=float) for x in (kalman_uv, flow_uv, kalman_cov, flow_cov)]
    if any(x.shape[-1:] != (2,) for x in arrays[:2]) or any(
            x.shape[-2:] != (2, 2) for x in arrays[2:]):
        raise InputError(
            "points must be (..., N, 2) px and covariances (..., N, 2, 2) px², got "
            f"{[x.shape for x in arrays]}"
        )
    try:
        lead = np.broadcast_shapes(*(x.shape[:-1] for x in arrays[:2]),
                                   *(x.shape[:-2] for x in arrays[2:]))
    except ValueError as exc:
        raise InputError(f"predictions do not broadcast: {exc}") from None
    mu1, mu2 = (np.broadcast_to(x, (*lead, 2)) for x in arrays[:2])
    m1, m2 = (np.broadcast_to(x, (*lead, 2, 2)) for x in arrays[2:])
    has1 = _present(mu1, m1)
    has2 = _present(mu2, m2)
    for name, cov, has in (("kalman_cov", m1, has1), ("flow_cov", m2, has2)):
        asym = has & ~np.isclose(cov[..., 0, 1], cov[..., 1, 0], rtol=1e-9, atol=1e-12)
        if asym.any():
            raise InputError(f"{name} is not symmetric at {np.argwhere(asym)[:3].tolist()} ...")

    both = has1 & has2
    # zero the unused entries so that the closed-form algebra below stays finite
    z1 = np.where(both[..., None], mu1, 0.0)
    z2 = np.where(both[..., None], mu2, 0.0)
    c1 = np.where(both[..., None, None], m1, 0.0)
    c2 = np.where(both[..., None, None], m2, 0.0)
    s = c1 + c2
    a, b, c = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    det = a * c - b * b
    singular = both & ~((a > 0) & (det > 0))
    if singular.any():
        raise NumericalError(
            f"kalman_cov + flow_cov is not positive definite at "
            f"{np.argwhere(singular)[:3].tolist()}: the fusion (eq. 9) is undefined; give at "
            "least one of the two predictions a positive-definite covariance"
        )
    det = np.where(both, det, 1.0)
    s_adj = np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2)  # adj(S) = det * S⁻¹
    gain = (c1 @ s_adj) / det[..., None, None]  # K = M1 S⁻¹
    mean = z1 + (gain @ (z2 - z1)[..., None])[..., 0]
    cov = c1 - gain @ c1
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))

    only1 = has1 & ~has2
    only2 = has2 & ~has1
    mean = np.where(only1[..., None], mu1, np.where(only2[..., None], mu2, mean))
    cov = np.where(only1[..., None, None], m1, np.where(only2[..., None, None], m2, cov))
    none = ~(has1 | has2)
    mean = np.where(none[..., None], np.nan, mean)
    cov = np.where(none[..., None, None], np.nan, cov)
    source = (has1.astype(np.int8) * FusionSource.KALMAN + has2.astype(np.int8) * FusionSource.FLOW)
    return FusedPrediction(uv=mean, cov=cov, source=source.astype(np.int8))
