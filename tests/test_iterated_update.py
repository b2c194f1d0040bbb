"""Iterated posterior linearisation: exact on linear models, better than one UKF step when the
prior is wide and the measurement nonlinear."""

from __future__ import annotations

import numpy as np
import pytest
from kalman_oracle import kalman_filter

from batbench.errors import InputError
from batbench.filtering import Gaussian, ScaledUnscentedTransform, iterated_update, update


def test_linear_measurement_equals_the_kalman_update():
    rng = np.random.default_rng(0)
    n, m = 5, 7
    A = rng.normal(size=(n, n))
    prior = Gaussian.from_covariance(rng.normal(size=n), A @ A.T + np.eye(n))
    H = rng.normal(size=(m, n))
    std = rng.uniform(0.5, 2.0, m)
    z = rng.normal(size=m)
    z[2] = np.nan
    res = iterated_update(prior, z, lambda x: x @ H.T, std)
    used = np.isfinite(z)
    P, Hu, R = prior.covariance, H[used], np.diag(std[used] ** 2)
    S = Hu @ P @ Hu.T + R
    K = np.linalg.solve(S, Hu @ P).T
    innov = z[used] - Hu @ prior.mean
    np.testing.assert_allclose(res.posterior.mean, prior.mean + K @ innov, rtol=1e-10)
    np.testing.assert_allclose(res.posterior.covariance, P - K @ S @ K.T, rtol=1e-9, atol=1e-12)
    assert res.nis == pytest.approx(innov @ np.linalg.solve(S, innov), rel=1e-10)
    ll = -0.5 * (res.nis + np.linalg.slogdet(2 * np.pi * S)[1])
    assert res.log_likelihood == pytest.approx(ll, rel=1e-10)
    assert res.n_observed == used.sum() and res.iterations <= 2
    ukf = update(prior, z, lambda x: x @ H.T, std)
    np.testing.assert_allclose(res.posterior.mean, ukf.posterior.mean, rtol=1e-9)


def test_wide_prior_nonlinear_measurement_converges_to_the_map():
    """Range-and-angle measurement of a point known only roughly: iterate to the mode."""
    truth = np.array([3.0, 4.0])
    prior = Gaussian(np.array([1.0, 1.0]), np.diag([3.0, 3.0]))

    def h(x):
        return np.stack([np.hypot(x[:, 0], x[:, 1]), np.arctan2(x[:, 1], x[:, 0])], axis=1)

    std = np.array([0.01, 0.002])
    z = h(truth[None])[0]
    scheme = ScaledUnscentedTransform(alpha=0.5)
    it = iterated_update(prior, z, h, std, scheme=scheme, max_iterations=20, tolerance=1e-9)
    once = update(prior, z, h, std, scheme=scheme)
    err_it = np.linalg.norm(it.posterior.mean - truth)
    err_once = np.linalg.norm(once.posterior.mean - truth)
    assert err_it < 0.02 < err_once
    assert it.iterations > 1


def test_bad_shapes():
    prior = Gaussian(np.zeros(2), np.eye(2))
    with pytest.raises(InputError, match="do not fit"):
        iterated_update(prior, np.zeros(3), lambda x: x, np.ones(2))
    with pytest.raises(InputError, match="do not fit"):
        iterated_update(prior, np.zeros(3), lambda x: x, np.eye(2))


def test_measured_leading_states_give_the_same_posterior():
    """A measurement of the first 3 of 6 entries (a point's range and angles; the rest are
    rates): iterating on the 7 points that probe them equals iterating on all 13."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6))
    prior = Gaussian.from_covariance(np.array([3.0, 4.0, 1.0, 0.5, -0.2, 0.1]),
                                     0.3 * A @ A.T + 0.1 * np.eye(6))

    def range_and_angles(x):
        p = x[..., :3]
        return np.stack([np.linalg.norm(p, axis=-1), np.arctan2(p[..., 1], p[..., 0]),
                         np.arctan2(p[..., 2], np.hypot(p[..., 0], p[..., 1]))], axis=-1)

    z = range_and_angles(np.array([3.3, 3.8, 1.2])) + np.array([0.01, -0.002, 0.003])
    std = np.array([0.02, 0.005, 0.005])
    full = iterated_update(prior, z, range_and_angles, std)
    leading = iterated_update(prior, z, range_and_angles, std, n_measured_states=3)
    assert full.iterations == leading.iterations > 1
    np.testing.assert_allclose(leading.posterior.mean, full.posterior.mean, rtol=1e-10)
    np.testing.assert_allclose(leading.posterior.covariance, full.posterior.covariance,
                               rtol=1e-9, atol=1e-13)
    assert leading.nis == pytest.approx(full.nis, rel=1e-9)
    assert leading.log_likelihood == pytest.approx(full.log_likelihood, rel=1e-9)
    with pytest.raises(InputError, match="n_measured_states must be an integer"):
        iterated_update(prior, z, range_and_angles, std, n_measured_states=7)


def test_correlated_noise_factor_equals_the_kalman_update():
    """A full noise factor (correlated rows, one dropped) against the dense Kalman oracle."""
    rng = np.random.default_rng(3)
    n, m = 5, 8
    A = rng.normal(size=(n, n))
    prior = Gaussian.from_covariance(rng.normal(size=n), A @ A.T + np.eye(n))
    H = rng.normal(size=(m, n))
    G = rng.normal(size=(m, 3))
    noise_cov = np.diag(rng.uniform(0.3, 1.0, m)) + G @ G.T          # shared errors
    z = rng.normal(size=m)
    z[5] = np.nan
    res = iterated_update(prior, z, lambda x: x @ H.T, np.linalg.cholesky(noise_cov))
    exact = kalman_filter(prior.mean, prior.covariance, np.eye(n), np.zeros((n, n)), H,
                          noise_cov, z[None])
    np.testing.assert_allclose(res.posterior.mean, exact.post_means[0], rtol=1e-9)
    np.testing.assert_allclose(res.posterior.covariance, exact.post_covs[0], rtol=1e-8,
                               atol=1e-11)
    assert res.nis == pytest.approx(exact.nis[0], rel=1e-9)
    assert res.log_likelihood == pytest.approx(exact.log_likelihood[0], rel=1e-9)
    ukf = update(prior, z, lambda x: x @ H.T, np.linalg.cholesky(noise_cov))
    np.testing.assert_allclose(res.posterior.mean, ukf.posterior.mean, rtol=1e-8)
