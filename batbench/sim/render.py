"""Render synthetic high-speed camera frames of an articulated model, and the truth of visibility.

For every camera the mesh (body ellipsoid, wing and tail membranes) is rasterised into a
**depth buffer** and a **triangle-id buffer** (numpy z-buffer; depth is interpolated as ``1/z``,
exact for pinhole cameras, and the projected vertices include the lens distortion, edges being
straight between them). The 8-bit image is built from these buffers:

* background: a dark backdrop at the black level (0 DN);
* surfaces: flat (per-triangle) Lambertian-ish shading, ``albedo * (ambient + (1 - ambient) *
  (|n.l| + |n.v|) / 2)`` with ``l`` a fixed light from above and ``v`` the viewing direction
  (a light near the lens, as in infrared high-speed filming); the body is brighter than the
  semi-dark membranes;
* markers: Gaussian dots (``sigma`` about 1.2 px) centred exactly on the projected marker, added
  on top of the surface, **only for visible markers**;
* sensor noise: ``N(0, read_noise^2 + signal / gain)`` DN, i.e. read noise plus shot noise that
  grows with brightness, rounded and clipped to [0, 255]. With the default read noise of
  0.15 DN most of the dark background reads exactly 0 (about 0.04% of its pixels read 1), which
  keeps lossless video small; the bat itself carries a few DN of noise.

Realistic images (:meth:`RenderConfig.realistic`, ``batbench simulate --realistic-images``)
look like a high-speed camera's instead:

* background: a lit, textured backdrop (:func:`make_appearance`: smooth texture at three
  scales, vignetting and a light gradient, sparse bright specks that a corner detector may
  take for markers), fixed per camera for the flight;
* markers: dots of varying size and contrast (per camera and marker, fixed for the flight);
* motion blur: the noise-free image is averaged over ``exposure_samples`` poses spread over
  the exposure (``exposure`` of the frame interval, centred on the frame time, so the blurred
  dot is centred on the true position; poses between frames by cubic interpolation,
  :func:`interpolate_poses`);
* sensor noise at ``bit_depth`` bits: shot + read noise, quantised by a ``bit_depth``-bit ADC
  and stored 8-bit (the top 8 bits, as an 8-bit export from the camera), so every reader of
  8-bit frames works unchanged.

Visibility, ``uv`` and the truth are those of the frame time in both modes.

Visibility is the renderer's depth test, and the truth the rest of batbench is measured
against: a marker is visible in a camera when it is in front of it, its projection falls in the
image, and the depth buffer *sampled at the marker's sub-pixel image position*
(:func:`surface_depth_at`: the same triangles and the same ``1/z`` interpolation as
:func:`rasterize`, evaluated at that point rather than at the nearest pixel centre, so the
answer does not change with the image resolution) holds no surface nearer than the marker minus
:attr:`RenderConfig.depth_tolerance`. The triangles a joint marker is a vertex of are left out
for it: the marker sits on the membranes it spans, they cannot hide it. A marker that is drawn
is drawn whole, on top of the surfaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from batbench.errors import InputError

__all__ = [
    "Appearance",
    "RenderConfig",
    "exposure_poses",
    "interpolate_poses",
    "make_appearance",
    "View",
    "RenderedFrame",
    "rasterize",
    "surface_depth_at",
    "render_view",
    "render_frame",
    "render_frames",
]


@dataclass(frozen=True)
class RenderConfig:
    """How frames look (frozen).

    Attributes
    ----------
    body_albedo, membrane_albedo, tail_albedo : float
        Surface brightness at full illumination, DN.
    ambient : float
        Fraction of the albedo seen whatever the surface orientation.
    light : (3,) tuple of float
        Direction *towards* the light, world frame (normalised internally).
    marker_amplitude : float
        Peak brightness a marker adds to the surface under it, DN.
    marker_sigma : float
        Standard deviation of the Gaussian marker dot, px.
    read_noise : float
        Sensor read noise, DN (8-bit units).
    gain : float
        Photo-electrons per DN; shot-noise variance is ``signal / gain`` DN^2. ``inf`` turns shot
        noise off.
    noise : bool
        Add sensor noise (``False`` gives the noise-free image, for tests).
    markers : bool
        Draw the markers.
    depth_tolerance : float
        Metres: a surface must be nearer than the marker by more than this to hide it.
    background_level : float
        Mean brightness of the lit background, DN (0: today's black backdrop).
    background_texture : float
        Relative standard deviation of its texture (0: flat).
    background_specks : float
        Bright specks (dust, screws, reflections) per megapixel of background.
    marker_size_range, marker_contrast_range : (float, float)
        Each marker's dot sigma and amplitude in each camera are ``marker_sigma`` and
        ``marker_amplitude`` times a factor drawn uniformly from these ranges (fixed for the
        flight); ``(1, 1)`` for identical dots.
    exposure : float
        Exposure time as a fraction of the frame interval (0.5 is a 180-degree shutter; 0 for
        an instantaneous exposure, no motion blur).
    exposure_samples : int
        Poses averaged over the exposure (1: none).
    bit_depth : int
        Bits of the camera's ADC (8 to 16); the stored image keeps its top 8 bits.
    """

    body_albedo: float = 115.0
    membrane_albedo: float = 60.0
    tail_albedo: float = 52.0
    ambient: float = 0.35
    light: tuple[float, float, float] = (0.3, 0.2, 1.0)
    marker_amplitude: float = 135.0
    marker_sigma: float = 1.2
    read_noise: float = 0.15
    gain: float = 6.0
    noise: bool = True
    markers: bool = True
    depth_tolerance: float = 1e-3
    background_level: float = 0.0
    background_texture: float = 0.0
    background_specks: float = 0.0
    marker_size_range: tuple[float, float] = (1.0, 1.0)
    marker_contrast_range: tuple[float, float] = (1.0, 1.0)
    exposure: float = 0.0
    exposure_samples: int = 1
    bit_depth: int = 8

    def __post_init__(self):
        for name in ("background_level", "background_texture", "background_specks",
                     "exposure", "read_noise", "marker_sigma", "marker_amplitude"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise InputError(f"RenderConfig.{name} must be finite and >= 0; got {value}")
        if self.exposure > 1:
            raise InputError(f"RenderConfig.exposure is a fraction of the frame interval, at "
                             f"most 1; got {self.exposure}")
        if int(self.exposure_samples) < 1:
            raise InputError(f"RenderConfig.exposure_samples must be >= 1; got "
                             f"{self.exposure_samples}")
        if not 8 <= int(self.bit_depth) <= 16:
            raise InputError(f"RenderConfig.bit_depth must be 8 to 16; got {self.bit_depth}")
        for name in ("marker_size_range", "marker_contrast_range"):
            low, high = (float(x) for x in getattr(self, name))
            if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= high):
                raise InputError(f"RenderConfig.{name} must be (low, high) with "
                                 f"0 < low <= high; got {getattr(self, name)}")
            object.__setattr__(self, name, (low, high))

    @classmethod
    def realistic(cls, **changes) -> RenderConfig:
        """Images like a high-speed camera's (see the module docstring); ``changes`` override.

        The figures: a 12-bit sensor at 15 photo-electrons per 8-bit DN (analogue gain for a
        short exposure) with 1.3 DN of read noise, so the bat's membrane carries 2-3 DN of
        noise; a backdrop at 50 DN with a 30% texture and 30 specks per megapixel; dots 0.7-1.7
        times 1.2 px and 30-100% of 135 DN; a 180-degree shutter (at 1000 frames/s and 10 Hz a
        wingtip moves about 5 mm, several pixels, during the exposure) sampled 7 times.
        """
        base = dict(read_noise=1.3, gain=15.0, background_level=50.0, background_texture=0.3,
                    background_specks=30.0, marker_size_range=(0.7, 1.7),
                    marker_contrast_range=(0.3, 1.0), exposure=0.5, exposure_samples=7,
                    bit_depth=12)
        return cls(**{**base, **changes})

    @property
    def plain(self) -> bool:
        """True for today's images: black backdrop, identical dots, no blur, 8-bit noise."""
        return (self.background_level == 0 and self.background_specks == 0
                and self.marker_size_range == (1.0, 1.0)
                and self.marker_contrast_range == (1.0, 1.0)
                and (self.exposure == 0 or self.exposure_samples == 1) and self.bit_depth == 8)


@dataclass(frozen=True)
class Appearance:
    """What stays fixed over a flight in realistic images (:func:`make_appearance`).

    Attributes
    ----------
    background : (C, H, W) float32 ndarray
        Each camera's noise-free backdrop, DN.
    marker_sigma : (C, M) ndarray
        Dot standard deviation of each marker in each camera, px.
    marker_amplitude : (C, M) ndarray
        Dot peak brightness, DN.
    """

    background: np.ndarray
    marker_sigma: np.ndarray
    marker_amplitude: np.ndarray


def make_appearance(rig, n_marker: int, *, config: RenderConfig | None = None,
                    rng=None) -> Appearance:
    """Backdrops and marker dots of a flight (deterministic in ``rng``).

    The backdrop is ``background_level`` times ``(1 + background_texture * texture)`` times a
    vignetting (``cos^4`` of the field angle, floored at 0.5) and a light gradient across the
    image (0.8 to 1.2 in a random direction), plus ``background_specks`` Gaussian specks per
    megapixel (sigma 0.7-2 px, 20-90 DN). The texture is white noise smoothed at 2, 8 and 32 px
    and normalised to unit standard deviation.

    Parameters
    ----------
    rig : CameraRig
        Cameras (their sizes and focal lengths).
    n_marker : int
    config : RenderConfig, keyword-only
    rng : numpy.random.Generator or int, keyword-only

    Returns
    -------
    Appearance
    """
    from scipy.ndimage import gaussian_filter

    config = RenderConfig() if config is None else config
    gen = np.random.default_rng(rng)
    sizes = {tuple(c.size) for c in rig}
    if len(sizes) != 1:
        raise InputError(f"make_appearance stacks the backdrops: the cameras must share one "
                         f"size; got {sorted(sizes)}")
    w, h = sizes.pop()
    backgrounds = []
    for cam in rig:
        texture = np.zeros((h, w))
        for scale, weight in ((2.0, 0.3), (8.0, 0.5), (32.0, 1.0)):
            layer = gaussian_filter(gen.standard_normal((h, w)), scale, mode="wrap")
            texture += weight * layer / max(layer.std(), 1e-12)
        texture /= max(texture.std(), 1e-12)
        v, u = np.mgrid[0:h, 0:w].astype(float)
        x = (u - cam.K[0, 2]) / cam.K[0, 0]
        y = (v - cam.K[1, 2]) / cam.K[1, 1]
        vignette = np.maximum(1.0 / (1.0 + x * x + y * y) ** 2, 0.5)
        angle = gen.uniform(0, 2 * np.pi)
        ramp = (np.cos(angle) * (u / w - 0.5) + np.sin(angle) * (v / h - 0.5))
        gradient = 1.0 + 0.4 * ramp
        backdrop = config.background_level * np.clip(
            1 + config.background_texture * texture, 0.05, None) * vignette * gradient
        n_specks = gen.poisson(config.background_specks * w * h / 1e6)
        if n_specks:
            where = gen.uniform([0, 0], [w - 1, h - 1], size=(n_specks, 2))
            for sigma, uv in zip(gen.uniform(0.7, 2.0, n_specks), where, strict=True):
                _add_markers(backdrop, uv[None], gen.uniform(20, 90), sigma)
        backgrounds.append(backdrop.astype(np.float32))
    n_cam = len(backgrounds)
    size = gen.uniform(*config.marker_size_range, size=(n_cam, n_marker))
    contrast = gen.uniform(*config.marker_contrast_range, size=(n_cam, n_marker))
    return Appearance(background=np.stack(backgrounds),
                      marker_sigma=config.marker_sigma * size,
                      marker_amplitude=config.marker_amplitude * contrast)


def interpolate_poses(q, times) -> np.ndarray:
    """Poses at fractional frame ``times (...)`` from poses ``q (F, n_q)`` at integer frames.

    Cubic spline per entry (not-a-knot; linear for fewer than 4 frames), extrapolated half a
    frame beyond the ends; the quaternion is renormalised. At 1000 frames/s and 10 Hz the cubic
    is accurate to about 1e-6 of a joint's amplitude within a frame interval.

    Returns
    -------
    (..., n_q) ndarray
    """
    from scipy.interpolate import CubicSpline, interp1d

    q = np.asarray(q, dtype=float)
    times = np.asarray(times, dtype=float)
    frames = np.arange(len(q), dtype=float)
    if len(q) == 1:
        return np.broadcast_to(q[0], (*times.shape, q.shape[1])).copy()
    if len(q) >= 4:
        out = CubicSpline(frames, q, axis=0, extrapolate=True)(times)
    else:
        out = interp1d(frames, q, axis=0, fill_value="extrapolate")(times)
    quat = out[..., 3:7]
    out[..., 3:7] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    return out


@dataclass(frozen=True)
class View:
    """One camera's rendering of one pose.

    Attributes
    ----------
    image : (H, W) uint8 ndarray
    visible : (M,) bool ndarray
        Marker visibility decided on the depth buffer.
    uv : (M, 2) ndarray
        Projected marker positions, OpenCV pixels (distortion applied).
    depth : (H, W) float32 ndarray
        Camera-frame depth of the nearest surface, metres; ``inf`` where there is none.
    triangle : (H, W) int32 ndarray
        Index of the nearest triangle, -1 where there is none.
    """

    image: np.ndarray
    visible: np.ndarray
    uv: np.ndarray
    depth: np.ndarray
    triangle: np.ndarray


@dataclass(frozen=True)
class RenderedFrame:
    """Every camera's rendering of one pose.

    Attributes
    ----------
    images : (C, H, W) uint8 ndarray
        (Cameras of one rig may differ in size only if rendered one by one: this stacks them.)
    visible : (C, M) bool ndarray
    uv : (C, M, 2) ndarray
        Projected markers, OpenCV pixels.
    """

    images: np.ndarray
    visible: np.ndarray
    uv: np.ndarray


_INSIDE_EPS = -1e-9


def _triangle_planes(uv, depth):
    """Barycentric weights and ``1/z`` of projected triangles as affine functions of (u, v).

    Parameters
    ----------
    uv : (T, 3, 2) ndarray
        Corner pixels.
    depth : (T, 3) array_like
        Corner depths, metres.

    Returns
    -------
    coef : (T, 3, 3) ndarray
        ``coef[t, k] = (a, b, c)``: barycentric weight of corner ``k`` is ``a u + b v + c``.
    zcoef : (T, 3) ndarray
        ``1/z = zcoef[t, 0] u + zcoef[t, 1] v + zcoef[t, 2]`` (exact for pinhole projection).
    ok : (T,) bool ndarray
        Triangles that can be drawn: finite corners in front of the camera, non-zero area.
    """
    depth = np.asarray(depth, dtype=float)
    ok = np.all(np.isfinite(uv), axis=(1, 2)) & np.all(depth > 0, axis=1)
    ok &= np.all(np.isfinite(depth), axis=1)
    a, b, c = uv[:, 0], uv[:, 1], uv[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok &= np.abs(area) > 1e-12
    safe = np.where(ok, area, 1.0)
    corners = (np.nan_to_num(a), np.nan_to_num(b), np.nan_to_num(c))
    coef = np.empty((len(uv), 3, 3))
    for k in range(3):
        p, q = corners[(k + 1) % 3], corners[(k + 2) % 3]
        coef[:, k, 0] = (p[:, 1] - q[:, 1]) / safe
        coef[:, k, 1] = (q[:, 0] - p[:, 0]) / safe
        coef[:, k, 2] = (p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]) / safe
    inv_depth = np.where(ok[:, None], 1.0 / np.where(ok[:, None], depth, 1.0), 0.0)
    zcoef = np.einsum("tkj,tk->tj", coef, inv_depth)
    return coef, zcoef, ok


def surface_depth_at(uv, depth, points, *, ignore=None):
    """Depth of the nearest triangle at sub-pixel image positions (a z-buffer sample).

    The same interpolation as :func:`rasterize`, evaluated exactly at ``points`` instead of at
    pixel centres, so the answer does not depend on the image resolution.

    Parameters
    ----------
    uv : (T, 3, 2) array_like
        Projected triangle corners, px.
    depth : (T, 3) array_like
        Corner depths, metres.
    points : (M, 2) array_like
        Image positions, px.
    ignore : (M, T) bool array_like, optional
        Triangles to leave out for each point (a marker's own membranes).

    Returns
    -------
    depth : (M,) ndarray
        Metres; ``inf`` where no (other) triangle covers the point.
    triangle : (M,) int ndarray
        The nearest triangle, -1 for none.
    """
    uv = np.asarray(uv, dtype=float)
    points = np.asarray(points, dtype=float)
    coef, zcoef, ok = _triangle_planes(uv, depth)
    homog = np.concatenate([points, np.ones((len(points), 1))], axis=-1)     # (M, 3)
    bary = np.einsum("tkj,mj->mtk", coef, homog)                             # (M, T, 3)
    inside = np.all(bary >= _INSIDE_EPS, axis=-1) & ok
    if ignore is not None:
        inside &= ~np.asarray(ignore, dtype=bool)
    iz = np.where(inside, homog @ zcoef.T, 0.0)                              # (M, T)
    best = np.argmax(iz, axis=1)
    top = iz[np.arange(len(points)), best]
    with np.errstate(divide="ignore"):
        found = top > 0
        return (np.where(found, 1.0 / np.where(found, top, 1.0), np.inf),
                np.where(found, best, -1))


def rasterize(uv, depth, size, *, chunk: int = 2_000_000):
    """Z-buffer rasterisation of triangles given by their projected corners.

    Parameters
    ----------
    uv : (T, 3, 2) array_like
        Corner pixels (OpenCV convention: pixel centres at integers).
    depth : (T, 3) array_like
        Camera-frame depth of the corners, metres; triangles with a corner at depth <= 0 or a
        non-finite corner are skipped.
    size : (int, int)
        Image (width, height).
    chunk : int, keyword-only
        Maximum number of candidate pixels processed at once (memory bound).

    Returns
    -------
    depth_buffer : (H, W) float32 ndarray
        Depth of the nearest triangle at each pixel centre, metres (``inf``: none). Interpolated
        as ``1/z`` linearly in the image, exact for undistorted pinhole projection.
    triangle_buffer : (H, W) int32 ndarray
        Index of that triangle, -1 where none covers the pixel centre.
    """
    w, h = int(size[0]), int(size[1])
    uv = np.asarray(uv, dtype=float)
    inv = np.full(w * h, 0.0)
    tri_buf = np.full(w * h, -1, dtype=np.int32)
    coef, zcoef, ok = _triangle_planes(uv, depth)
    u0 = np.clip(np.ceil(np.nanmin(uv[..., 0], axis=1, initial=np.inf, where=ok[:, None])), 0, w)
    u1 = np.clip(np.floor(np.nanmax(uv[..., 0], axis=1, initial=-np.inf, where=ok[:, None])),
                 -1, w - 1)
    v0 = np.clip(np.ceil(np.nanmin(uv[..., 1], axis=1, initial=np.inf, where=ok[:, None])), 0, h)
    v1 = np.clip(np.floor(np.nanmax(uv[..., 1], axis=1, initial=-np.inf, where=ok[:, None])),
                 -1, h - 1)
    bw = np.where(ok, u1 - u0 + 1, 0).clip(min=0).astype(np.int64)
    bh = np.where(ok, v1 - v0 + 1, 0).clip(min=0).astype(np.int64)
    count = bw * bh
    index = np.flatnonzero(count)
    if not index.size:
        return np.full((h, w), np.inf, np.float32), tri_buf.reshape(h, w)
    # one span of pixel centres per (triangle, row): the three edge half-planes bound u
    rows_t = np.repeat(index, bh[index])
    rows_v = v0[rows_t] + (np.arange(rows_t.size) - np.repeat(np.cumsum(bh[index]) - bh[index],
                                                                bh[index]))
    lo, hi = u0[rows_t].copy(), u1[rows_t].copy()
    empty = np.zeros(rows_t.size, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            a = coef[rows_t, k, 0]
            rest = coef[rows_t, k, 1] * rows_v + coef[rows_t, k, 2] - _INSIDE_EPS
            bound = -rest / a                          # a u + rest >= 0
            lo = np.where(a > 0, np.maximum(lo, bound), lo)
            hi = np.where(a < 0, np.minimum(hi, bound), hi)
            empty |= (a == 0) & (rest < 0)
    lo, hi = np.ceil(lo), np.floor(hi)
    span = np.where(empty, 0, hi - lo + 1).clip(min=0).astype(np.int64)
    keep = span > 0
    rows_t, rows_v, lo, span = rows_t[keep], rows_v[keep], lo[keep], span[keep]
    kept_pix, kept_inv, kept_tri = [], [], []
    bounds = np.cumsum(span)
    start = 0
    while start < span.size:
        base = bounds[start - 1] if start else 0
        stop = max(int(np.searchsorted(bounds, base + chunk, side="right")), start + 1)
        n = span[start:stop]
        t = np.repeat(rows_t[start:stop], n)
        v = np.repeat(rows_v[start:stop], n)
        u = np.repeat(lo[start:stop], n) + (np.arange(t.size) - np.repeat(np.cumsum(n) - n, n))
        iz = zcoef[t, 0] * u + zcoef[t, 1] * v + zcoef[t, 2]
        pix = v.astype(np.int64) * w + u.astype(np.int64)
        np.maximum.at(inv, pix, iz)
        kept_pix.append(pix)
        kept_inv.append(iz)
        kept_tri.append(t)
        start = stop
    pix = np.concatenate(kept_pix)
    iz = np.concatenate(kept_inv)
    tri = np.concatenate(kept_tri)
    win = iz >= inv[pix]
    tri_buf[pix[win]] = tri[win]
    depth_buf = np.full(w * h, np.inf, dtype=np.float32)
    depth_buf[pix[win]] = 1.0 / iz[win]
    return depth_buf.reshape(h, w), tri_buf.reshape(h, w)


def _triangle_shade(vertices, triangles, part, center, config: RenderConfig):
    """Flat shading ``(T,)`` DN of each triangle seen from a camera at ``center (3,)``."""
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    normal = np.cross(v1 - v0, v2 - v0)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-18)
    light = np.asarray(config.light, dtype=float)
    light = light / np.linalg.norm(light)
    view = center - (v0 + v1 + v2) / 3
    view /= np.maximum(np.linalg.norm(view, axis=-1, keepdims=True), 1e-18)
    lambert = 0.5 * (np.abs(normal @ light) + np.abs(np.einsum("tk,tk->t", normal, view)))
    albedo = np.array([config.body_albedo, config.membrane_albedo, config.tail_albedo])[part]
    return albedo * (config.ambient + (1 - config.ambient) * lambert)


def _add_markers(signal, uv, amplitude, sigma):
    """Add Gaussian dots at sub-pixel ``uv (M, 2)`` to the float image ``signal`` in place.

    ``amplitude`` (DN) and ``sigma`` (px) are scalars or ``(M,)`` arrays.
    """
    if not len(uv):
        return
    h, w = signal.shape
    amplitude = np.broadcast_to(np.asarray(amplitude, dtype=float), (len(uv),))[:, None]
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (len(uv),))[:, None]
    r = int(np.ceil(3.5 * sigma.max()))
    off = np.arange(-r, r + 1)
    du, dv = np.meshgrid(off, off)
    base = np.round(uv).astype(np.int64)
    pu = base[:, 0, None] + du.ravel()                 # (M, P)
    pv = base[:, 1, None] + dv.ravel()
    value = amplitude * np.exp(-((pu - uv[:, 0, None]) ** 2 + (pv - uv[:, 1, None]) ** 2)
                               / (2 * sigma * sigma))
    inside = (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
    np.add.at(signal.reshape(-1), (pv * w + pu)[inside], value[inside])


def _noisy_uint8(signal, rng, config: RenderConfig, region):
    """Sensor model: read + shot noise, rounded, clipped to [0, 255] (see module docstring).

    ``region`` is the (v0, v1, u0, u1) box that holds every non-zero signal pixel; outside it the
    signal is 0 and the exact clipped-Gaussian distribution of the read noise is drawn sparsely.
    """
    h, w = signal.shape
    out = np.zeros((h, w), dtype=np.uint8)
    if not config.noise:
        np.copyto(out, np.clip(np.rint(signal), 0, 255).astype(np.uint8))
        return out
    read = float(config.read_noise)
    # dark pixels: value k >= 1 with probability P(k - 0.5 <= n < k + 0.5), n ~ N(0, read^2)
    if read > 0:
        from scipy.special import ndtr

        levels = np.arange(1, 8)
        p_at_least = ndtr(-(levels - 0.5) / read)
        n_pix = h * w
        count = rng.binomial(n_pix, p_at_least[0])
        where = rng.integers(0, n_pix, size=count)
        # given >= 1, the level: successive conditional probabilities
        cond = p_at_least[1:] / p_at_least[:-1]
        value = np.ones(count, dtype=np.uint8)
        for c in cond:
            more = rng.random(count) < c
            if not more.any():
                break
            value += more
        out.reshape(-1)[where] = value
    v0, v1, u0, u1 = region
    if v1 > v0 and u1 > u0:
        s = signal[v0:v1, u0:u1]
        var = read * read + (s / config.gain if np.isfinite(config.gain) else 0.0)
        noisy = s + rng.standard_normal(s.shape, dtype=np.float32) * np.sqrt(var)
        out[v0:v1, u0:u1] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return out


def _sensor(signal, rng, config: RenderConfig) -> np.ndarray:
    """Sensor model of realistic images: shot + read noise over the whole frame, a
    ``bit_depth``-bit ADC, then the top 8 bits (rounded), as uint8 ``(H, W)``."""
    if not config.noise:
        return np.clip(np.rint(signal), 0, 255).astype(np.uint8)
    shot = signal / config.gain if np.isfinite(config.gain) else 0.0
    sd = np.sqrt(float(config.read_noise) ** 2 + shot)
    noisy = signal + rng.standard_normal(signal.shape, dtype=np.float32) * sd
    levels = float(2 ** (int(config.bit_depth) - 8))
    adc = np.clip(np.rint(noisy * levels), 0, 256 * levels - 1)
    return np.clip(np.rint(adc / levels), 0, 255).astype(np.uint8)


def _marker_visibility(vert_uv, vert_depth, triangles, marker_xyz, marker_vertex, camera,
                       config: RenderConfig):
    """Projected markers ``(M, 2)`` px and their visibility ``(M,)`` (module docstring)."""
    w, h = camera.size
    uv = camera.project(marker_xyz)
    z = camera.depth(marker_xyz)
    with np.errstate(invalid="ignore"):
        in_image = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5)
                    & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5) & (z > 0))
    own = (triangles[None, :, :] == marker_vertex[:, None, None]).any(axis=-1)     # (M, T)
    surface, _ = surface_depth_at(vert_uv[triangles], vert_depth[triangles],
                                  np.where(in_image[:, None], uv, 0.0), ignore=own)
    return uv, in_image & (z <= surface + config.depth_tolerance)


