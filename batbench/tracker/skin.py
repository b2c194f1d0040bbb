"""Skin that slides: each marker's slow drift about its personalised offset, followed in 3D.

Skin slides over bone by millimetres within a flight (real *C. brachyotis*: the humerus
markers' distance varies by 2.6 mm sd, the forearm's by 1.2 mm). A rigid model therefore
leaves millimetre residuals where a marker is seen and errors of the same size where it is
hidden. Here each marker's offset is given a slow random walk **in its segment's frame**, a
state with small process noise, estimated per marker after tracking from the 3D residuals
between the triangulated marker (where two or more cameras see it) and the model's:

    d_t = d_{t-1} + w_t,   w_t ~ N(0, q)         (per axis, segment frame)
    r_t = d_t + v_t,       v_t ~ N(0, s)         (r_t: triangulated minus model, segment frame)

``q`` and ``s`` come from the residuals themselves (method of moments: the mean squared
difference of residuals ``k`` frames apart is ``k q + 2 s``, fitted over lags 1-10), and a
Rauch-Tung-Striebel smoother gives ``d_t`` with its variance at every frame: close to the
triangulation where the marker is seen, carried by the model plus the drift's last estimate
(with a variance growing as ``q`` per frame) where it is not. So the 3D follows each marker where
it is seen and the model carries it where it is not.

This is a decoupled second stage (the drift does not feed back into the joint angles, which
stay those of the filter or smoother): 3 x n_marker more states in the SR-UKF would triple its
size for a correction of millimetres that the angles barely feel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from batbench.cameras import triangulate

__all__ = ["SkinDrift", "estimate_skin_drift"]


@dataclass(frozen=True)
class SkinDrift:
    """Result of :func:`estimate_skin_drift`.

    Attributes
    ----------
    world : (n_frame, n_marker, 3) ndarray
        The drift in world axes, metres (0 where a marker was never triangulated).
    world_var : (n_frame, n_marker, 3) ndarray
        Its variance per world axis, m².
    rate_std : (n_marker,) ndarray
        Random-walk standard deviation per frame (RMS over the axes), metres; NaN = not
        estimated (the marker is never seen by two cameras).
    """

    world: np.ndarray
    world_var: np.ndarray
    rate_std: np.ndarray


def _marker_rotations(model, q, scale):
    """World rotation ``(F, M, 3, 3)`` of each marker's segment frame."""
    rot, _, _ = model.forward_kinematics(q, scale=scale)          # (F, side, seg, 3, 3)
    R_body, _ = model.body_pose(q)
    F = q.shape[0]
    frames = np.concatenate([rot.reshape(F, -1, 3, 3), R_body[:, None]], axis=1)
    return frames[:, model._marker_frame_index]                   # -1: the body, last


def _moments(r, max_lag=10):
    """Random-walk rate ``q`` and measurement variance ``s`` of one series ``r (F,)``."""
    lags, values = [], []
    for k in range(1, max_lag + 1):
        d = r[k:] - r[:-k]
        d = d[np.isfinite(d)]
        if d.size >= 10:
            lags.append(k)
            values.append(np.mean(d**2))
    if len(lags) < 3:
        return np.nan, np.nan
    A = np.stack([np.asarray(lags, float), np.full(len(lags), 2.0)], axis=1)
    q, s = np.linalg.lstsq(A, np.asarray(values), rcond=None)[0]
    return max(q, 1e-12), max(s, 1e-10)


def _smooth_random_walk(r, q, s):
    """RTS smoother of a scalar random walk observed with noise ``s`` (NaN = missing)."""
    n = r.size
    m, P = np.empty(n), np.empty(n)
    mp, Pp = np.empty(n), np.empty(n)
    first = np.flatnonzero(np.isfinite(r))[0]
    x, p = r[first], s + 1e-2                      # wide start at the first observation
    for t in range(n):
        xp, pp = x, p + q
        mp[t], Pp[t] = xp, pp
        if np.isfinite(r[t]):
            k = pp / (pp + s)
            x, p = xp + k * (r[t] - xp), (1 - k) * pp
        else:
            x, p = xp, pp
        m[t], P[t] = x, p
    for t in range(n - 2, -1, -1):
        g = P[t] / Pp[t + 1]
        m[t] = m[t] + g * (m[t + 1] - mp[t + 1])
        P[t] = P[t] + g**2 * (P[t + 1] - Pp[t + 1])
    return m, P


def estimate_skin_drift(model, rig, q, marker_xyz, uv, *, scale=None) -> SkinDrift:
    """Each marker's slow drift about the model, from its triangulated 3D (see module doc).

    Parameters
    ----------
    model : ArticulatedModel
        The (personalised) model the track was made with.
    rig : CameraRig
    q : (n_frame, n_q) ndarray
        Tracked poses.
    marker_xyz : (n_frame, n_marker, 3) ndarray
        The track's marker positions, metres.
    uv : (n_frame, n_camera, n_marker, 2) ndarray
        The 2D points, OpenCV pixels (NaN = none), markers in ``model.marker_names`` order.
    scale : (n_frame,) ndarray, optional
        The tracker's size factor per frame.

    Returns
    -------
    SkinDrift
    """
    F, M = marker_xyz.shape[:2]
    world = np.zeros((F, M, 3))
    world_var = np.zeros((F, M, 3))
    rate = np.full(M, np.nan)
    ok = np.isfinite(q).all(-1)
    if not ok.any():
        return SkinDrift(world, world_var, rate)
    tri = triangulate(rig, uv)                                          # (F, M, 3)
    R = np.full((F, M, 3, 3), np.nan)
    R[ok] = _marker_rotations(model, q[ok], None if scale is None else scale[ok])
    resid = np.einsum("fmji,fmj->fmi", R, tri - marker_xyz)           # segment frame
    for j in range(M):
        seen = np.isfinite(resid[:, j]).all(-1) & ok
        if seen.sum() < 20:
            continue
        d = np.zeros((F, 3))
        v = np.zeros((F, 3))
        qs = []
        for a in range(3):
            series = np.where(seen, resid[:, j, a], np.nan)
            qa, sa = _moments(series)
            if not np.isfinite(qa):
                break
            d[:, a], v[:, a] = _smooth_random_walk(series, qa, sa)
            qs.append(qa)
        else:
            Rj = np.where(ok[:, None, None], R[:, j], np.eye(3))
            world[:, j] = np.einsum("fij,fj->fi", Rj, d)
            world_var[:, j] = np.einsum("fij,fj->fi", Rj**2, v)
            rate[j] = np.sqrt(np.mean(qs))
    return SkinDrift(world, world_var, rate)
