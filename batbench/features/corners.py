"""Harris-corner refinement of predicted markers (paper §3.5) and of user clicks (§3.2, §3.6).

For each marker predicted visible in a camera, look in a window around its prediction for
Harris features, take the one nearest the prediction (Mahalanobis distance under the
predicted covariance) and report its sub-pixel location. A marker is *missing* when no
feature passes the gate, or when it cannot be told apart from another marker.

**Harris on bright dots.** Markers are small bright Gaussian-like dots, not the L- or X-shaped
corners Harris and Stephens designed for. Measured on rendered dots (sigma 1–1.5 px): the Harris
response of an isolated dot is a positive, isotropic peak *at the dot centre* (both eigenvalues
of the structure tensor equal there), so Harris detects dots well. Three things do not work:

- :func:`cv2.cornerSubPix` assumes gradients orthogonal to the lines through the corner; on a
  dot they are radial, and its estimate is off by 0.4–0.7 px (median), 1.5–3 px (95 %).
- On the raw image, a dot 1.5–5 px inside the membrane's edge has its Harris peak pushed away
  from the edge (the edge adds a large rank-one term to the structure tensor): 0.3 px median,
  1.2 px 95 % error near edges.
- Centroids are biased by the smooth shading and by the edge step under the dot (0.13 px
  median, 0.4 px 95 %, with a plane fitted to the background).

So the detector and the refinement run on the **white top-hat** of the window
(``image - opening(image)`` with a ``(2r+1)²`` square, ``r = tophat_radius``): it removes
everything wider than the square (smooth shading, the membrane and its straight edges) and
keeps the dots. Harris then finds the dots; the sub-pixel centre is the **weighted
least-squares fit of a quadratic to the log intensity** of the top-hat (a Gaussian's log is a
quadratic; weights ``intensity²``, Guo 2011) in a ``(2f+1)²`` neighbourhood of the brightest
pixel, ``f = fit_radius``. Measured on 1600 dots in 200 random scenes (noise 3 gray levels,
half of the dots 1.5–5 px inside the membrane's edge, predictions off by 1 px rms): median
0.03 px, 95th percentile 0.17 px (near the edge 0.04 / 0.25 px, elsewhere 0.02 / 0.06 px);
with noise 6 gray levels 0.06 / 0.20 px. The quadratic fit of the Harris response itself
(``subpixel="harris"``) is offered too: 0.05 / 0.19 px (noise 3), 0.09 / 0.26 px (noise 6).
``tests/test_features.py`` checks both against the 0.3 px median target.

Dots right at a membrane corner (a wing tip) are harder: the top-hat keeps part of the
corner, and 3 px inside a corner the error is 0.07 px median but 0.8 px at the 95th
percentile; membrane corners without a dot are also the only false features seen (2 % of
predictions within 10 px of an edge but 20 px from any dot).

Shapes: ``N`` markers of one image; points ``(N, 2)`` are OpenCV ``(u, v)`` px, NaN = missing;
covariances ``(N, 2, 2)`` px².
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Literal, NamedTuple

import cv2
import numpy as np

from batbench.errors import InputError

__all__ = [
    "CornerConfig",
    "CornerMeasurement",
    "CornerReason",
    "refine_click",
    "refine_markers",
]


class CornerReason(enum.IntEnum):
    """Why a marker was (not) measured; the values of ``CornerMeasurement.reason``."""

    FOUND = 0
    """A feature passed the gate."""
    OUTSIDE_IMAGE = 1
    """The prediction lies outside the image."""
    NO_FEATURE = 2
    """No feature close enough to the prediction (none in the window, or none in the gate)."""
    AMBIGUOUS = 3
    """Too close to another marker to tell apart (predictions or features)."""
    NOT_REQUESTED = 4
    """Not requested (``requested`` False or NaN prediction)."""


@dataclass(frozen=True)
class CornerConfig:
    """Options of the Harris refinement.

    Parameters
    ----------
    window_scale : float
        Half-size of the square search window, in standard deviations of the gate covariance
        ``S = cov + measurement_sigma**2 I``: ``ceil(window_scale * sqrt(lambda_max(S)))``.
    min_half_window, max_half_window : int
        Clip of that half-size, px.
    gate : float
        Mahalanobis gate: a feature ``x`` is close enough to the prediction ``m`` when
        ``(x - m)ᵀ S⁻¹ (x - m) <= gate**2`` (3 keeps 98.9 % of true features, chi-square 2 dof).
    separation_gate : float or None
        Two predictions are *ambiguous* when their ellipses ``{x : (x - m)ᵀ S⁻¹ (x - m) <=
        separation_gate**2}`` overlap along the line joining them. ``None`` uses ``gate``
        (their gates overlap).
    min_separation : float
        Px. Predictions closer than this are always ambiguous, and so are two markers whose
        refined features are closer than this (one dot claimed twice).
    measurement_sigma : float
        Standard deviation assigned to a found feature, px (the paper's user-specified
        covariance). It is also added to the predicted covariance for the gate.
    tophat_radius : int
        Half-size of the top-hat's square structuring element, px; larger than the dots'
        radius (about 3 sigma), smaller than the membrane.
    harris_block, harris_aperture, harris_k : int, int, float
        :func:`cv2.cornerHarris` ``blockSize``, ``ksize`` (Sobel) and ``k``. ``blockSize=5``
        suits dots of sigma 1–2 px (3 is 2–3 times less accurate).
    min_response : float
        Minimum Harris response of a feature, on the top-hat scaled to [0, 1] (OpenCV's
        normalisation of 8-bit images). For reference: a dot of 25 gray levels and sigma
        1–2 px gives about 1e-6, one of 100 gray levels 3e-4; noise of 4 gray levels stays
        below 3e-7.
    min_contrast : float
        Minimum height of a feature above the top-hat's median in its window, gray levels.
    subpixel : {"gaussian", "harris"}
        Sub-pixel estimate: weighted log-quadratic fit of the top-hat intensity ("gaussian"),
        or quadratic fit of the Harris response around its peak ("harris").
    fit_radius : int
        Half-size of the neighbourhood of the "gaussian" fit, px.
    """

    window_scale: float = 3.0
    min_half_window: int = 3
    max_half_window: int = 15
    gate: float = 3.0
    separation_gate: float | None = None
    min_separation: float = 3.0
    measurement_sigma: float = 0.5
    tophat_radius: int = 5
    harris_block: int = 5
    harris_aperture: int = 3
    harris_k: float = 0.04
    min_response: float = 1e-6
    min_contrast: float = 30.0
    subpixel: Literal["gaussian", "harris"] = "gaussian"
    fit_radius: int = 2

    def __post_init__(self) -> None:
        if not 1 <= self.min_half_window <= self.max_half_window:
            raise InputError(
                "CornerConfig needs 1 <= min_half_window <= max_half_window, got "
                f"{self.min_half_window}, {self.max_half_window}"
            )
        for name in ("window_scale", "gate", "measurement_sigma"):
            if not getattr(self, name) > 0:
                raise InputError(f"CornerConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.separation_gate is not None and not self.separation_gate >= 0:
            raise InputError(f"CornerConfig.separation_gate must be >= 0 or None, got "
                             f"{self.separation_gate}")
        if not (self.min_separation >= 0 and self.min_response >= 0 and self.min_contrast >= 0):
            raise InputError("CornerConfig.min_separation, min_response and min_contrast must "
                             "be >= 0")
        if self.tophat_radius < 1 or self.fit_radius < 1:
            raise InputError("CornerConfig.tophat_radius and fit_radius must be >= 1 px")
        if self.harris_block < 2 or self.harris_aperture not in (1, 3, 5, 7):
            raise InputError("CornerConfig.harris_block must be >= 2 and harris_aperture one "
                             "of 1, 3, 5, 7")
        if self.subpixel not in ("gaussian", "harris"):
            raise InputError(f"CornerConfig.subpixel must be 'gaussian' or 'harris', got "
                             f"{self.subpixel!r}")


class CornerMeasurement(NamedTuple):
    """Features measured for ``N`` markers of one image.

    Attributes
    ----------
    uv : (N, 2) float ndarray
        Sub-pixel feature locations, OpenCV px; NaN where not found.
    cov : (N, 2, 2) float ndarray
        Their covariance, ``measurement_sigma**2 * I`` px²; NaN where not found.
    found : (N,) bool ndarray
    reason : (N,) int8 ndarray
        A :class:`CornerReason` per marker.
    distance : (N,) float ndarray
        Mahalanobis distance of the feature from the prediction (``refine_markers``) or its
        distance from the click in px (``refine_click``); NaN where not found.
    """

    uv: np.ndarray
    cov: np.ndarray
    found: np.ndarray
    reason: np.ndarray
    distance: np.ndarray


# --------------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------------


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise InputError(
            f"image must be an 8-bit grayscale (H, W) uint8 array, got dtype {image.dtype} and "
            f"shape {image.shape}; convert colour frames with cv2.cvtColor(..., "
            "cv2.COLOR_BGR2GRAY)"
        )
    return image


def _inside(uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Points inside the image's pixel area [-0.5, W - 0.5) x [-0.5, H - 0.5)."""
    h, w = shape
    with np.errstate(invalid="ignore"):
        return ((uv[..., 0] >= -0.5) & (uv[..., 0] < w - 0.5)
                & (uv[..., 1] >= -0.5) & (uv[..., 1] < h - 0.5))


