"""Wingbeats and their kinematic parameters, each with a standard deviation from the posterior.

**Definitions.** They follow the standard set for bats of Riskin et al. (2008, "Quantifying the
complexity of bat wing kinematics", J. Theor. Biol. 254:604-615; the issue cites it as J. Exp.
Biol.) and Riskin et al. (2010, "The effect of body size on the wing movements of pteropodid
bats", J. Exp. Biol. 213:4110-4122), with the span ratio of Hubel et al. (2010, J. Exp. Biol.
213:3427-3440). Everything is measured in the **body frame** (x forward along the body axis, y to
the bat's left, z dorsal; DESIGN.md), one wing at a time, from the skeleton's points (the
shoulder and the landmark, by default the third digit's tip, or the wrist) computed from the
track's joint angles with the animal's bone lengths and size factor:

* **elevation** ``e(t)``: the angle of the shoulder-to-landmark vector above the body's x-y
  plane;
* **top / bottom of the stroke**: the local maxima / minima of ``e`` (a downstroke runs from a
  top to the next bottom, the upstroke from there to the next top); a **wingbeat** runs from one
  top to the next. Event times are sub-frame: the vertex of the parabola through the
  elevations of the extreme frame and its two neighbours, ``t* = t_k + dt (e_+ - e_-) /
  (2 (2 e_k - e_+ - e_-))`` (the simulator's truth the same way); for a track without the
  smoother's cross-covariance, the zero of ``de/dt`` near the extreme frame, ``t* = t_k -
  de/dt(t_k) / (d2e/dt2)``, with ``de/dt`` from the state's joint rates;
* **frequency** ``1 / (t_top,next - t_top)`` (Hz); **downstroke ratio** ``(t_bottom - t_top) /
  (t_top,next - t_top)``;
* **stroke amplitude**: the angle (degrees) between the shoulder-to-landmark vectors at the top
  and at the bottom of the stroke;
* **stroke plane angle**: in the body's sagittal (x-z) plane, the angle (degrees) between the
  body's forward axis and the line from the landmark at the top to the landmark at the bottom
  (90 = a stroke straight down, perpendicular to the body; below 90 the wing sweeps forward as it
  descends);
* **span ratio**: the shoulder-to-landmark distance at mid-upstroke over that at
  mid-downstroke (the half-span of one wing; 1 = the wing is not folded in the upstroke);
* **wingtip path**: the landmark relative to the shoulder, body frame, metres, at ``n_phase``
  phases of the wingbeat (0 = top, time-linear phase);
* **joint angles**: mean and range (max - min) of chosen joint angles over the wingbeat, degrees.

**Uncertainty.** Each tracked frame has a Gaussian posterior marginal (``state_mean``,
``chol_cov``: the smoothed marginal for a smoothed track). A track smoothed with
``batbench track --smooth --cross-cov`` also has the smoother's lag-one cross-covariance
(``cross_cov``), which makes the smoothed frames' joint posterior known: a top or bottom is
then timed from the poses of its three frames with their joint covariance (the frames' errors
move together, so the slope ``e_+ - e_-`` is far better known than either frame). Without it
the time comes from the extreme frame's joint rates, and its sigma from the rates' smoothed
marginal, which is about twice the rates' real error (rms z 0.5 on the simulated flights
against 0.9 for the poses: the constant-velocity model's white acceleration noise, with the
prior's margin, says the rates are less known than they are for the smooth periodic
wingbeat), so frequency and downstroke-ratio sigmas are then 1.7 times too cautious. The
successive tops' errors are nearly independent (correlation -0.2 over 50 wingbeats), so
taking them as independent is not what makes the difference. Stage one propagates the
marginal of each *event* (the three frames of a top or bottom jointly, or the one event frame;
the mid-strokes) through the event's quantities (time, landmark vector, half-span and its
rate) with sigma points ``m +- c L_i`` (``c = sqrt(3)``; the mean with
the unscented weights, the covariance by first- and second-order central differences, which is
positive semi-definite and exact for linear maps: the second-order divided difference of
Norgaard, Poulsen & Ravn 2000, Automatica 36:1627). Stage two propagates the events' Gaussians,
taken as independent of one another (they are 10-60 frames apart, longer than the filter's
error correlation), through each parameter with the same scheme. The joint-angle mean's
standard deviation takes the frames' errors as fully correlated over the wingbeat (the cautious
bound: the mean of the frames' std); the range's, the two extreme frames as independent.
``method="monte_carlo"`` draws samples of the same event marginals instead of sigma points
(the check of the sigma-point scheme; ``tests/test_analysis.py``).

A frame that was not tracked (NaN) is a **gap**. The segmentation runs on the elevation with
gaps of up to ``max_gap`` frames bridged linearly; a wingbeat whose top, bottom or next top
falls in or next to a gap is dropped (its events cannot be located), the rest are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy.signal import find_peaks

from batbench.errors import InputError

__all__ = ["WingbeatConfig", "wingbeats", "phase_average", "elevation"]

SIDES = ("left", "right")
#: a smoothed track's lag-one cross-covariance ``Cov(x_k, x_{k+1})`` (frame, state, state_col)
CROSS_COV = "cross_cov"
_POINTS = ("shoulder", "wrist", "d3_tip")


@dataclass(frozen=True)
class WingbeatConfig:
    """Choices of the wingbeat analysis.

    Attributes
    ----------
    landmark : {"d3_tip", "wrist", "d4_tip", "d5_tip"}
        Skeleton point whose elevation segments the wingbeats (the wingtip by default; the
        wrist where the wingtip is poorly tracked).
    angles : tuple of str
        Side-free joint-angle names whose mean and range are reported per wingbeat.
    max_gap : int
        Longest gap (frames) bridged for the segmentation.
    min_prominence_deg : float
        A top must rise this much above the neighbouring bottoms (rejects jitter).
    n_phase : int
        Phases of the wingtip path and of :func:`phase_average`.
    method : {"sigma", "monte_carlo"}
    n_samples : int
        Samples per event frame for ``method="monte_carlo"``.
    """

    landmark: str = "d3_tip"
    angles: tuple[str, ...] = ("shoulder_elevation", "elbow_flexion", "wrist_flexion")
    max_gap: int = 5
    min_prominence_deg: float = 10.0
    n_phase: int = 50
    method: str = "sigma"
    n_samples: int = 2000

    def __post_init__(self):
        if self.method not in ("sigma", "monte_carlo"):
            raise InputError(f"WingbeatConfig.method must be 'sigma' or 'monte_carlo', got "
                             f"{self.method!r}")


# ------------------------------------------------------------------------------ geometry
class _Geometry:
    """Body-frame skeleton points of one side from states (poses, rates, size factor)."""

    def __init__(self, ds: xr.Dataset, side: str, landmark: str):
        from batbench.model import load

        self.model = load(ds.attrs.get("model", "bat52"))
        dofs = [str(d) for d in ds["dof"].values]
        if dofs != list(self.model.dof_names):
            raise InputError("the track's dof do not match its model's; analyse tracks of the "
                             "model named in their 'model' attribute")
        self.n_q = len(dofs)
        self.lengths = (np.asarray(ds["segment_length"].values, float)
                        if "segment_length" in ds else None)
        _, names = self.model.points_body(self.model.neutral())
        wanted = [(side, "shoulder"), (side, landmark)]
        missing = [w for w in wanted if w not in names]
        if missing:
            raise InputError(f"the model has no skeleton point {missing[0][1]!r}; landmarks are "
                             + ", ".join(sorted({n for s, n in names if s == side})))
        self.rows = [names.index(w) for w in wanted]
        if "state" in ds.coords:
            states = [str(s) for s in ds["state"].values]
            self.scale_index = states.index("scale") if "scale" in states else None
            self.velocity = np.array([states.index(f"d_{d}") for d in dofs])
        else:
            self.scale_index, self.velocity = None, None

    def relative(self, q, scale):
        """Landmark minus shoulder, body frame ``(..., 3)`` m."""
        pts, _ = self.model.points_body(q, lengths=self.lengths, scale=scale)
        return pts[..., self.rows[1], :] - pts[..., self.rows[0], :]

    def of_states(self, x):
        """``r (..., 3)`` and its rate ``dr/dt (..., 3)`` from filter states ``(..., n_state)``."""
        q = x[..., :self.n_q]
        v = x[..., self.velocity]
        scale = None if self.scale_index is None else x[..., self.scale_index]
        h = 1e-4                                  # s: central difference along the joint rates
        r = self.relative(q, scale)
        rate = (self.relative(q + h * v, scale) - self.relative(q - h * v, scale)) / (2 * h)
        return r, rate


def _elev(r):
    return np.arctan2(r[..., 2], np.hypot(r[..., 0], r[..., 1]))


def _elev_rate(r, rate):
    horizontal = np.hypot(r[..., 0], r[..., 1])
    d_horizontal = (r[..., 0] * rate[..., 0] + r[..., 1] * rate[..., 1]) / horizontal
    return (rate[..., 2] * horizontal - r[..., 2] * d_horizontal) / (horizontal**2 + r[..., 2]**2)


def elevation(ds: xr.Dataset, side: str = "left", landmark: str = "d3_tip") -> np.ndarray:
    """Elevation (rad) of the landmark above the body's x-y plane, seen from the shoulder.

    Returns
    -------
    (n_frame,) ndarray
        NaN at frames not tracked.
    """
    geo = _Geometry(ds, side, landmark)
    q = ds["q"].transpose("frame", "dof").values
    scale = None
    if geo.scale_index is not None:
        scale = ds["state_mean"].transpose("frame", "state").values[:, geo.scale_index]
    elif "animal_scale" in ds.attrs:
        scale = np.full(len(q), float(ds.attrs["animal_scale"]))
    return _elev(geo.relative(q, scale))


# ------------------------------------------------------------------------------ propagation
_C = np.sqrt(3.0)


def _sigma_stats(f, mean, chol):
    """Mean and covariance of ``f(x)`` for ``x ~ N(mean, chol chol^T)`` by sigma points.

    ``f`` maps ``(..., n) -> (..., m)``. Mean with the unscented weights, covariance by first-
    and second-order central differences (always PSD; exact for linear ``f``).
    """
    n = mean.shape[-1]
    offsets = _C * chol.T                                   # (n, n): row i is c L[:, i]
    points = np.concatenate([mean[None], mean + offsets, mean - offsets])
    y = f(points)
    y0, yp, ym = y[0], y[1:n + 1], y[n + 1:]
    w = 1.0 / (2 * _C**2)     # the mean and both covariance terms: Norgaard et al. 2000, DD2
    mean_y = (1 - n / _C**2) * y0 + w * (yp.sum(0) + ym.sum(0))
    d = (yp - ym) / (2 * _C)
    d2 = (yp + ym - 2 * y0) * np.sqrt(_C**2 - 1) / (2 * _C**2)
    return mean_y, d.T @ d + d2.T @ d2


def _sample_stats(f, mean, chol, rng, n_samples):
    z = rng.standard_normal((n_samples, mean.size))
    return f(mean + z @ chol.T)


def _reduced_chol(chol_full, idx):
    """A lower factor of the marginal covariance of the entries ``idx`` (QR, no P formed)."""
    r = np.linalg.qr(chol_full[idx, :].T, mode="r")
    return r.T


@dataclass
class _Event:
    frame: int
    kind: str              # "top", "bottom", "mid"
    mean: np.ndarray       # event quantities: [t, r_x, r_y, r_z] or [span]
    cov: np.ndarray
    samples: np.ndarray | None = None


# ------------------------------------------------------------------------------ segmentation
def _bridge(y, max_gap):
    """``y`` with NaN runs of at most ``max_gap`` frames filled linearly (others stay NaN)."""
    y = np.array(y, float)
    bad = ~np.isfinite(y)
    if not bad.any() or bad.all():
        return y
    idx = np.arange(y.size)
    filled = np.interp(idx, idx[~bad], y[~bad])
    runs = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    for a, b in zip(runs[::2], runs[1::2], strict=True):
        if b - a <= max_gap and a > 0 and b < y.size:
            y[a:b] = filled[a:b]
    return y


def _period_frames(e):
    """Dominant period (frames) of the elevation by its autocorrelation (NaN-robust)."""
    x = np.where(np.isfinite(e), e - np.nanmean(e), 0.0)
    n = x.size
    spec = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(spec * np.conj(spec))[:n]
    ok = np.where(np.isfinite(e), 1.0, 0.0)
    norm = np.fft.irfft(np.abs(np.fft.rfft(ok, 2 * n)) ** 2)[:n]
    ac = ac / np.maximum(norm, 1.0)
    # the first peak of the autocorrelation after its first zero crossing
    neg = np.flatnonzero(ac < 0)
    if neg.size == 0:
        return None
    start = neg[0]
    peaks, _ = find_peaks(ac[start:int(0.8 * n)])
    return int(start + peaks[0]) if peaks.size else None


def _extremes(e, config):
    """Frames of the tops and bottoms of the stroke from the bridged elevation (radians)."""
    bridged = _bridge(e, config.max_gap)
    finite = np.isfinite(bridged)
    if finite.sum() < 10:
        return np.array([], int), np.array([], int)
    period = _period_frames(bridged)
    distance = max(3, int(0.6 * period)) if period else 3
    filled = np.where(finite, bridged, np.nanmin(bridged))
    prom = np.radians(config.min_prominence_deg)
    tops, _ = find_peaks(filled, distance=distance, prominence=prom)
    bottoms = []
    for a, b in zip(tops[:-1], tops[1:], strict=True):
        seg = bridged[a:b + 1]
        bottoms.append(a + int(np.nanargmin(seg)) if np.isfinite(seg).any() else -1)
    return tops, np.array(bottoms, int)


# ------------------------------------------------------------------------------ the analysis
def _posterior(ds):
    """Per-frame state means, lower factors and lag-one cross-covariances (None when the track
    has none), or None for a truth file (no posterior)."""
    if "state_mean" not in ds or "chol_cov" not in ds:
        return None
    cross = (ds[CROSS_COV].transpose("frame", "state", "state_col").values
             if CROSS_COV in ds else None)
    return (ds["state_mean"].transpose("frame", "state").values,
            ds["chol_cov"].transpose("frame", "state", "state_col").values, cross)


def _three_frame_cov(chol, cross, k, idx):
    """Joint covariance of the entries ``idx`` of the states at frames ``k-1, k, k+1``.

    The smoothed posterior of a linear-Gaussian state-space model is a Gauss-Markov chain:
    ``x_{k-1} = m + G_{k-1} (x_k - m') + w`` with ``w`` independent of ``x_k .. x_n``, so with
    the lag-one cross-covariances ``C_j = Cov(x_j, x_{j+1})`` the lag-two one is
    ``Cov(x_{k-1}, x_{k+1}) = C_{k-1} P_k^{-1} C_k`` (the RTS smoother's gain is
    ``G_{k-1} = C_{k-1} P_k^{-1}``). Returns None where a cross-covariance is missing (the
    first or last frame of a smoothed piece).
    """
    c0, c1 = cross[k - 1], cross[k]
    if not (np.isfinite(c0).all() and np.isfinite(c1).all()):
        return None
    P = [chol[j] @ chol[j].T for j in (k - 1, k, k + 1)]
    # C_{k-1} P_k^{-1} C_k with P_k = L L^T: two triangular solves, no inverse formed
    left = np.linalg.solve(chol[k], c0.T)                 # L^-1 C_{k-1}^T
    right = np.linalg.solve(chol[k], c1)                  # L^-1 C_k
    c02 = left.T @ right
    ix = np.ix_(idx, idx)
    blocks = [[P[0][ix], c0[ix], c02[ix]],
              [c0[ix].T, P[1][ix], c1[ix]],
              [c02[ix].T, c1[ix].T, P[2][ix]]]
    cov = np.block(blocks)
    return 0.5 * (cov + cov.T)


def _truth_states(ds, geo):
    """States ``[q, scale, dq/dt]`` of a truth file (rates by central differences)."""
    q = ds["q"].transpose("frame", "dof").values
    fps = float(ds.attrs["fps"])
    v = np.gradient(q, 1.0 / fps, axis=0)
    scale = np.full((len(q), 1), float(ds.attrs.get("animal_scale", 1.0)))
    geo.scale_index, geo.velocity = geo.n_q, geo.n_q + 1 + np.arange(geo.n_q)
    return np.concatenate([q, scale, v], axis=1)


def _side_indices(ds, side, geo):
    """State entries that move the side's points: its joints, their rates, the size factor."""
    dofs = [str(d) for d in ds["dof"].values]
    joints = [k for k, d in enumerate(dofs) if d.startswith(f"{side}_")]
    idx = joints + list(geo.velocity[joints])
    if geo.scale_index is not None:
        idx.append(geo.scale_index)
    return np.array(sorted(idx))


def _pose_indices(ds, side, geo):
    """State entries of the side's joint angles and the size factor (no rates)."""
    dofs = [str(d) for d in ds["dof"].values]
    idx = [k for k, d in enumerate(dofs) if d.startswith(f"{side}_")]
    if geo.scale_index is not None:
        idx.append(geo.scale_index)
    return np.array(sorted(idx))


def _event(kind, k, t_k, d2e, x, chol, idx, geo, config, rng):
    """Stage one: the quantities of one event frame with their covariance (or samples)."""
    def quantities(xs):
        full = np.broadcast_to(x, (*xs.shape[:-1], x.size)).copy()
        full[..., idx] = xs
        r, rate = geo.of_states(full)
        if kind == "mid":           # the half-span and its rate (moved to mid-stroke later)
            span = np.linalg.norm(r, axis=-1)
            return np.stack([span, np.sum(r * rate, -1) / span], axis=-1)
        de = _elev_rate(r, rate)
        dt = -de / d2e
        return np.concatenate([(t_k + dt)[..., None], r + rate * dt[..., None]], axis=-1)

    m = x[idx]
    if chol is None:
        y = quantities(m[None])[0]
        return _Event(k, kind, y, np.zeros((y.size, y.size)))
    L = _reduced_chol(chol, idx)
    if config.method == "monte_carlo":
        s = _sample_stats(quantities, m, L, rng, config.n_samples)
        return _Event(k, kind, s.mean(0), np.atleast_2d(np.cov(s.T)), samples=s)
    mean, cov = _sigma_stats(quantities, m, L)
    return _Event(k, kind, mean, cov)


def _vertex_event(k, t_k, dt, X, chol, cross, idx, geo, config, rng):
    """Stage one for a top or bottom from the poses of frames ``k-1, k, k+1`` jointly.

    The event is the vertex of the parabola through the elevations of the three frames,
    ``delta = (e_+ - e_-) / (2 c)`` frames from ``k`` with ``c = 2 e_0 - e_+ - e_-`` (the
    standard sub-frame peak interpolation), and the landmark vector is the parabola through the
    three vectors at ``delta``. The curvature ``c`` is the posterior mean's, held fixed: its
    error changes ``delta`` only in proportion to ``delta`` itself (under half a frame), while a
    curvature drawn from the spread would put a noisy denominator into the timing. Only poses
    and the size factor enter, no joint rate; the three frames' errors are strongly
    correlated and taken with their joint covariance (:func:`_three_frame_cov`).
    ``chol=None``: a truth file (no spread).
    """
    n_i = idx.size

    def points(zs):
        rs = []
        for j in range(3):
            full = np.broadcast_to(X[k - 1 + j], (*zs.shape[:-1], X.shape[1])).copy()
            full[..., idx] = zs[..., j * n_i:(j + 1) * n_i]
            q = full[..., :geo.n_q]
            scale = None if geo.scale_index is None else full[..., geo.scale_index]
            rs.append(geo.relative(q, scale))
        return rs

    m = np.concatenate([X[k - 1 + j][idx] for j in range(3)])
    e_mean = [_elev(r) for r in points(m)]
    curvature = 2 * e_mean[1] - e_mean[0] - e_mean[2]

    def quantities(zs):
        rs = points(zs)
        delta = (_elev(rs[2]) - _elev(rs[0])) / (2 * curvature)
        d = delta[..., None]
        r = rs[1] + d * (rs[2] - rs[0]) / 2 + d**2 * (rs[2] - 2 * rs[1] + rs[0]) / 2
        return np.concatenate([(t_k + delta * dt)[..., None], r], axis=-1)

    if chol is None:
        y = quantities(m[None])[0]
        return _Event(k, "vertex", y, np.zeros((y.size, y.size)))
    cov = _three_frame_cov(chol, cross, k, idx)
    if cov is None:
        return None
    w, V = np.linalg.eigh(cov)          # nearly singular: the frames move together
    L = V * np.sqrt(np.clip(w, 0, None))
    if config.method == "monte_carlo":
        s = _sample_stats(quantities, m, L, rng, config.n_samples)
        return _Event(k, "vertex", s.mean(0), np.atleast_2d(np.cov(s.T)), samples=s)
    mean, c = _sigma_stats(quantities, m, L)
    return _Event(k, "vertex", mean, c)


def _parameters(z, t_down, t_up):
    """Stage two: the wingbeat parameters of stacked event quantities ``z (..., 13)``.

    ``z = [t_top, r_top (3), t_bottom, r_bottom (3), span, d span/dt at the frame t_down
    nearest mid-downstroke, the same at t_up (mid-upstroke), t_next_top]``; the half-spans are
    moved to the exact mid-stroke times to first order.
    """
    t0, r0, t1, r1 = z[..., 0], z[..., 1:4], z[..., 4], z[..., 5:8]
    t2 = z[..., 12]
    span_down = z[..., 8] + z[..., 9] * (0.5 * (t0 + t1) - t_down)
    span_up = z[..., 10] + z[..., 11] * (0.5 * (t1 + t2) - t_up)
    period = t2 - t0
    cos = np.sum(r0 * r1, -1) / (np.linalg.norm(r0, axis=-1) * np.linalg.norm(r1, axis=-1))
    d = r1 - r0
    return np.stack([1.0 / period, (t1 - t0) / period,
                     np.degrees(np.arccos(np.clip(cos, -1, 1))),
                     np.degrees(np.arctan2(-d[..., 2], d[..., 0])),
                     span_up / span_down], axis=-1)


PARAMETERS = ("frequency", "downstroke_ratio", "stroke_amplitude", "stroke_plane_angle",
              "span_ratio")
_UNITS = {"frequency": "Hz", "downstroke_ratio": "1", "stroke_amplitude": "degree",
          "stroke_plane_angle": "degree", "span_ratio": "1"}


def _combine(events, config, t_down, t_up):
    """Parameters and their std from the events (independent Gaussians or samples)."""
    top, bottom, down, up, nxt = events
    blocks = [top, bottom, down, up]

    def f(z):
        return _parameters(z, t_down, t_up)

    if config.method == "monte_carlo" and top.samples is not None:
        z = np.concatenate([top.samples, bottom.samples, down.samples, up.samples,
                            nxt.samples[:, :1]], axis=1)
        p = f(z)
        return p.mean(0), p.std(0, ddof=1)
    mean = np.concatenate([b.mean for b in blocks] + [nxt.mean[:1]])
    n = mean.size
    cov = np.zeros((n, n))
    k = 0
    for b in blocks:
        m = b.mean.size
        cov[k:k + m, k:k + m] = b.cov
        k += m
    cov[k, k] = nxt.cov[0, 0]
    if not np.any(cov):
        return f(mean[None])[0], np.zeros(len(PARAMETERS))
    # a factor of the block-diagonal covariance (eigh: a block may be singular)
    w, V = np.linalg.eigh(cov)
    L = V * np.sqrt(np.clip(w, 0, None))
    p, c = _sigma_stats(f, mean, L)
    return p, np.sqrt(np.diag(c))


def wingbeats(ds: xr.Dataset, config: WingbeatConfig | None = None, *, rng=0) -> xr.Dataset:
    """Segment a track (or a simulator's ``truth.nc``) into wingbeats and measure each one.

    Parameters
    ----------
    ds : xarray.Dataset
        A track (``q``, ``state_mean``, ``chol_cov``, ``joint_angle(_std)``; smoothed
        preferred) or a truth file (``q``, ``joint_angle``; std then 0).
    config : WingbeatConfig, optional
    rng : seed or Generator
        For ``method="monte_carlo"``.

    Returns
    -------
    xarray.Dataset
        Dimension ``wingbeat`` (both wings, left first, each in time order) with coordinates
        ``side``, ``t_top``, ``t_bottom``, ``t_next_top`` (s) and ``frame_top``; for each of
        :data:`PARAMETERS` a variable and its ``<name>_std``; ``joint_mean``, ``joint_range``
        (and ``_std``) over ``joint`` (side-free names, degrees); ``wingtip_path(wingbeat,
        phase, xyz_axis)`` m with ``wingtip_path_std``. Attributes record the definitions.

    Raises
    ------
    InputError
        A dataset without ``q``/``fps``, of a model whose dofs it does not match, or an unknown
        landmark or angle.
    """
    config = config or WingbeatConfig()
    if "q" not in ds or "fps" not in ds.attrs:
        raise InputError("wingbeats needs a track or truth Dataset with q and an fps attribute")
    rng = np.random.default_rng(rng)
    fps = float(ds.attrs["fps"])
    dt = 1.0 / fps
    posterior = _posterior(ds)
    angle_names = [str(a) for a in ds["angle"].values]
    for a in config.angles:
        if f"left_{a}" not in angle_names:
            raise InputError(f"no joint angle {a!r} on both sides; angles are "
                             + ", ".join(n[5:] for n in angle_names if n.startswith("left_")))
    ja = ds["joint_angle"].transpose("frame", "angle").values
    ja_std = (ds["joint_angle_std"].transpose("frame", "angle").values
              if "joint_angle_std" in ds else np.zeros_like(ja))
    rows, coords, paths, path_stds, jm, jr = [], [], [], [], [], []
    phase = np.linspace(0, 1, config.n_phase, endpoint=False)
    for side in SIDES:
        geo = _Geometry(ds, side, config.landmark)
        if posterior is None:
            X, chol, cross = _truth_states(ds, geo), None, None
        else:
            X, chol, cross = posterior
        # tops and bottoms from the poses of three frames jointly when their joint posterior is
        # known (a truth file; a track smoothed with its cross-covariances), else from the
        # state's joint rates at the extreme frame
        three_frame = chol is None or cross is not None
        pose_idx = _pose_indices(ds, side, geo)
        r, rate = geo.of_states(X)
        e = _elev(r)
        de = _elev_rate(r, rate)
        tops, bottoms = _extremes(e, config)
        idx = _side_indices(ds, side, geo)
        tracked = np.isfinite(X).all(axis=1)
        cols = [angle_names.index(f"{side}_{a}") for a in config.angles]

        def locate(k, kind, _e=e, _de=de, _tracked=tracked):
            """The frame nearest the extreme (where de/dt changes sign) and d2e/dt2 there."""
            n = len(_e)
            if not (0 < k < n - 1) or not _tracked[k - 1:k + 2].all():
                return None
            d2 = (_de[k + 1] - _de[k - 1]) / (2 * dt)
            if (kind == "top" and d2 >= 0) or (kind == "bottom" and d2 <= 0):
                return None
            return k, d2

        def mid_frame(ta, tb, _tracked=tracked):
            k = int(round(0.5 * (ta + tb) * fps))
            return k if 0 <= k < len(_tracked) and _tracked[k] else None

        for j in range(len(tops) - 1):
            a, b, c = tops[j], bottoms[j], tops[j + 1]
            located = [locate(a, "top"), locate(b, "bottom"), locate(c, "top")]
            if any(v is None for v in located) or not tracked[a:c + 1].all():
                continue
            if three_frame:
                ev_top, ev_bot, ev_next = (
                    _vertex_event(k, k * dt, dt, X, chol, cross, pose_idx, geo, config, rng)
                    for k in (a, b, c))
                if ev_top is None or ev_bot is None or ev_next is None:
                    continue
            else:
                ev_top, ev_bot, ev_next = (
                    _event(kind, k, k * dt, loc[1], X[k], chol[k], idx, geo, config, rng)
                    for kind, k, loc in (("top", a, located[0]), ("bottom", b, located[1]),
                                         ("top", c, located[2])))
            t0, t1, t2 = ev_top.mean[0], ev_bot.mean[0], ev_next.mean[0]
            kd, ku = mid_frame(t0, t1), mid_frame(t1, t2)
            if kd is None or ku is None:
                continue
            ev_down = _event("mid", kd, 0.0, 1.0, X[kd], None if chol is None else chol[kd],
                             idx, geo, config, rng)
            ev_up = _event("mid", ku, 0.0, 1.0, X[ku], None if chol is None else chol[ku],
                           idx, geo, config, rng)
            p, s = _combine((ev_top, ev_bot, ev_down, ev_up, ev_next), config, kd * dt,
                             ku * dt)
            rows.append(np.concatenate([p, s]))
            coords.append((side, t0, t1, t2, int(a)))
            # the wingtip path and the joint angles over the wingbeat, by time-linear phase
            frames = np.arange(a, c + 1)
            times = frames * dt
            at = t0 + phase * (t2 - t0)
            rr = r[frames]
            paths.append(np.stack([np.interp(at, times, rr[:, i]) for i in range(3)], -1))
            path_stds.append(_path_std(X, chol, frames, at, times, idx, geo))
            window = ja[a:c, cols]
            wstd = ja_std[a:c, cols]
            lo, hi = np.argmin(window, 0), np.argmax(window, 0)
            jm.append((window.mean(0), wstd.mean(0)))
            pick = np.arange(len(cols))
            jr.append((window.max(0) - window.min(0),
                       np.hypot(wstd[hi, pick], wstd[lo, pick])))
    n = len(rows)
    P = np.array(rows).reshape(n, 2 * len(PARAMETERS))
    out = xr.Dataset(coords={
        "wingbeat": np.arange(n), "side": ("wingbeat", [c[0] for c in coords]),
        "t_top": ("wingbeat", [c[1] for c in coords], {"units": "s"}),
        "t_bottom": ("wingbeat", [c[2] for c in coords], {"units": "s"}),
        "t_next_top": ("wingbeat", [c[3] for c in coords], {"units": "s"}),
        "frame_top": ("wingbeat", np.array([c[4] for c in coords], int)),
        "joint": list(config.angles), "phase": phase, "xyz_axis": ["x", "y", "z"]})
    for i, name in enumerate(PARAMETERS):
        out[name] = ("wingbeat", P[:, i], {"units": _UNITS[name]})
        out[f"{name}_std"] = ("wingbeat", P[:, len(PARAMETERS) + i], {"units": _UNITS[name]})
    k = len(config.angles)
    for key, vals in (("joint_mean", jm), ("joint_range", jr)):
        v = np.array([x[0] for x in vals]).reshape(n, k)
        s = np.array([x[1] for x in vals]).reshape(n, k)
        out[key] = (("wingbeat", "joint"), v, {"units": "degree"})
        out[f"{key}_std"] = (("wingbeat", "joint"), s, {"units": "degree"})
    shape = (n, config.n_phase, 3)
    out["wingtip_path"] = (("wingbeat", "phase", "xyz_axis"), np.array(paths).reshape(shape),
                           {"units": "m", "long_name": f"{config.landmark} minus shoulder, "
                                                       "body frame"})
    out["wingtip_path_std"] = (("wingbeat", "phase", "xyz_axis"),
                               np.array(path_stds).reshape(shape), {"units": "m"})
    out.attrs.update(landmark=config.landmark, method=config.method, fps=fps,
                     definitions="Riskin et al. 2008 J Theor Biol 254:604; Riskin et al. 2010 "
                                 "J Exp Biol 213:4110; Hubel et al. 2010 J Exp Biol 213:3427 "
                                 "(span ratio); batbench.analysis.wingbeats docstring")
    return out


def _path_std(X, chol, frames, at, times, idx, geo):
    """Per-axis std (m) of the landmark-minus-shoulder vector, interpolated to the phases."""
    if chol is None:
        return np.zeros((len(at), 3))
    stds = []
    for k in frames:
        L = _reduced_chol(chol[k], idx)

        def f(xs, _k=k):
            full = np.broadcast_to(X[_k], (*xs.shape[:-1], X.shape[1])).copy()
            full[..., idx] = xs
            return geo.of_states(full)[0]

        _, c = _sigma_stats(f, X[k][idx], L)
        stds.append(np.sqrt(np.diag(c)))
    stds = np.array(stds)
    return np.stack([np.interp(at, times, stds[:, i]) for i in range(3)], -1)


def phase_average(tracks, angles=("shoulder_elevation", "elbow_flexion", "wrist_flexion"),
                  config: WingbeatConfig | None = None) -> xr.Dataset:
    """Joint-angle curves over the wingbeat, averaged across wingbeats (and flights, both wings).

    Each wingbeat (top to top, from :func:`wingbeats`) is resampled at ``n_phase`` time-linear
    phases; the curves are averaged over all wingbeats of all tracks and both sides.

    Parameters
    ----------
    tracks : Dataset or sequence of Dataset
        Tracks (one flight each; for :func:`batbench.open_tracks` output pass
        ``[ds.isel(sequence=i) for i in ...]``).
    angles : sequence of str
        Side-free joint-angle names.

    Returns
    -------
    xarray.Dataset
        ``mean(joint, phase)``, ``sd`` (between wingbeats: the animal's variation), ``band_low``
        and ``band_high`` (mean -+ 2 sd), ``posterior_std`` (the mean of the interpolated
        ``joint_angle_std``: the tracker's uncertainty), degrees, and ``n_wingbeats``.
    """
    config = config or WingbeatConfig(angles=tuple(angles))
    if isinstance(tracks, xr.Dataset):
        tracks = [tracks]
    curves, stds = [], []
    phase = np.linspace(0, 1, config.n_phase, endpoint=False)
    for ds in tracks:
        ds = ds.load() if hasattr(ds, "load") else ds
        beats = wingbeats(ds, config)
        fps = float(ds.attrs["fps"])
        names = [str(a) for a in ds["angle"].values]
        ja = ds["joint_angle"].transpose("frame", "angle").values
        js = (ds["joint_angle_std"].transpose("frame", "angle").values
              if "joint_angle_std" in ds else np.zeros_like(ja))
        times = np.arange(ja.shape[0]) / fps
        for w in range(beats.sizes["wingbeat"]):
            side = str(beats.side.values[w])
            t0, t2 = float(beats.t_top[w]), float(beats.t_next_top[w])
            at = t0 + phase * (t2 - t0)
            cols = [names.index(f"{side}_{a}") for a in angles]
            curves.append([np.interp(at, times, ja[:, c]) for c in cols])
            stds.append([np.interp(at, times, js[:, c]) for c in cols])
    if not curves:
        raise InputError("no complete wingbeat in the tracks (too short, or too many gaps)")
    C, S = np.array(curves), np.array(stds)
    mean, sd = C.mean(0), C.std(0, ddof=1) if len(C) > 1 else np.zeros(C.shape[1:])
    out = xr.Dataset({"mean": (("joint", "phase"), mean), "sd": (("joint", "phase"), sd),
                      "band_low": (("joint", "phase"), mean - 2 * sd),
                      "band_high": (("joint", "phase"), mean + 2 * sd),
                      "posterior_std": (("joint", "phase"), S.mean(0))},
                     coords={"joint": list(angles), "phase": phase})
    for v in out.data_vars:
        out[v].attrs["units"] = "degree"
    out.attrs["n_wingbeats"] = len(C)
    return out
