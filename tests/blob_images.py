"""Synthetic marker images with known truth, for the features tests.

A scene is a dark, noisy background, a shaded "membrane" (a convex polygon with smooth
intensity shading and a slightly blurred edge) and bright Gaussian marker dots. Everything is
analytic, so a scene can be rendered after an exact sub-pixel affine motion: the truth of the
optical flow is the motion itself.

Pixel convention: OpenCV — u is the column, v the row, pixel centres at integers, 0-based.
Marker dots are integrated over the pixel area (erf), so their centre is unbiased.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import erf, ndtr

__all__ = ["Scene", "random_scene", "render", "signed_edge_distance"]


@dataclass(frozen=True)
class Scene:
    """An analytic marker scene in image coordinates (px).

    Parameters
    ----------
    shape : (H, W)
        Image size in pixels.
    markers : (N, 2) float
        True marker centres (u, v), px.
    peaks : (N,) float
        Peak intensity of each dot *on top of* what lies below it, gray levels.
    sigmas : (N,) float
        Gaussian standard deviation of each dot, px.
    polygon_normals, polygon_offsets : (E, 2), (E,)
        The membrane is ``{x : n_e . x - c_e >= 0 for all e}`` (unit inward normals).
    shading : (6,)
        Membrane intensity ``a + b u + c v + d sin(u / e + f)``, coefficients (a, b, c, d, e, f).
    background : float
        Mean background intensity, gray levels.
    edge_sigma : float
        Blur of the membrane edge, px.
    """

    shape: tuple[int, int]
    markers: np.ndarray
    peaks: np.ndarray
    sigmas: np.ndarray
    polygon_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    polygon_offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shading: tuple[float, ...] = (110.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    background: float = 15.0
    edge_sigma: float = 0.7


def _polygon(center, radius, n_edge, rng):
    angles = np.sort(rng.uniform(0, 2 * np.pi, n_edge))
    normals = -np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # inward
    offsets = normals @ np.asarray(center, float) - radius * rng.uniform(0.7, 1.0, n_edge)
    return normals, offsets


def _signed_distance(normals, offsets, uv):
    """Approximate signed distance (px, positive inside) to a convex polygon."""
    if len(offsets) == 0:
        return np.full(uv.shape[:-1], np.inf)
    return np.min(uv @ normals.T - offsets, axis=-1)


def _edge_points(normals, offsets, n, distance, rng, shape):
    """Candidate points inside the polygon at ``distance`` (n,) px from a random edge."""
    h, w = shape
    edge = rng.integers(0, len(offsets), n)
    nrm, off = normals[edge], offsets[edge]
    tangent = np.stack([-nrm[:, 1], nrm[:, 0]], axis=-1)
    centre = np.array([w / 2, h / 2])
    foot = centre - ((nrm @ centre) - off)[:, None] * nrm
    slide = rng.uniform(-0.5, 0.5, n)[:, None] * min(h, w) * tangent
    return foot + slide + distance[:, None] * nrm


def random_scene(shape, n_marker, *, rng, membrane=True, sigma=(1.0, 1.5), peak=(200, 255),
                 margin=10.0, min_distance=12.0, edge_fraction=0.0, edge_distance=(1.5, 5.0),
                 vertex_distance=8.0) -> Scene:
    """A random scene: a shaded membrane and ``n_marker`` dots at random sub-pixel positions.

    Dots are kept ``min_distance`` px apart and ``margin`` px from the image border. A fraction
    ``edge_fraction`` of them lies inside the membrane at ``edge_distance`` px (uniform range)
    from its edge, and at least ``vertex_distance`` px from any polygon vertex (its corners).
    ``peak`` is the total intensity at the dot centre (dot + what lies below it).
    """
    rng = np.random.default_rng(rng)
    h, w = shape
    if membrane:
        normals, offsets = _polygon((w / 2, h / 2), 0.42 * min(h, w), int(rng.integers(5, 8)), rng)
        shading = (rng.uniform(80, 130), rng.uniform(-0.08, 0.08) * 256 / w,
                   rng.uniform(-0.08, 0.08) * 256 / h, rng.uniform(5, 15),
                   rng.uniform(10, 30), rng.uniform(0, 6))
        # polygon vertices: intersections of consecutive edge lines
        nxt = np.roll(np.arange(len(offsets)), -1)
        vertices = np.linalg.solve(np.stack([normals, normals[nxt]], axis=1),
                                   np.stack([offsets, offsets[nxt]], axis=1)[..., None])[..., 0]
    else:
        normals, offsets = np.zeros((0, 2)), np.zeros(0)
        shading = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
        vertices = np.zeros((0, 2))
        edge_fraction = 0.0
    n_edge = int(round(edge_fraction * n_marker))
    pts: list[np.ndarray] = []
    lo, hi = np.array([margin, margin]), np.array([w - 1 - margin, h - 1 - margin])
    for _ in range(100_000):  # rejection sampling; a test helper, not library code
        if len(pts) == n_marker:
            break
        if len(pts) < n_edge:
            cand = _edge_points(normals, offsets, 1, rng.uniform(*edge_distance, 1), rng, shape)[0]
            d = _signed_distance(normals, offsets, cand)
            if d < edge_distance[0] - 1e-9 or (
                    len(vertices) and np.hypot(*(vertices - cand).T).min() < vertex_distance):
                continue
        else:
            cand = rng.uniform(lo, hi)
        if not ((cand >= lo).all() and (cand <= hi).all()):
            continue
        if all(np.hypot(*(cand - p)) >= min_distance for p in pts):
            pts.append(cand)
    if len(pts) < n_marker:
        raise RuntimeError("could not place the markers; lower n_marker or min_distance")
    markers = np.array(pts).reshape(n_marker, 2)
    scene = Scene(shape=(h, w), markers=markers, peaks=np.zeros(n_marker),
                  sigmas=rng.uniform(*sigma, n_marker), polygon_normals=normals,
                  polygon_offsets=offsets, shading=shading)
    under = _base(scene, markers)
    total = rng.uniform(*peak, n_marker)
    return _replace(scene, peaks=np.maximum(total - under, 40.0))


def signed_edge_distance(scene: Scene, uv):
    """Approximate signed distance (px, positive inside) of points ``uv`` to the membrane edge."""
    return _signed_distance(scene.polygon_normals, scene.polygon_offsets, np.asarray(uv, float))


def _replace(scene, **kw):
    from dataclasses import replace

    return replace(scene, **kw)


def _base(scene: Scene, uv):
    """Noise-free background + membrane intensity at points ``uv`` (..., 2)."""
    a, b, c, d, e, f = scene.shading
    u, v = uv[..., 0], uv[..., 1]
    shade = a + b * u + c * v + d * np.sin(u / e + f)
    dist = _signed_distance(scene.polygon_normals, scene.polygon_offsets, uv)
    inside = ndtr(dist / scene.edge_sigma) if np.isfinite(dist).all() else np.zeros_like(u)
    return scene.background + inside * (shade - scene.background) * (len(scene.polygon_offsets) > 0)


def render(scene: Scene, *, rng, noise=2.5, affine=None, drop=None, dtype=np.uint8):
    """Render the scene, optionally after an affine motion.

    Parameters
    ----------
    scene : Scene
    rng : numpy.random.Generator or seed
        Pixel noise.
    noise : float
        Standard deviation of the additive Gaussian pixel noise, gray levels.
    affine : (2, 3) array, optional
        Motion ``x' = A x + t`` applied to everything (membrane and dots). The dots keep
        their shape (isotropic), their centres move exactly to ``A m + t``.
    drop : (N,) bool, optional
        Dots not painted (occluded).

    Returns
    -------
    image : (H, W) uint8
    markers : (N, 2) float
        True dot centres after the motion, px.
    """
    rng = np.random.default_rng(rng)
    h, w = scene.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    pix = np.stack([uu, vv], axis=-1)
    markers = scene.markers
    if affine is not None:
        affine = np.asarray(affine, float)
        lin, t = affine[:, :2], affine[:, 2]
        # the background at x' is the original scene at A^-1 (x' - t)
        src = (pix - t) @ np.linalg.inv(lin).T
        markers = markers @ lin.T + t
    else:
        src = pix
    image = _base(scene, src)
    keep = np.ones(len(markers), bool) if drop is None else ~np.asarray(drop, bool)
    for (mu, mv), amp, s in zip(markers[keep], scene.peaks[keep], scene.sigmas[keep], strict=True):
        r = int(np.ceil(5 * s)) + 1
        u0, u1 = max(int(mu) - r, 0), min(int(mu) + r + 1, w)
        v0, v1 = max(int(mv) - r, 0), min(int(mv) + r + 1, h)
        if u0 >= u1 or v0 >= v1:
            continue
        cu = np.arange(u0, u1) - mu
        cv = np.arange(v0, v1) - mv
        k = np.sqrt(2.0) * s
        gu = 0.5 * (erf((cu + 0.5) / k) - erf((cu - 0.5) / k))
        gv = 0.5 * (erf((cv + 0.5) / k) - erf((cv - 0.5) / k))
        norm = erf(0.5 / k) ** 2  # so that a centred dot has height ``amp``
        image[v0:v1, u0:u1] += amp * np.outer(gv, gu) / norm
    image = image + rng.normal(0.0, noise, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(dtype), markers