def mahalanobis_squared_2x2(cov: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``eᵀ cov⁻¹ e`` for symmetric positive-definite 2x2 ``cov`` (..., 2, 2), ``e`` (..., 2)."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    det = a * c - b * b
    return (c * e[..., 0] ** 2 - 2 * b * e[..., 0] * e[..., 1] + a * e[..., 1] ** 2) / det


def largest_eigenvalue_2x2(cov: np.ndarray) -> np.ndarray:
    """Largest eigenvalue ``(...)`` of symmetric 2x2 matrices ``cov`` (..., 2, 2)."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    return 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)


class _Candidates(NamedTuple):
    marker: np.ndarray  # (K,) int: row of the centres array the candidate belongs to
    uv: np.ndarray  # (K, 2) float: refined location, image px


def _candidates(image: np.ndarray, centres: np.ndarray, half: np.ndarray,
                config: CornerConfig) -> _Candidates:
    """Harris features in square windows ``|x - centre| <= half`` (per axis), refined.

    All windows are cut from the image into one (M, P, P) stack (indices clipped at the image
    border) and filtered at once as an (M * P, P) mosaic; the top-hat is cropped to what
    Harris and the fit need before Harris runs. The margins make both filters exact in each
    window, so nothing leaks from one window into its neighbour in the mosaic.
    """
    h, w = image.shape
    m = len(centres)
    if m == 0:
        return _Candidates(np.zeros(0, int), np.zeros((0, 2)))
    h_max = int(half.max())
    # Harris needs the top-hat within b px, non-maximum suppression and the fit within 1 + f
    b = config.harris_block // 2 + config.harris_aperture // 2
    ht = h_max + max(b + 1, config.fit_radius + 1) + 1  # top-hat crop, half-size
    hp = ht + 2 * config.tophat_radius  # an opening reaches 2 r px
    p, q = 2 * hp + 1, 2 * ht + 1
    centre_px = np.rint(centres).astype(int)
    offsets = np.arange(-hp, hp + 1)
    rows = centre_px[:, 1, None] + offsets  # (M, P)
    cols = centre_px[:, 0, None] + offsets
    patches = _cut_patches(image, rows, cols)
    r = config.tophat_radius
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * r + 1, 2 * r + 1))
    tophat = cv2.morphologyEx(patches.reshape(m * p, p), cv2.MORPH_TOPHAT, kernel)
    crop = slice(hp - ht, hp + ht + 1)
    tophat = tophat.reshape(m, p, p)[:, crop, crop].astype(np.float32)  # (M, Q, Q)
    rows, cols = rows[:, crop], cols[:, crop]
    response = cv2.cornerHarris(tophat.reshape(m * q, q) * np.float32(1 / 255),
                                config.harris_block, config.harris_aperture, config.harris_k)
    local_max = response >= cv2.dilate(response, np.ones((3, 3), np.uint8))
    response = response.reshape(m, q, q)
    local_max = local_max.reshape(m, q, q)

    # the window of each marker, in its crop (per axis, around the real-valued centre)
    in_u = (np.abs(cols - centres[:, 0, None]) <= half[:, None]) & (cols >= 0) & (cols <= w - 1)
    in_v = (np.abs(rows - centres[:, 1, None]) <= half[:, None]) & (rows >= 0) & (rows <= h - 1)
    window = in_v[:, :, None] & in_u[:, None, :]
    # the top-hat's floor per window (noise leaves a positive residual): its median
    middle = (q * q) // 2  # q is odd: the median is one element, found by a partial sort
    floor = np.partition(tophat.reshape(m, q * q), middle, axis=1)[:, middle]  # (M,)

    keep = window & local_max & (response >= config.min_response)
    k, kr, kc = np.nonzero(keep)
    # climb to the brightest top-hat pixel of the 3x3 neighbourhood
    d3 = np.arange(-1, 2)
    nb = tophat[k[:, None, None], kr[:, None, None] + d3[None, :, None],
                kc[:, None, None] + d3[None, None, :]].reshape(len(k), 9)
    best = np.argmax(nb, axis=1)
    pr, pc = kr + best // 3 - 1, kc + best % 3 - 1
    peak = tophat[k, pr, pc]
    strong = peak - floor[k] >= config.min_contrast
    k, kr, kc, pr, pc = k[strong], kr[strong], kc[strong], pr[strong], pc[strong]

    if config.subpixel == "gaussian":
        off, valid = _log_quadratic_peak(tophat, k, pr, pc, floor[k], config.fit_radius)
        base_r, base_c = pr, pc
    else:
        off, valid = _quadratic_peak_3(response, k, kr, kc)
        base_r, base_c = kr, kc
    uv = np.stack([cols[k, base_c] + off[:, 0], rows[k, base_r] + off[:, 1]], axis=-1)
    valid &= _inside(uv, image.shape)
    return _Candidates(k[valid], uv[valid])


def _cut_patches(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``image[rows[i], cols[i]]`` for (M, P) index rows, edge pixels repeated outside.

    Windows inside the image are sliced (a copy per window is much cheaper than fancy
    indexing the whole stack); those reaching over the border are indexed with clipping.
    """
    h, w = image.shape
    m, p = rows.shape
    patches = np.empty((m, p, p), image.dtype)
    r0, c0 = rows[:, 0], cols[:, 0]
    inside = (r0 >= 0) & (c0 >= 0) & (r0 + p <= h) & (c0 + p <= w)
    for i in np.flatnonzero(inside):
        patches[i] = image[r0[i]:r0[i] + p, c0[i]:c0[i] + p]
    edge = np.flatnonzero(~inside)
    if edge.size:
        patches[edge] = image[np.clip(rows[edge], 0, h - 1)[:, :, None],
                              np.clip(cols[edge], 0, w - 1)[:, None, :]]
    return patches


def _log_quadratic_peak(tophat, k, pr, pc, floor, radius):
    """Weighted LS fit of ``log z = a0 + a1 x + a2 y + a3 x² + a4 xy + a5 y²`` (Guo 2011).

    ``z`` is the top-hat minus its floor (clipped at 1 gray level) in a ``(2 radius + 1)²``
    neighbourhood of pixel ``(pr, pc)`` of patch ``k``; weights ``z²`` (the log's variance
    scales as 1/z²). Returns the (K, 2) offset (du, dv) of the fitted maximum and a validity
    mask (negative-definite fit, maximum within ``radius``).
    """
    d = np.arange(-radius, radius + 1)
    yy, xx = np.meshgrid(d, d, indexing="ij")
    x, y = xx.ravel().astype(float), yy.ravel().astype(float)
    z = tophat[k[:, None, None], pr[:, None, None] + d[None, :, None],
               pc[:, None, None] + d[None, None, :]].reshape(len(k), d.size**2)
    z = np.maximum(z.astype(float) - floor[:, None], 1.0)
    design = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)  # (Q, 6)
    weight = z * z
    normal = np.einsum("kq,qi,qj->kij", weight, design, design)
    rhs = np.einsum("kq,qi,kq->ki", weight, design, np.log(z))
    coef = np.linalg.solve(normal, rhs[..., None])[..., 0]  # weights > 0: normal is PD
    hxx, hxy, hyy = 2 * coef[:, 3], coef[:, 4], 2 * coef[:, 5]
    det = hxx * hyy - hxy * hxy
    with np.errstate(divide="ignore", invalid="ignore"):
        du = (-hyy * coef[:, 1] + hxy * coef[:, 2]) / det
        dv = (hxy * coef[:, 1] - hxx * coef[:, 2]) / det
    off = np.stack([du, dv], axis=-1)
    valid = (det > 0) & (hxx < 0) & (np.abs(off) <= radius).all(axis=-1)
    return off, valid


