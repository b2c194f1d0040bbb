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
Rauch-Tung-Striebel smoother gives the slow drift ``d_t`` with its variance at every frame,
interpolated through a gap between the frames where the marker is seen.

``s`` holds the triangulation's noise and the model's *fast* error (a lag of the motion model,
a rigid bone whose digitised ends vary in distance): white in this model, unpredictable in a
gap, but there to be followed where the marker is seen. So at a frame where two or more cameras
see it, the residual is weighed against the drift by variances: the drift's plus the fast
error's (``s`` minus the triangulation's mean noise) against the triangulation's own at that
frame (each camera's 2D noise, :func:`camera_noise`, through the views that see the marker:
``(sum_c J_c^T J_c / sigma_c^2)^-1`` in the segment frame). The 3D then follows each marker as
closely as its triangulation allows where two cameras see it, and the model plus the slow drift
carries it (its variance including the fast error's) where they do not. Where one camera alone
sees it, that view fixes two of its three coordinates: the point carried so far is moved
towards the camera's ray by a Kalman update with the 2D point (its depth stays the drift's;
on lab-like Brown flights with a quarter of the 2D hidden, a sixth of the hidden points are
seen once). Before that, where the model plus drift has lost a marker that no two cameras
see (a wingtip through a long gap, when the filter's hand-wing has swung off), the markers
triangulated in the same frame say so: their intercorrelation over the flight
(:func:`batbench.tracker.gapfill.predict_from_others`) predicts it with a calibrated
covariance, and where the carried point is further from that prediction than
:data:`LOST_MAHALANOBIS2` allows, and the one camera that may see it does not agree with the
carried point, the prediction replaces it (``rescued``). A prediction the others barely
inform (trunk markers alone, for a hand-wing marker) is no argument and is not made
(:data:`~batbench.tracker.gapfill.MIN_EXPLAINED`). Where the two agree, the carried point is
kept as it is (fusing the two everywhere was tried and made the well-tracked points worse: the
prediction is good to 10-14 mm on a wingtip, the model to a few where it has not lost it),
unless it says it does not know: its variance, the model's and the drift's, more than
:data:`SURER_VARIANCE_RATIO` times the prediction's (a long gap at half a lab's frame rate,
where the drift's random walk has grown to centimetres). There the two are fused by their
covariances (``fused``), unless the one camera that may see the marker contradicts the
prediction. Last, wherever a marker is not triangulated, the markers that
are and whose distance to it the data show near-rigid (``RIGID_PAIR_STD``) hold it at that
distance: on a single camera's ray they fix the depth, in a gap they keep the point on its
bone. A residual more than 5 standard deviations from what is expected (a mislabelled click)
is not followed.

This is a decoupled second stage (the drift does not feed back into the joint angles, which
stay those of the filter or smoother): 3 x n_marker more states in the SR-UKF would triple its
size for a correction of millimetres that the angles barely feel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from batbench.cameras import projection_jacobian, triangulate
from batbench.tracker.gapfill import predict_from_others

__all__ = ["LOST_MAHALANOBIS2", "SkinDrift", "camera_noise", "estimate_skin_drift"]

#: a carried point whose squared Mahalanobis distance from the other markers' prediction (under
#: the two covariances, 3 degrees of freedom) exceeds this is taken as lost and replaced by the
#: prediction: the chi-square 99.9% point, so that one well-carried point in a thousand is
#: replaced where the covariances are honest
LOST_MAHALANOBIS2 = 16.27

#: where the carried point's variance (trace, the model's and the drift's) is more than this
#: many times the other markers' prediction's, the two are fused by their covariances (the
#: prediction's standard deviation half the carried one's or less). On the lab-like Brown
#: flights' untriangulated points the prediction's stated covariance is about right (median
#: squared Mahalanobis distance 2.2-3.0, 2.37 expected; a little hopeful where it is fused:
#: ±2 sd per axis holds 79-94% there); the carried point's is not, where it is wide: often
#: better than it says at the full rate, often lost at half the rate. Measured offline on
#: kept tracks, re-followed (the untriangulated points' p95 against the true 3D): ratio 4
#: takes the full rate's filtered 6.7 -> 5.8 mm and smoothed 4.2 -> 4.0 mm, half the rate's
#: filtered 18.1 -> 13.8 mm (10.3 -> 8.9 on a second draw) and smoothed 13.6 -> 12.7 mm;
#: ratio 6-9 keep less of that, and ratio 1-2 (the model's variance left out) took the full
#: rate's smoothed p95 up to 4.4-4.9 mm.
SURER_VARIANCE_RATIO = 4.0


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
    rescued : (n_frame, n_marker) ndarray of bool
        Where the model had lost an untriangulated marker and the other markers' prediction
        replaced it; ``world_var`` there is the replacement's whole variance, not the drift's
        on top of the model's.
    fused : (n_frame, n_marker) ndarray of bool
        Where the other markers' prediction was much surer than the carried point
        (:data:`SURER_VARIANCE_RATIO`) and the two were fused; ``world_var`` there is the
        fusion's whole variance, the model's included.
    """

    world: np.ndarray
    world_var: np.ndarray
    rate_std: np.ndarray
    rescued: np.ndarray
    fused: np.ndarray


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


def _follow(r, noise, slow, slow_var, fast_var, gate=25.0):
    """The drift plus the model's fast error at each frame ``(F,)``, and its variance: the
    slow drift, and where the marker is triangulated (``r`` finite, variance ``noise``) that
    frame's residual weighed against it; residuals beyond ``gate`` squared standard deviations
    of the drift are not followed."""
    prior_var = slow_var + fast_var
    seen = np.isfinite(r) & np.isfinite(noise)
    noise = np.where(seen, noise, 1.0)
    resid = np.where(seen, r - slow, 0.0)
    seen &= resid**2 <= gate * (prior_var + noise)
    w = np.where(seen, prior_var / (prior_var + noise), 0.0)
    return slow + w * resid, (1 - w) * prior_var


def camera_noise(rig, uv, tri=None) -> np.ndarray:
    """Each camera's 2D noise ``(C,)`` px from the points three or more cameras see.

    The reprojection residuals of the triangulated points, per axis, each scaled by
    ``sqrt(2V / (2V - 3))`` for the three coordinates a triangulation from ``V`` views fits,
    robustly (1.4826 x the median absolute value). No model enters, so this is the noise of
    the clicks and the calibration, not the model's misfit. NaN for a camera with fewer than
    10 such points.

    Parameters
    ----------
    rig : CameraRig
    uv : (n_frame, n_camera, n_marker, 2) array_like
        OpenCV pixels, NaN = none.
    tri : (n_frame, n_marker, 3) array_like, optional
        Their triangulation (default: computed).
    """
    uv = np.asarray(uv, dtype=float)
    tri = triangulate(rig, uv) if tri is None else tri
    seen = np.isfinite(uv).all(-1)                                     # (F, C, M)
    views = seen.sum(1)
    resid = rig.project(np.nan_to_num(tri)) - uv
    out = np.full(len(rig), np.nan)
    for c in range(len(rig)):
        use = seen[:, c] & (views >= 3) & np.isfinite(tri).all(-1)
        if use.sum() < 10:
            continue
        v = views[use]
        # a residual is smaller than the noise by the fraction the triangulation fitted
        r = np.abs(resid[:, c][use]) * np.sqrt(2 * v / (2 * v - 3))[:, None]
        out[c] = 1.4826 * float(np.median(r))
    return out


def _triangulation_variance(rig, uv, tri, sigma_c):
    """World covariance ``(F, M, 3, 3)`` m² of each triangulated point (NaN where none)."""
    seen = np.isfinite(uv).all(-1) & np.isfinite(sigma_c)[None, :, None]
    J = projection_jacobian(rig, np.nan_to_num(tri))                  # (F, C, M, 2, 3)
    w = np.where(seen, 1.0 / np.nan_to_num(sigma_c, nan=1.0)[None, :, None] ** 2, 0.0)
    info = np.einsum("fcm,fcmai,fcmaj->fmij", w, J, J)
    cov = np.full(info.shape, np.nan)
    ok = (seen.sum(1) >= 2) & np.isfinite(tri).all(-1)
    if ok.any():
        cov[ok] = np.linalg.pinv(info[ok])
    return cov


def estimate_skin_drift(model, rig, q, marker_xyz, uv, *, scale=None,
                        marker_var=None) -> SkinDrift:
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
    marker_var : (n_frame, n_marker, 3) ndarray, optional
        The track's variance of ``marker_xyz`` per world axis, m² (``marker_xyz_std`` squared):
        the carried point's uncertainty beyond the drift's, weighed against the other markers'
        prediction where that is much surer (default: none, the drift's alone).

    Returns
    -------
    SkinDrift
    """
    uv = np.asarray(uv, dtype=float)
    F, M = marker_xyz.shape[:2]
    world = np.zeros((F, M, 3))
    world_var = np.zeros((F, M, 3))
    rate = np.full(M, np.nan)
    rescued = np.zeros((F, M), bool)
    fused = np.zeros((F, M), bool)
    model_var = np.zeros((F, M, 3)) if marker_var is None else np.nan_to_num(marker_var)
    carried = {}         # marker -> (its untriangulated frames, the 3D covariance there)
    ok = np.isfinite(q).all(-1)
    if not ok.any():
        return SkinDrift(world, world_var, rate, rescued, fused)
    tri = triangulate(rig, uv)                                          # (F, M, 3)
    views = np.isfinite(uv).all(-1).sum(1)                             # (F, M)
    sigma_c = camera_noise(rig, uv, tri)
    # a camera without three-view points: the largest noise of the others (conservative)
    sigma_c = np.where(np.isfinite(sigma_c), sigma_c,
                       np.nanmax(sigma_c) if np.isfinite(sigma_c).any() else np.nan)
    R = np.full((F, M, 3, 3), np.nan)
    R[ok] = model.marker_rotations(q[ok], scale=None if scale is None else scale[ok])
    resid = np.einsum("fmji,fmj->fmi", R, tri - marker_xyz)           # segment frame
    tri_cov = _triangulation_variance(rig, uv, tri, sigma_c)             # (F, M, 3, 3)
    noise = np.einsum("fmai,fmab,fmbi->fmi", R, tri_cov,
                      R)                                              # its variance, per axis
    body_R, body_p = np.full((F, 3, 3), np.nan), np.full((F, 3), np.nan)
    body_R[ok], body_p[ok] = model.body_pose(q[ok])
    from_others, from_others_cov = predict_from_others(tri, body_R, body_p)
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
            slow, slow_var = _smooth_random_walk(series, qa, sa)
            tri_noise = np.where(seen, noise[:, j, a], np.nan)
            if np.isfinite(tri_noise).any():
                # the white part beyond the triangulation's noise: the model's fast error
                fast = max(sa - float(np.nanmean(tri_noise)), 0.0)
                d[:, a], v[:, a] = _follow(series, tri_noise, slow, slow_var, fast)
            else:
                d[:, a], v[:, a] = slow, slow_var
            qs.append(qa)
        else:
            Rj = np.where(ok[:, None, None], R[:, j], np.eye(3))
            world[:, j] = np.einsum("fij,fj->fi", Rj, d)
            world_var[:, j] = np.einsum("fij,fj->fi", Rj**2, v)
            rate[j] = np.sqrt(np.mean(qs))
            unseen = np.flatnonzero(ok & (views[:, j] < 2))
            cov = np.einsum("fia,fa,fja->fij", Rj[unseen], v[unseen], Rj[unseen])
            carried_xyz = marker_xyz[unseen, j] + world[unseen, j]
            uv_j = uv[unseen, :, j]
            single = views[unseen, j] == 1
            pred, pred_cov = from_others[unseen, j], from_others_cov[unseen, j]
            lost = _lost(carried_xyz, cov, pred, pred_cov)
            # the one camera that sees it is the referee: a carried point its view agrees with
            # is not lost, however far the others' prediction is
            lost &= ~_view_agrees(rig, uv_j, carried_xyz, cov, sigma_c, lost & single)
            # a long gap at a low frame rate: the drift's random walk says the carried point
            # may be centimetres off, and the others know better; the two are fused, unless the
            # one camera that may see it contradicts the others' prediction
            whole = cov + model_var[unseen, j][:, :, None] * np.eye(3)
            surer = _surer(whole, pred_cov) & ~lost
            contested = surer & single
            surer &= ~(contested & ~_view_agrees(rig, uv_j, pred, pred_cov, sigma_c, contested))
            if surer.any():
                f = unseen[surer]
                xyz, cov[surer] = _fuse(carried_xyz[surer], whole[surer], pred[surer],
                                        pred_cov[surer])
                world[f, j] = xyz - marker_xyz[f, j]
                fused[f, j] = True
            if lost.any():
                f = unseen[lost]
                world[f, j] = pred[lost] - marker_xyz[f, j]
                cov[lost] = pred_cov[lost]
                rescued[f, j] = True
            if single.any():
                f = unseen[single]
                xyz, cov[single], _ = _follow_one_view(rig, uv_j[single], marker_xyz[f, j]
                                                       + world[f, j], cov[single], sigma_c)
                world[f, j] = xyz - marker_xyz[f, j]
            carried[j] = (unseen, cov)
    # where a marker is not triangulated, the distances to the markers that are (where the
    # data show them nearly constant) say how far along the ray, or where in a gap, it is
    distance_mean, distance_std = _pair_distances(tri, tri_cov)
    followed = marker_xyz + world
    for j, (unseen, cov) in carried.items():
        if unseen.size == 0:
            continue
        xyz, cov = _follow_distances(followed[unseen, j], cov, followed[unseen],
                                     world_var[unseen], views[unseen] >= 2,
                                     distance_mean[j], distance_std[j], j)
        world[unseen, j] = xyz - marker_xyz[unseen, j]
        world_var[unseen, j] = np.diagonal(cov, axis1=1, axis2=2)
    return SkinDrift(world, world_var, rate, rescued, fused)


def _lost(carried, carried_cov, predicted, predicted_cov, threshold=LOST_MAHALANOBIS2):
    """Where the carried points ``(n, 3)`` m, covariance ``(n, 3, 3)`` m², are implausible
    given the other markers' prediction ``(n, 3)`` m, covariance ``(n, 3, 3)`` m² (NaN: none):
    ``(n,)`` bool. The carried covariance is the drift's: it says how far the skin may have
    slid, not that the model may have swung off, which is what this detects.
    """
    have = np.isfinite(predicted).all(-1) & np.isfinite(predicted_cov).all((-1, -2))
    out = np.zeros(len(carried), bool)
    if have.any():
        r = (carried - predicted)[have]
        S = (carried_cov + predicted_cov)[have]
        out[have] = np.einsum("na,na->n", r, np.linalg.solve(S, r[..., None])[..., 0]) \
            > threshold
    return out


def _view_agrees(rig, uv, xyz, cov, sigma_c, where):
    """Where ``where`` ``(n,)`` (points one camera sees, ``uv (n, C, 2)`` px), whether that
    view agrees with the 3D ``xyz (n, 3)`` m, covariance ``(n, 3, 3)`` m², to within
    :func:`_follow_one_view`'s gate: ``(n,)`` bool, False outside ``where``."""
    out = np.zeros(len(where), bool)
    at = np.flatnonzero(where)
    if at.size:
        out[at] = _follow_one_view(rig, uv[at], xyz[at], cov[at], sigma_c)[2]
    return out


def _surer(carried_cov, predicted_cov, ratio=SURER_VARIANCE_RATIO):
    """Where the other markers' prediction, covariance ``(n, 3, 3)`` m² (NaN: none), is much
    surer than the carried point, covariance ``(n, 3, 3)`` m²: ``(n,)`` bool (the carried
    trace more than ``ratio`` times the prediction's)."""
    have = np.isfinite(predicted_cov).all((-1, -2))
    out = np.zeros(len(carried_cov), bool)
    out[have] = np.trace(carried_cov[have], axis1=1, axis2=2) \
        > ratio * np.trace(predicted_cov[have], axis1=1, axis2=2)
    return out


def _fuse(a, a_cov, b, b_cov):
    """Two independent estimates ``(n, 3)`` m of the same points, covariances ``(n, 3, 3)``
    m², fused: the mean ``(n, 3)`` and covariance ``(n, 3, 3)`` (a Kalman update of ``a``
    with ``b``)."""
    gain = np.swapaxes(np.linalg.solve(a_cov + b_cov, a_cov), 1, 2)   # A (A + B)^-1
    return a + np.einsum("nij,nj->ni", gain, b - a), a_cov - gain @ a_cov


#: a pair of markers whose distance varies by no more than this (sd, m, over the frames both are
#: triangulated) is held near-rigid: one bone's skin sliding (real C. brachyotis: 2.6 mm sd on
#: the humerus, 1.2 mm on the forearm). Looser pairs span a joint that moves, and their distance
#: is no Gaussian about its mean (a wing spread and folded): on lab-like Brown flight 03 using
#: them put 25 of the wingtip's hidden points more than 4 mm off, against 4 without.
RIGID_PAIR_STD = 3e-3


def _pair_distances(tri, tri_cov, min_frames=20, max_std=RIGID_PAIR_STD):
    """Mean and sd ``(M, M)`` m of each marker pair's distance over the frames where both are
    triangulated (``tri (F, M, 3)`` m, covariance ``tri_cov (F, M, 3, 3)`` m²); NaN for a pair
    seen together in fewer than ``min_frames``, or whose distance varies by more than
    ``max_std`` beyond what the two triangulations' noise along it explains (not near-rigid)."""
    M = tri.shape[1]
    seen = np.isfinite(tri).all(-1)
    mean, std = np.full((M, M), np.nan), np.full((M, M), np.nan)
    for a in range(M):
        for b in range(a + 1, M):
            both = seen[:, a] & seen[:, b]
            if both.sum() < min_frames:
                continue
            diff = tri[both, a] - tri[both, b]
            d = np.linalg.norm(diff, axis=-1)
            u = diff / d[:, None]
            noise = np.einsum("ni,nij,nj->n", u, tri_cov[both, a] + tri_cov[both, b], u)
            var = d.var(ddof=1)
            if var - np.nanmean(noise) <= max_std**2:
                mean[a, b] = mean[b, a] = d.mean()
                std[a, b] = std[b, a] = np.sqrt(var)
    return mean, std


def _follow_distances(prior, prior_cov, others, others_var, others_seen, mean, std, j,
                      iterations=4, gate=25.0):
    """A marker that is not triangulated, moved to keep its distances to those that are.

    Each marker triangulated in the frame whose distance to this one the data show near-rigid
    (mean and sd over the frames both are triangulated, :func:`_pair_distances`) is a
    measurement ``|x - n| = mean +- sd``;
    an iterated Kalman update of the carried point ``prior (n, 3)``, covariance
    ``(n, 3, 3)``, with all of them (a distance more than ``sqrt(gate)`` sd of its innovation
    off is not used). ``others (n, M, 3)``: every marker's followed 3D, ``others_var
    (n, M, 3)`` its variance, ``others_seen (n, M)`` where it is triangulated; ``mean, std
    (M,)`` this marker's pair distances; ``j`` its index. Returns the 3D and its covariance.
    """
    use = others_seen & np.isfinite(mean)[None] & np.isfinite(std)[None]
    use[:, j] = False
    others = np.where(use[..., None], others, prior[:, None] + 1.0)    # unused: far, no weight
    x = prior
    for it in range(iterations):
        diff = x[:, None] - others                                      # (n, K, 3)
        r = np.linalg.norm(diff, axis=-1)
        H = diff / r[..., None]
        noise = np.where(use, np.nan_to_num(std)[None] ** 2
                         + np.einsum("nki,nki->nk", H**2, others_var), 1.0)
        H = np.where(use[..., None], H, 0.0)
        S = H @ prior_cov @ np.swapaxes(H, 1, 2) + noise[:, :, None] * np.eye(noise.shape[1])
        innovation = np.where(use, np.nan_to_num(mean)[None] - r
                              - np.einsum("nki,ni->nk", H, prior - x), 0.0)
        if it == 0:     # a distance far off what the data show (a mislabel) is not used
            use &= innovation**2 <= gate * np.diagonal(S, axis1=1, axis2=2)
            continue
        gain = prior_cov @ np.swapaxes(H, 1, 2) @ np.linalg.inv(S)       # (n, 3, K)
        x = prior + np.einsum("nik,nk->ni", gain, innovation)
    return x, prior_cov - gain @ S @ np.swapaxes(gain, 1, 2)


def _follow_one_view(rig, uv, prior, prior_cov, sigma_c, gate=25.0):
    """Points seen by one camera: the prior 3D moved towards that camera's ray.

    One view fixes two of a point's three coordinates (across the ray) and leaves its depth to
    the prior: a Kalman update of the prior ``(n, 3)`` m, covariance ``(n, 3, 3)`` m², with the
    2D point ``uv (n, C, 2)`` px (NaN in all but one camera), linearised at the prior. A point
    more than ``sqrt(gate)`` standard deviations of the innovation off (a mislabelled click) is
    not followed. Returns the 3D ``(n, 3)`` m, its covariance ``(n, 3, 3)`` m² and where the
    view was followed ``(n,)`` (the prior agrees with it to within the gate).
    """
    n = prior.shape[0]
    cam = np.argmax(np.isfinite(uv).all(-1), axis=1)                   # (n,) the one view
    rows = np.arange(n)
    predicted = rig.project(prior[:, None])[rows, cam, 0]               # (n, 2)
    J = projection_jacobian(rig, prior[:, None])[rows, cam, 0]          # (n, 2, 3)
    S = J @ prior_cov @ np.swapaxes(J, 1, 2) + (sigma_c[cam] ** 2)[:, None, None] * np.eye(2)
    innovation = uv[rows, cam] - predicted
    S_inv = np.linalg.inv(S)
    gain = prior_cov @ np.swapaxes(J, 1, 2) @ S_inv                    # (n, 3, 2)
    follow = np.einsum("na,nab,nb->n", innovation, S_inv, innovation) <= gate   # NaN: False
    xyz = np.where(follow[:, None], prior + np.einsum("nia,na->ni", gain, innovation), prior)
    cov = np.where(follow[:, None, None], prior_cov - gain @ S @ np.swapaxes(gain, 1, 2),
                   prior_cov)
    return xyz, cov, follow
