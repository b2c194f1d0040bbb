"""Independent dense reference: the exact Kalman filter and RTS smoother of a linear model.

Written from the textbook equations (covariance form, Joseph update, explicit solves) with no
code shared with ``batbench.filtering``; used as an oracle by the tests.

Model: ``x_{k+1} = F x_k + w``, ``w ~ N(0, Q)``; ``z_k = H x_k + v``, ``v ~ N(0, R)``. Rows of
``z_k`` that are NaN are missing: the update uses the other rows only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DenseTrack:
    """Dense filter output: ``(T, n)`` means and ``(T, n, n)`` covariances."""

    prior_means: np.ndarray
    prior_covs: np.ndarray
    post_means: np.ndarray
    post_covs: np.ndarray
    log_likelihood: np.ndarray
    nis: np.ndarray


def kalman_filter(initial_mean, initial_cov, F, Q, H, R, measurements) -> DenseTrack:
    """Exact KF; step t updates the prior of t with ``measurements[t]`` then predicts t + 1."""
    measurements = np.asarray(measurements, dtype=float)
    n_step = measurements.shape[0]
    n = len(initial_mean)
    out = {key: [] for key in ("pm", "pc", "m", "c")}
    log_likelihood = np.zeros(n_step)
    nis = np.zeros(n_step)
    mean = np.asarray(initial_mean, dtype=float)
    cov = np.asarray(initial_cov, dtype=float)
    for t in range(n_step):
        if t > 0:
            mean = F @ mean
            cov = F @ cov @ F.T + Q
        out["pm"].append(mean)
        out["pc"].append(cov)
        observed = np.isfinite(measurements[t])
        if observed.any():
            Ho = H[observed]
            Ro = R[np.ix_(observed, observed)]
            innovation = measurements[t, observed] - Ho @ mean
            S = Ho @ cov @ Ho.T + Ro
            K = np.linalg.solve(S, Ho @ cov).T
            mean = mean + K @ innovation
            IKH = np.eye(n) - K @ Ho
            cov = IKH @ cov @ IKH.T + K @ Ro @ K.T
            cov = 0.5 * (cov + cov.T)
            nis[t] = innovation @ np.linalg.solve(S, innovation)
            _, logdet = np.linalg.slogdet(S)
            log_likelihood[t] = -0.5 * (nis[t] + logdet + observed.sum() * np.log(2 * np.pi))
        out["m"].append(mean)
        out["c"].append(cov)
    return DenseTrack(
        np.array(out["pm"]), np.array(out["pc"]), np.array(out["m"]), np.array(out["c"]),
        log_likelihood, nis,
    )


def rts_smoother(track: DenseTrack, F) -> tuple[np.ndarray, np.ndarray]:
    """Exact RTS smoother over a :func:`kalman_filter` track: ``(T, n)`` means, covariances."""
    means = track.post_means.copy()
    covs = track.post_covs.copy()
    for k in range(len(means) - 2, -1, -1):
        predicted_cov = track.prior_covs[k + 1]
        gain = np.linalg.solve(predicted_cov, F @ track.post_covs[k]).T  # P F^T Ppred^-1
        means[k] = track.post_means[k] + gain @ (means[k + 1] - track.prior_means[k + 1])
        covs[k] = track.post_covs[k] + gain @ (covs[k + 1] - predicted_cov) @ gain.T
    return means, covs