def _quadratic_peak_3(response, k, kr, kc):
    """Separable 3-point parabola through the response maximum; (K, 2) offset and validity."""
    c = response[k, kr, kc].astype(float)
    left, right = response[k, kr, kc - 1], response[k, kr, kc + 1]
    up, down = response[k, kr - 1, kc], response[k, kr + 1, kc]
    cu, cv = left - 2 * c + right, up - 2 * c + down
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.stack([0.5 * (left - right) / cu, 0.5 * (up - down) / cv], axis=-1)
    valid = (cu < 0) & (cv < 0) & (np.abs(off) <= 1).all(axis=-1)
    return off, valid


def _first_per_group(group: np.ndarray, score: np.ndarray, n: int):
    """Index of the lowest ``score`` per ``group`` value in ``range(n)``; -1 where empty."""
    order = np.lexsort((score, group))
    first = np.ones(len(order), bool)
    first[1:] = group[order][1:] != group[order][:-1]
    best = np.full(n, -1)
    best[group[order][first]] = order[first]
    return best


def _overlapping(uv: np.ndarray, gate_cov: np.ndarray | None, scale: float, min_px: float):
    """(M,) True where a point's ``scale``-sigma ellipse meets another's along their join.

    The ellipses ``{x : (x - m_i)ᵀ S_i⁻¹ (x - m_i) <= scale²}`` overlap along the unit
    direction ``n`` joining two centres when ``|m_j - m_i| <= scale (sqrt(nᵀ S_i n) +
    sqrt(nᵀ S_j n))`` (their support functions). Points closer than ``min_px`` overlap.
    """
    m = len(uv)
    if m < 2:
        return np.zeros(m, bool)
    du = uv[None, :, 0] - uv[:, None, 0]  # (M, M): from i to j
    dv = uv[None, :, 1] - uv[:, None, 1]
    dist2 = du * du + dv * dv
    if scale > 0:
        # (nᵀ S_i n) |d|² for the unit direction n = d / |d|
        a, b, c = (gate_cov[:, None, 0, 0], gate_cov[:, None, 0, 1], gate_cov[:, None, 1, 1])
        reach = np.sqrt(a * du * du + 2 * b * du * dv + c * dv * dv)  # = sqrt(nᵀ S_i n) |d|
        close = dist2 <= scale * (reach + reach.T)  # |d|² <= g (r_i + r_j) |d|
    else:
        close = np.zeros(dist2.shape, bool)
    with np.errstate(invalid="ignore"):
        close |= dist2 < min_px * min_px
    np.fill_diagonal(close, False)
    return close.any(axis=1)


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