def render_view(mesh_vertices, triangles, part, marker_xyz, marker_vertex, camera, *,
                config: RenderConfig | None = None, rng=None, drawn=None) -> View:
    """Render one camera's view of one posed mesh.

    Parameters
    ----------
    mesh_vertices : (V, 3) array_like
        World vertices, metres.
    triangles : (T, 3) int array_like
    part : (T,) int array_like
        0 body, 1 wing membrane, 2 tail membrane (selects the albedo).
    marker_xyz : (M, 3) array_like
        World marker positions, metres.
    marker_vertex : (M,) int array_like
        Mesh vertex of each marker, -1 for none (body-surface markers).
    camera : Camera
    config : RenderConfig, keyword-only
    rng : numpy.random.Generator or int, keyword-only
        Noise source (required when ``config.noise``; ``None`` draws a fresh seed).
    drawn : (M,) bool array_like, keyword-only
        Markers that carry a dot on the animal (default all): a lab that digitises fewer
        landmarks paints fewer. Visibility is decided for every marker either way.

    Returns
    -------
    View
    """
    config = RenderConfig() if config is None else config
    rng = np.random.default_rng(rng)
    vertices = np.asarray(mesh_vertices, dtype=float)
    triangles = np.asarray(triangles, dtype=int)
    marker_xyz = np.asarray(marker_xyz, dtype=float)
    marker_vertex = np.asarray(marker_vertex, dtype=int)
    w, h = camera.size
    vert_uv = camera.project(vertices)
    vert_depth = camera.depth(vertices)
    depth_buf, tri_buf = rasterize(vert_uv[triangles], vert_depth[triangles], camera.size)

    # ---- visibility: the depth test at each marker's image position
    uv, visible = _marker_visibility(vert_uv, vert_depth, triangles, marker_xyz, marker_vertex,
                                     camera, config)

    # ---- image
    shade = _triangle_shade(vertices, triangles, np.asarray(part), camera.center, config)
    covered = tri_buf >= 0
    signal = np.zeros((h, w), dtype=np.float32)
    signal[covered] = shade[tri_buf[covered]]
    if config.markers:
        dots = visible if drawn is None else visible & np.asarray(drawn, dtype=bool)
        _add_markers(signal, uv[dots], config.marker_amplitude, config.marker_sigma)
    rows = np.flatnonzero(signal.any(axis=1))
    cols = np.flatnonzero(signal.any(axis=0))
    region = ((rows[0], rows[-1] + 1, cols[0], cols[-1] + 1) if rows.size else (0, 0, 0, 0))
    image = _noisy_uint8(signal, rng, config, region)
    return View(image=image, visible=visible, uv=uv, depth=depth_buf, triangle=tri_buf)


