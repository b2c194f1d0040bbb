"""A hidden marker predicted from the markers seen with it: their intercorrelation over the flight.

A wingbeat repeats, so where one marker is, given where the others are, is much the same
from beat to beat: the wingtip's place follows from the wrist's, the 5th digit's and the
shoulder's. Motion-capture gap filling uses this (Gløersen & Federolf 2016, *PLoS ONE*
11:e0152616: missing markers from the principal components of the others). Here the markers'
body-frame positions in a frame are one Gaussian vector ``x (3 M,)``, its mean and covariance
estimated over the flight by expectation-maximisation with missing data (Little & Rubin 2002,
ch. 11): every triangulated marker is data, every other a missing part. A marker not
triangulated in a frame is then predicted by its conditional mean given those that are, with
the conditional covariance:

    x_m | x_o  ~  N( mu_m + S_mo S_oo^-1 (x_o - mu_o),  S_mm - S_mo S_oo^-1 S_om )

The covariance is shrunk towards its diagonal by ``D / (N + D)`` (``D`` coordinates, ``N``
frames), so that a flight with few frames and many markers does not regress on noise; and the
conditional covariance of each marker is scaled so that, on the frames where that marker *is*
triangulated and predicted from the others alone, its squared errors are those it states (a
linear prediction of a curved arc is worse than a Gaussian's own algebra says, the shrinkage
makes it look worse than it is).

The body frame is the track's (:meth:`ArticulatedModel.body_pose`): a wingbeat's periodic
motion is periodic there, whatever the flight path does.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_EXPLAINED", "predict_from_others"]

#: a marker is predicted only where the markers triangulated with it explain at least this
#: fraction of its variance over the flight (``1 - trace(conditional) / trace(marginal)``):
#: on lab-like Brown flights with a quarter of the 2D hidden, the shoulder, sternum and lumbar
#: alone explain 0.05-0.47 of a hand-wing marker's, which put a prediction 60 mm off, stated
#: as 16 mm; wing markers with them explain 0.75-0.88
MIN_EXPLAINED = 0.7


def predict_from_others(tri, R, p, *, min_frames=20, iterations=30,
                        min_explained=MIN_EXPLAINED):
    """Each untriangulated marker's conditional mean and covariance given the triangulated ones.

    Parameters
    ----------
    tri : (F, M, 3) ndarray
        Triangulated markers, world metres; NaN where fewer than two cameras see one.
    R : (F, 3, 3) ndarray
        Body rotation (body -> world); NaN rows for frames without a track.
    p : (F, 3) ndarray
        Body position, metres.
    min_frames : int
        A marker triangulated in fewer frames is neither predicted nor used to predict.
    iterations : int
        EM iterations.
    min_explained : float
        No prediction where the triangulated markers explain less than this fraction of the
        marker's variance (its conditional covariance's trace against its marginal's).

    Returns
    -------
    mean : (F, M, 3) ndarray
        The prediction, world metres; NaN where the marker is triangulated, not modelled, or
        the frame has no triangulated markers that explain it (``min_explained``).
    cov : (F, M, 3, 3) ndarray
        Its covariance, m² (NaN where ``mean`` is).
    """
    F, M, _ = tri.shape
    mean = np.full((F, M, 3), np.nan)
    cov = np.full((F, M, 3, 3), np.nan)
    ok = np.isfinite(R).all((-1, -2)) & np.isfinite(p).all(-1)
    body = np.einsum("fji,fmj->fmi", np.where(ok[:, None, None], R, 0.0),
                     tri - np.where(ok[:, None], p, 0.0)[:, None])
    seen = np.isfinite(body).all(-1) & ok[:, None]
    used = np.flatnonzero(seen.sum(0) >= min_frames)
    frames = np.flatnonzero(ok & seen[:, used].any(1))
    if used.size < 2 or frames.size < min_frames or seen[np.ix_(frames, used)].all():
        return mean, cov                     # (the last: every marker triangulated throughout)
    X = body[np.ix_(frames, used)].reshape(len(frames), -1)              # (N, D)
    observed = np.repeat(seen[np.ix_(frames, used)], 3, axis=1)           # (N, D)
    mu, S = _em_gaussian(X, observed, iterations)
    N, D = X.shape
    shrink = D / (N + D)
    S = (1 - shrink) * S + shrink * np.diag(np.diag(S))
    factor = _calibration(X, observed, mu, S)
    marginal = np.diag(S).reshape(-1, 3).sum(1)          # (n_used,) each marker's total variance
    blocks = observed[:, ::3]                                            # (N, n_used)
    for k, f in enumerate(frames):
        o, missing = observed[k], np.flatnonzero(~blocks[k])
        if missing.size == 0 or not o.any():
            continue
        # all of the frame's untriangulated markers given its triangulated ones at once: each
        # one's conditional is the joint conditional's block (none of them is data)
        m_all, c_all = _conditional(X[k], o, mu, S, ~o)
        for b, a in enumerate(missing):
            rows = slice(3 * b, 3 * b + 3)
            c_b = c_all[rows, rows]
            if np.trace(c_b) > (1 - min_explained) * marginal[a]:
                continue
            mean[f, used[a]] = R[f] @ m_all[rows] + p[f]
            cov[f, used[a]] = factor[a] * R[f] @ c_b @ R[f].T
    return mean, cov


def _conditional(x, observed, mu, S, wanted):
    """Mean ``(..., n_w)`` and covariance ``(n_w, n_w)`` of ``x[..., wanted]`` given
    ``x[..., observed]`` (boolean masks ``(D,)``; ``x (..., D)``, rows sharing the pattern)."""
    o, w = np.flatnonzero(observed), np.flatnonzero(wanted)
    gain = np.linalg.solve(S[np.ix_(o, o)], S[np.ix_(o, w)]).T             # (n_w, n_o)
    m = mu[w] + (x[..., o] - mu[o]) @ gain.T
    c = S[np.ix_(w, w)] - gain @ S[np.ix_(o, w)]
    return m, 0.5 * (c + c.T)


def _em_gaussian(X, observed, iterations):
    """Mean ``(D,)`` and covariance ``(D, D)`` of rows ``X (N, D)`` observed where ``observed``."""
    N, D = X.shape
    mu = np.array([X[observed[:, d], d].mean() for d in range(D)])
    S = np.diag([X[observed[:, d], d].var() + 1e-12 for d in range(D)])
    floor = np.eye(D) * (0.5e-3) ** 2        # the triangulation's noise: keeps S well posed
    patterns, inverse = np.unique(observed, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    groups = [(pattern, np.flatnonzero(~pattern), rows)
              for pattern, rows in zip(patterns, np.split(order, np.flatnonzero(
                  np.diff(inverse[order])) + 1), strict=True) if not pattern.all()]
    for _ in range(iterations):
        filled = np.where(observed, X, 0.0)
        extra = np.zeros((D, D))
        for pattern, m, rows in groups:
            fill, c = _conditional(X[rows], pattern, mu, S, ~pattern)
            filled[np.ix_(rows, m)] = fill
            extra[np.ix_(m, m)] += len(rows) * c
        mu = filled.mean(0)
        centred = filled - mu
        S, before = (centred.T @ centred + extra) / N + floor, S
        # converged to far below the sampling error of a flight's few hundred frames
        if np.max(np.abs(S - before)) <= 1e-4 * np.max(np.diag(S)):
            break
    return mu, S


def _calibration(X, observed, mu, S):
    """Per marker, the ratio of its squared prediction errors to the variances predicted.

    On the frames where a marker is triangulated with at least one other, it is predicted from
    the others alone and the Mahalanobis distance of the error is compared with its 3 degrees
    of freedom; the factor scales the conditional covariance (up where a linear prediction of
    a curved motion errs more than the Gaussian says, down where the shrinkage overstates it).
    Those frames also shaped the mean and covariance, so their errors are smaller than a new
    frame's: the factor is raised by ``N / (N - D)``, the degrees of freedom a regression on
    ``D`` coordinates uses up. Every marker of a frame is left out in turn through the
    precision matrix ``P = S_oo^-1`` of the frame's triangulated set: the error of marker
    ``a`` predicted from the rest is ``P_aa^-1 (P (x_o - mu_o))_a``, its covariance
    ``P_aa^-1``, so its squared Mahalanobis distance is ``y_a^T P_aa^-1 y_a``, ``y = P (x_o -
    mu_o)``: one inverse a frame.
    """
    N, D = X.shape
    n_marker = D // 3
    optimism = N / max(N - D, 1)
    total, count = np.zeros(n_marker), np.zeros(n_marker)
    for k in range(N):
        o = np.flatnonzero(observed[k])
        if o.size < 6:                  # one marker: nothing to predict it from
            continue
        P = np.linalg.inv(S[np.ix_(o, o)])
        y = P @ (X[k, o] - mu[o])
        for b in range(o.size // 3):
            rows = slice(3 * b, 3 * b + 3)
            total[o[3 * b] // 3] += y[rows] @ np.linalg.solve(P[rows, rows], y[rows])
            count[o[3 * b] // 3] += 1
    factor = np.ones(n_marker)
    have = count > 0
    factor[have] = optimism * total[have] / count[have] / 3.0
    return factor