def refine_markers(
    image: np.ndarray,
    uv: np.ndarray,
    cov: np.ndarray,
    *,
    config: CornerConfig = CornerConfig(),
    requested: np.ndarray | None = None,
) -> CornerMeasurement:
    """Measure markers at the Harris features nearest their predictions (paper §3.5).

    Parameters
    ----------
    image : (H, W) uint8 ndarray
        The frame of one camera.
    uv : (N, 2) float ndarray
        Predicted marker positions (e.g. the fused prediction of eq. 9), OpenCV px.
    cov : (N, 2, 2) float ndarray
        Their covariance, px²; sets the window size and the gate.
    config : CornerConfig
    requested : (N,) bool ndarray, optional
        Markers to measure (e.g. those predicted visible, §3.4); default all with a finite
        prediction.

    Returns
    -------
    CornerMeasurement
        ``reason`` says why a marker is missing; precedence: not requested, outside the
        image, ambiguous predictions, no feature, one feature claimed by two markers.

    Raises
    ------
    InputError
        Wrong shapes or dtype, or a requested finite prediction with a non-finite covariance.

    Examples
    --------
    >>> import numpy as np
    >>> v, u = np.mgrid[0:48, 0:48]
    >>> image = (30 + 200 * np.exp(-((u - 20.3) ** 2 + (v - 24.6) ** 2) / 2.88)).astype(np.uint8)
    >>> pred = np.array([[21.0, 24.0], [40.0, 10.0]])
    >>> m = refine_markers(image, pred, np.tile(np.eye(2), (2, 1, 1)))
    >>> np.round(m.uv[0], 1).tolist(), m.reason.tolist()
    ([20.3, 24.6], [0, 2])
    """
    image = _check_image(image)
    uv = np.asarray(uv, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2 or cov.shape != (len(uv), 2, 2):
        raise InputError(f"uv must be (N, 2) px and cov (N, 2, 2) px², got {uv.shape} and "
                         f"{cov.shape}")
    n = len(uv)
    req = np.ones(n, bool) if requested is None else np.asarray(requested, bool)
    if req.shape != (n,):
        raise InputError(f"requested must have shape ({n},), got {req.shape}")
    req = req & np.isfinite(uv).all(axis=1)
    bad_cov = req & ~np.isfinite(cov).all(axis=(1, 2))
    if bad_cov.any():
        raise InputError(f"markers {np.flatnonzero(bad_cov).tolist()} have a finite prediction "
                         "but a non-finite covariance; pass requested=False for them")

    reason = np.full(n, CornerReason.NOT_REQUESTED, dtype=np.int8)
    inside = req & _inside(uv, image.shape)
    reason[req & ~inside] = CornerReason.OUTSIDE_IMAGE
    active = np.flatnonzero(inside)
    gate_cov = cov[active] + config.measurement_sigma**2 * np.eye(2)
    symmetric = np.isclose(gate_cov[:, 0, 1], gate_cov[:, 1, 0], rtol=1e-9, atol=1e-12)
    definite = (gate_cov[:, 0, 0] > 0) & (
        gate_cov[:, 0, 0] * gate_cov[:, 1, 1] - gate_cov[:, 0, 1] * gate_cov[:, 1, 0] > 0)
    if not (symmetric & definite).all():
        bad = active[~(symmetric & definite)].tolist()
        raise InputError(f"predicted covariances of markers {bad} are not symmetric positive "
                         "semi-definite")
    half = np.clip(np.ceil(config.window_scale * np.sqrt(largest_eigenvalue_2x2(gate_cov))),
                   config.min_half_window, config.max_half_window).astype(int)

    sep = config.gate if config.separation_gate is None else config.separation_gate
    ambiguous = _overlapping(uv[active], gate_cov, sep, config.min_separation)

    cand = _candidates(image, uv[active], half, config)
    innovation = cand.uv - uv[active][cand.marker]
    d2 = mahalanobis_squared_2x2(gate_cov[cand.marker], innovation)
    gated = d2 <= config.gate**2
    best = _first_per_group(cand.marker[gated], d2[gated], len(active))
    found_sub = best >= 0
    out_uv = np.full((len(active), 2), np.nan)
    out_d = np.full(len(active), np.nan)
    out_uv[found_sub] = cand.uv[gated][best[found_sub]]
    out_d[found_sub] = np.sqrt(d2[gated][best[found_sub]])

    # one dot claimed by two markers
    shared = _overlapping(out_uv, None, 0.0, config.min_separation)
    sub_reason = np.full(len(active), CornerReason.FOUND, dtype=np.int8)
    sub_reason[shared & found_sub] = CornerReason.AMBIGUOUS
    sub_reason[~found_sub] = CornerReason.NO_FEATURE
    sub_reason[ambiguous] = CornerReason.AMBIGUOUS
    reason[active] = sub_reason
    return _measurement(n, active, out_uv, out_d, reason, config)


def _measurement(n, active, sub_uv, sub_distance, reason, config) -> CornerMeasurement:
    found = reason == CornerReason.FOUND
    uv = np.full((n, 2), np.nan)
    distance = np.full(n, np.nan)
    uv[active] = sub_uv
    distance[active] = sub_distance
    uv[~found] = np.nan
    distance[~found] = np.nan
    cov = np.where(found[:, None, None], config.measurement_sigma**2 * np.eye(2), np.nan)
    return CornerMeasurement(uv=uv, cov=cov, found=found, reason=reason, distance=distance)


def refine_click(
    image: np.ndarray, uv: np.ndarray, radius: float = 6.0, *, config: CornerConfig = CornerConfig()
) -> CornerMeasurement:
    """Snap user clicks to the nearest Harris feature within ``radius`` px.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
    uv : (2,) or (N, 2) float ndarray
        Clicked positions, OpenCV px.
    radius : float
        Search radius around each click, px (Euclidean).
    config : CornerConfig
        Detector options; the gate and separation options are not used.

    Returns
    -------
    CornerMeasurement
        Fields shaped like ``uv`` (a single click gives ``uv`` (2,), ``found`` () ...);
        ``distance`` is the snap distance in px. Clicks are not checked against each other.

    Examples
    --------
    >>> import numpy as np
    >>> v, u = np.mgrid[0:48, 0:48]
    >>> image = (30 + 200 * np.exp(-((u - 20.3) ** 2 + (v - 24.6) ** 2) / 2.88)).astype(np.uint8)
    >>> np.round(refine_click(image, [23.0, 22.0]).uv, 1).tolist()
    [20.3, 24.6]
    >>> bool(refine_click(image, [40.0, 40.0]).found)
    False
    """
    image = _check_image(image)
    uv = np.asarray(uv, dtype=float)
    if uv.shape[-1:] != (2,):
        raise InputError(f"uv must be (..., 2) px, got {uv.shape}")
    if not radius > 0:
        raise InputError(f"radius must be > 0 px, got {radius}")
    lead = uv.shape[:-1]
    flat = uv.reshape(-1, 2)
    n = len(flat)
    finite = np.isfinite(flat).all(axis=1)
    reason = np.full(n, CornerReason.NOT_REQUESTED, dtype=np.int8)
    inside = finite & _inside(flat, image.shape)
    reason[finite & ~inside] = CornerReason.OUTSIDE_IMAGE
    active = np.flatnonzero(inside)
    half = np.full(len(active), int(np.ceil(radius)))
    cand = _candidates(image, flat[active], half, config)
    dist = np.hypot(*(cand.uv - flat[active][cand.marker]).T)
    near = dist <= radius
    best = _first_per_group(cand.marker[near], dist[near], len(active))
    ok = best >= 0
    sub_uv = np.full((len(active), 2), np.nan)
    sub_d = np.full(len(active), np.nan)
    sub_uv[ok] = cand.uv[near][best[ok]]
    sub_d[ok] = dist[near][best[ok]]
    reason[active] = np.where(ok, CornerReason.FOUND, CornerReason.NO_FEATURE)
    m = _measurement(n, active, sub_uv, sub_d, reason, config)
    return CornerMeasurement(uv=m.uv.reshape(*lead, 2), cov=m.cov.reshape(*lead, 2, 2),
                             found=m.found.reshape(lead), reason=m.reason.reshape(lead),
                             distance=m.distance.reshape(lead))