def render_frame(model, q, rig, *, config: RenderConfig | None = None, rng=None,
                 lengths=None, scale=None, marker_shift=None, drawn=None, appearance=None,
                 exposure_q=None) -> RenderedFrame:
    """Render one pose ``q (n_q,)`` of ``model`` in every camera of ``rig``.

    ``lengths`` (bone lengths, m) and ``scale`` (overall size factor) describe an animal other
    than the model's default one (so does a :meth:`~ArticulatedModel.personalised` model).
    ``marker_shift (M, 3)`` (m, world frame) moves the markers off the model's positions (skin
    sliding over the bone); ``drawn (M,)`` bool selects the markers that carry a dot.
    Realistic images (``not config.plain``) need the flight's ``appearance``
    (:func:`make_appearance`) and, for motion blur, the poses over the exposure
    ``exposure_q (S, n_q)`` (:func:`interpolate_poses`); visibility and ``uv`` are those of
    ``q``, the frame time.

    Returns
    -------
    RenderedFrame
        ``images (C, H, W)`` uint8 (every camera must have the same size), ``visible (C, M)``
        and ``uv (C, M, 2)``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (model.n_q,):
        raise InputError(f"render_frame takes one pose of shape ({model.n_q},); got {q.shape}")
    sizes = {tuple(c.size) for c in rig}
    if len(sizes) != 1:
        raise InputError(f"render_frame stacks the cameras' images: they must share one size; "
                         f"got {sorted(sizes)} (render them one by one with render_view)")
    rng = np.random.default_rng(rng)
    config = RenderConfig() if config is None else config
    if not config.plain or appearance is not None or exposure_q is not None:
        return _render_realistic(model, q, rig, config=config, rng=rng, lengths=lengths,
                                 scale=scale, marker_shift=marker_shift, drawn=drawn,
                                 appearance=appearance, exposure_q=exposure_q)
    mesh = model.mesh(q, lengths=lengths, scale=scale)
    markers = model.marker_positions(q, lengths=lengths, scale=scale)
    if marker_shift is not None:
        markers = markers + np.asarray(marker_shift, dtype=float)
    views = [render_view(mesh.vertices, mesh.triangles, mesh.part, markers, mesh.marker_vertex,
                         cam, config=config, rng=rng, drawn=drawn) for cam in rig]
    return RenderedFrame(images=np.stack([v.image for v in views]),
                         visible=np.stack([v.visible for v in views]),
                         uv=np.stack([v.uv for v in views]))


def _render_realistic(model, q, rig, *, config, rng, lengths, scale, marker_shift, drawn,
                      appearance, exposure_q) -> RenderedFrame:
    """:func:`render_frame` for realistic images: backdrop, varied dots, blur, ADC noise."""
    if appearance is None:
        raise InputError("realistic images need the flight's Appearance (make_appearance): "
                         "backdrops and dots stay fixed over a flight")
    n_marker = model.n_marker
    if appearance.marker_sigma.shape != (len(rig), n_marker):
        raise InputError(f"appearance is for {appearance.marker_sigma.shape} (camera, marker); "
                         f"this rig and model need {(len(rig), n_marker)}")
    shift = 0.0 if marker_shift is None else np.asarray(marker_shift, dtype=float)
    drawn = np.ones(n_marker, bool) if drawn is None else np.asarray(drawn, dtype=bool)
    mesh = model.mesh(q, lengths=lengths, scale=scale)
    markers = model.marker_positions(q, lengths=lengths, scale=scale) + shift
    poses = q[None] if exposure_q is None else np.asarray(exposure_q, dtype=float)
    sub_meshes = [model.mesh(p, lengths=lengths, scale=scale) for p in poses]
    sub_markers = model.marker_positions(poses, lengths=lengths, scale=scale) + shift
    tris, part = mesh.triangles, np.asarray(mesh.part)
    images, visible, uvs = [], [], []
    for k, cam in enumerate(rig):
        uv, vis = _marker_visibility(cam.project(mesh.vertices), cam.depth(mesh.vertices), tris,
                                     markers, mesh.marker_vertex, cam, config)
        # a marker visible at the frame time is drawn over the whole exposure (the dot is on
        # top of the surfaces in either case; a dot emerging mid-exposure is not modelled)
        dots = vis & drawn
        total = np.zeros(appearance.background.shape[1:], dtype=np.float32)
        for sub, sub_xyz in zip(sub_meshes, sub_markers, strict=True):
            _, tri_buf = rasterize(cam.project(sub.vertices)[tris], cam.depth(sub.vertices)[tris],
                                   cam.size)
            signal = appearance.background[k].copy()
            covered = tri_buf >= 0
            shade = _triangle_shade(sub.vertices, tris, part, cam.center, config)
            signal[covered] = shade[tri_buf[covered]]
            if config.markers:
                _add_markers(signal, cam.project(sub_xyz)[dots],
                             appearance.marker_amplitude[k, dots],
                             appearance.marker_sigma[k, dots])
            total += signal
        images.append(_sensor(total / len(poses), rng, config))
        visible.append(vis)
        uvs.append(uv)
    return RenderedFrame(images=np.stack(images), visible=np.stack(visible), uv=np.stack(uvs))


def exposure_poses(q, config: RenderConfig) -> np.ndarray | None:
    """Poses ``(F, S, n_q)`` over each frame's exposure (None without motion blur).

    ``S = config.exposure_samples`` poses evenly spread over ``config.exposure`` frame
    intervals centred on each frame time (:func:`interpolate_poses`).
    """
    n = int(config.exposure_samples)
    if config.exposure == 0 or n == 1:
        return None
    q = np.asarray(q, dtype=float)
    offsets = (np.arange(n) / (n - 1) - 0.5) * config.exposure
    return interpolate_poses(q, np.arange(len(q))[:, None] + offsets)


def render_frames(model, q, rig, *, config: RenderConfig | None = None, rng=None, lengths=None,
                  scale=None, marker_shift=None, drawn=None, appearance=None):
    """Render poses ``q (F, n_q)`` one frame at a time (a generator of :class:`RenderedFrame`).

    Frames are produced lazily so a long sequence never sits in memory; the noise of frame
    ``f`` comes from its own generator spawned from ``rng``, so any frame can be re-rendered
    alone (``render_frame(model, q[f], rig, rng=frame_generators(rng, F)[f])``).
    ``marker_shift (F, M, 3)`` m, ``drawn (M,)`` and ``appearance``: see
    :func:`render_frame`; the poses over each exposure come from :func:`exposure_poses`.
    """
    q = np.asarray(q, dtype=float)
    config = RenderConfig() if config is None else config
    sub = exposure_poses(q, config)
    for f, gen in enumerate(frame_generators(rng, len(q))):
        yield render_frame(model, q[f], rig, config=config, rng=gen, lengths=lengths,
                           scale=scale, drawn=drawn, appearance=appearance,
                           exposure_q=None if sub is None else sub[f],
                           marker_shift=None if marker_shift is None else marker_shift[f])


def frame_generators(rng, n_frames: int) -> list[np.random.Generator]:
    """One independent generator per frame.

    ``rng`` may be a seed (int), a ``numpy.random.SeedSequence`` or ``None`` (fresh entropy):
    frame ``f`` then draws from the child ``f`` of that seed sequence, computed without changing
    it, so the same seed always gives the same frames. A ``Generator`` is spawned from (which
    advances it).
    """
    n_frames = int(n_frames)
    if isinstance(rng, np.random.Generator):
        return list(rng.spawn(n_frames))
    root = rng if isinstance(rng, np.random.SeedSequence) else np.random.SeedSequence(rng)
    return [np.random.default_rng(np.random.SeedSequence(root.entropy,
                                                         spawn_key=(*root.spawn_key, f)))
            for f in range(n_frames)]
