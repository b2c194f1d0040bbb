"""Tests of batbench.filtering: oracles (exact KF, filterpy), invariants, errors, benchmark."""

from __future__ import annotations

import doctest
import importlib
import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from kalman_oracle import kalman_filter

from batbench.errors import FactorizationError, InputError, NumericalError
from batbench.filtering import (
    Gaussian,
    LinearTransition,
    ScaledUnscentedTransform,
    SquareRootUKF,
    UnitNormConstraint,
    chi_square_interval,
    cholupdate,
    lower_factor_from_rows,
    nees,
    nis,
    predict,
    predict_with_record,
    update,
)

REPO = Path(__file__).resolve().parents[1]


def relative_error(actual, expected) -> float:
    """``max |actual - expected| / max |expected|``."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    return float(np.max(np.abs(actual - expected)) / np.max(np.abs(expected)))


def random_factor(rng, n, scale=1.0):
    draws = rng.standard_normal((n, 3 * n))
    return np.linalg.cholesky(scale * draws @ draws.T / (3 * n))


# --------------------------------------------------------------------------------------------
# Gaussian and sigma points
# --------------------------------------------------------------------------------------------


def test_gaussian_rejects_bad_factors():
    with pytest.raises(InputError, match="shape"):
        Gaussian(np.zeros(3), np.eye(2))
    with pytest.raises(InputError, match="lower triangular"):
        Gaussian(np.zeros(2), [[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(InputError, match="non-negative diagonal"):
        Gaussian(np.zeros(2), [[-1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(InputError, match="finite"):
        Gaussian([np.nan, 0.0], np.eye(2))
    with pytest.raises(FactorizationError) as caught:
        Gaussian.from_covariance(np.zeros(2), [[1.0, 2.0], [2.0, 1.0]])
    assert caught.value.step == "Gaussian.from_covariance"


def test_gaussian_batch_indexing_round_trips():
    rng = np.random.default_rng(0)
    singles = [Gaussian(rng.standard_normal(3), random_factor(rng, 3)) for _ in range(4)]
    batch = Gaussian.stack(singles)
    assert len(batch) == 4 and batch.batch_shape == (4,)
    np.testing.assert_array_equal(batch[2].chol_cov, singles[2].chol_cov)
    np.testing.assert_allclose(batch.std[1], np.sqrt(np.diag(singles[1].covariance)))
    with pytest.raises(TypeError):
        len(singles[0])


@pytest.mark.parametrize(
    "alpha, beta, kappa", [(1.0, 2.0, 0.0), (0.5, 2.0, 0.0), (1e-3, 2.0, 0.0), (0.8, 0.0, 1.0)]
)
def test_sigma_points_equal_filterpy_and_reproduce_the_moments(alpha, beta, kappa):
    rng = np.random.default_rng(1)
    n = 5
    gaussian = Gaussian(rng.standard_normal(n), random_factor(rng, n))
    scheme = ScaledUnscentedTransform(alpha=alpha, beta=beta, kappa=kappa)
    sigma = scheme.sigma_points(gaussian)
    reference = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
    expected_points = reference.sigma_points(gaussian.mean, gaussian.covariance)
    assert sigma.points.shape == (2 * n + 1, n)
    np.testing.assert_allclose(sigma.points, expected_points, rtol=1e-12, atol=1e-12)
    # filterpy forms n + lambda as n + (alpha^2 (n + kappa) - n): eps / alpha^2 relative error
    weight_rtol = max(1e-12, 1e-14 / alpha**2)
    np.testing.assert_allclose(sigma.weights.mean, reference.Wm, rtol=weight_rtol)
    np.testing.assert_allclose(sigma.weights.covariance, reference.Wc, rtol=weight_rtol)
    # invariant: the weighted sample reproduces the mean and the covariance
    np.testing.assert_allclose(sigma.weights.mean.sum(), 1.0, rtol=weight_rtol)
    mean = sigma.weights.mean @ sigma.points
    deviations = sigma.points - gaussian.mean
    cov = (deviations * sigma.weights.covariance[:, None]).T @ deviations
    np.testing.assert_allclose(mean, gaussian.mean, atol=1e-9 / alpha**2)
    np.testing.assert_allclose(cov, gaussian.covariance, atol=1e-12)


def test_default_scheme_has_no_negative_weight_at_bat_size():
    weights = ScaledUnscentedTransform().weights(106)
    assert weights.mean.min() >= 0 and weights.covariance.min() >= 0
    assert ScaledUnscentedTransform(alpha=1e-3).weights(106).covariance[0] < -1e5
    with pytest.raises(InputError, match="kappa"):
        ScaledUnscentedTransform(kappa=-3.0).weights(3)
    with pytest.raises(InputError, match="alpha"):
        ScaledUnscentedTransform(alpha=0.0)


# --------------------------------------------------------------------------------------------
# Square-root kernels
# --------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    weight=st.floats(-0.9, 5.0).filter(lambda w: abs(w) > 1e-3),
)
def test_cholupdate_matches_dense_cholesky(n, seed, weight):
    rng = np.random.default_rng(seed)
    factor = random_factor(rng, n)
    vector = rng.standard_normal(n)
    vector *= 0.9 / np.linalg.norm(np.linalg.solve(factor, vector))  # |L^-1 v| = 0.9
    updated = cholupdate(factor, vector, weight=weight)
    expected = factor @ factor.T + weight * np.outer(vector, vector)
    np.testing.assert_allclose(updated, np.linalg.cholesky(expected), rtol=1e-9, atol=1e-12)
    assert not np.triu(updated, 1).any() and np.all(np.diag(updated) > 0)


def test_cholupdate_raises_on_impossible_downdate():
    with pytest.raises(FactorizationError) as caught:
        cholupdate(np.eye(2), np.array([1.0, 1.0]), weight=-1.0, step="my step")
    assert caught.value.step == "my step"
    assert caught.value.condition_estimate == np.inf
    assert "not positive definite" in str(caught.value)
    with pytest.raises(FactorizationError, match="singular"):
        cholupdate(np.diag([1.0, 0.0]), np.array([1.0, 1.0]))


def test_factorization_error_survives_pickling():
    error = FactorizationError("boom", step="update: x", condition_estimate=3.0)
    copy = pickle.loads(pickle.dumps(error))
    assert (str(copy), copy.step, copy.condition_estimate) == ("boom", "update: x", 3.0)


def test_lower_factor_from_rows_matches_dense_and_flags_singular():
    rng = np.random.default_rng(2)
    rows = rng.standard_normal((9, 4))
    block = random_factor(rng, 4)
    factor = lower_factor_from_rows(rows, lower_block=block)
    np.testing.assert_allclose(factor @ factor.T, rows.T @ rows + block @ block.T, rtol=1e-12)
    assert not np.triu(factor, 1).any() and np.all(np.diag(factor) > 0)
    # the block's upper triangle is ignored, in either memory order
    junk = block + np.triu(np.ones((4, 4)), 1)
    for layout in (np.ascontiguousarray, np.asfortranarray):
        np.testing.assert_array_equal(lower_factor_from_rows(rows, lower_block=layout(junk)),
                                      factor)
    with pytest.raises(FactorizationError, match="singular") as caught:
        lower_factor_from_rows(rows[:2], step="rank two")
    assert caught.value.step == "rank two"


# --------------------------------------------------------------------------------------------
# Linear-Gaussian models: the filter equals the exact Kalman filter
# --------------------------------------------------------------------------------------------


def linear_problem(seed, *, n=4, n_z=3, n_step=60, missing=0.3):
    rng = np.random.default_rng(seed)
    F = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    H = rng.standard_normal((n_z, n))
    chol_Q = random_factor(rng, n, 0.05)
    chol_R = random_factor(rng, n_z, 0.2)
    x = rng.standard_normal(n)
    measurements = np.empty((n_step, n_z))
    for t in range(n_step):
        if t:
            x = F @ x + chol_Q @ rng.standard_normal(n)
        measurements[t] = H @ x + chol_R @ rng.standard_normal(n_z)
    measurements[rng.random(measurements.shape) < missing] = np.nan
    measurements[7] = np.nan  # a step with nothing observed
    initial = Gaussian(np.zeros(n), random_factor(rng, n, 2.0))
    return dict(F=F, H=H, chol_Q=chol_Q, chol_R=chol_R, z=measurements, initial=initial)


def assert_equals_kalman(result, reference, rtol):
    assert relative_error(result.priors.mean, reference.prior_means) < rtol
    assert relative_error(result.posteriors.mean, reference.post_means) < rtol
    assert relative_error(result.priors.covariance, reference.prior_covs) < rtol
    assert relative_error(result.posteriors.covariance, reference.post_covs) < rtol
    np.testing.assert_allclose(result.log_likelihood, reference.log_likelihood, rtol=rtol,
                               atol=rtol)
    np.testing.assert_allclose(result.nis, reference.nis, rtol=rtol, atol=rtol)


@pytest.mark.parametrize(
    "scheme",
    [ScaledUnscentedTransform(), ScaledUnscentedTransform(alpha=0.5),
     ScaledUnscentedTransform(alpha=0.3, beta=0.0, kappa=1.0)],
    ids=["default", "negative-W0", "small-alpha"],
)
@pytest.mark.parametrize("noise_form", ["factor", "std"])
def test_filter_equals_exact_kalman_filter_with_missing_rows(scheme, noise_form):
    p = linear_problem(3)
    if noise_form == "std":
        p["chol_R"] = np.diag([0.3, 0.5, 0.7])
    noise = p["chol_R"] if noise_form == "factor" else np.diag(p["chol_R"]).copy()
    ukf = SquareRootUKF(
        lambda x: x @ p["F"].T, lambda x: x @ p["H"].T, p["chol_Q"],
        measurement_noise=noise, scheme=scheme,
    )
    result = ukf.filter(p["initial"], p["z"])
    R = p["chol_R"] @ p["chol_R"].T
    reference = kalman_filter(p["initial"].mean, p["initial"].covariance, p["F"],
                              p["chol_Q"] @ p["chol_Q"].T, p["H"], R, p["z"])
    assert_equals_kalman(result, reference, rtol=1e-9)
    assert result.n_observed[7] == 0 and result.nis[7] == 0
    np.testing.assert_array_equal(result.n_observed, np.isfinite(p["z"]).sum(axis=1))
    assert np.all(np.isnan(result.innovation[~np.isfinite(p["z"])]))


@pytest.mark.parametrize("noise_scale", [1.0, 1e-4], ids=["low-information", "high-information"])
def test_information_update_takes_the_accurate_route(noise_scale, monkeypatch):
    """The information form factors by Cholesky when it is well conditioned, else by QR.

    Precise measurements (``noise_scale`` 1e-4: information trace ~1e8) take the QR, the
    default noise the Cholesky; each route is also forced. The automatic route must equal
    the exact Kalman filter where it is taken; forced on the precise problem the Cholesky loses
    digits (which is why it is not taken there).
    """
    from batbench.filtering import ukf as ukf_module

    p = linear_problem(21, n=6, n_z=5)
    noise_std = noise_scale * np.array([0.3, 0.5, 0.7, 0.4, 0.6])
    reference = kalman_filter(p["initial"].mean, p["initial"].covariance, p["F"],
                              p["chol_Q"] @ p["chol_Q"].T, p["H"], np.diag(noise_std**2),
                              p["z"])
    ukf = SquareRootUKF(lambda x: x @ p["F"].T, lambda x: x @ p["H"].T, p["chol_Q"],
                        measurement_noise=noise_std)
    calls = {"cholesky": 0, "qr": 0}
    for name, key in (("_information_by_cholesky", "cholesky"), ("_information_by_qr", "qr")):
        kernel = getattr(ukf_module, name)

        def counted(*args, _kernel=kernel, _key=key, **kwargs):
            calls[_key] += 1
            return _kernel(*args, **kwargs)

        monkeypatch.setattr(ukf_module, name, counted)
    errors = {}
    for route, limit in (("automatic", ukf_module._CHOLESKY_INFORMATION_LIMIT),
                         ("qr", -np.inf), ("cholesky", np.inf)):
        monkeypatch.setattr(ukf_module, "_CHOLESKY_INFORMATION_LIMIT", limit)
        before = dict(calls)
        result = ukf.filter(p["initial"], p["z"])
        errors[route] = max(relative_error(result.posteriors.covariance, reference.post_covs),
                            relative_error(result.posteriors.mean, reference.post_means))
        taken = {key: calls[key] - before[key] for key in calls}
        expected = {"automatic": "cholesky" if noise_scale == 1.0 else "qr"}.get(route, route)
        assert taken[expected] > 0 and taken[expected] == sum(taken.values())
        if route == "automatic":
            assert_equals_kalman(result, reference, rtol=1e-9)
    if noise_scale == 1.0:  # well conditioned: both routes are exact
        assert max(errors.values()) < 1e-9
    else:  # why the limit: a Cholesky of information with trace ~1e8 loses ~1e-8
        assert errors["qr"] < 1e-9 < errors["cholesky"]


@pytest.mark.parametrize("alpha", [1.0, 0.5], ids=["information-form", "array-form"])
def test_innovation_factor_equals_dense_innovation_covariance(alpha):
    p = linear_problem(12, missing=0.0)
    prior = p["initial"]
    result = update(prior, p["z"][0], lambda x: x @ p["H"].T, p["chol_R"],
                    scheme=ScaledUnscentedTransform(alpha=alpha))
    expected = p["H"] @ prior.covariance @ p["H"].T + p["chol_R"] @ p["chol_R"].T
    factor = result.chol_innovation_cov
    assert not np.triu(factor, 1).any() and np.all(np.diag(factor) > 0)
    np.testing.assert_allclose(factor @ factor.T, expected, rtol=1e-12)
    assert result.chol_innovation_cov is factor  # computed once


def test_per_step_measurement_std_equals_constant_noise():
    p = linear_problem(13)
    std = np.array([0.3, 0.5, 0.7])
    ukf = SquareRootUKF(lambda x: x @ p["F"].T, lambda x: x @ p["H"].T, p["chol_Q"],
                        measurement_noise=std)
    constant = ukf.filter(p["initial"], p["z"])
    per_step = ukf.filter(p["initial"], p["z"],
                          measurement_std=np.where(np.isfinite(p["z"]), std, np.nan))
    np.testing.assert_allclose(per_step.posteriors.mean, constant.posteriors.mean, rtol=1e-13)
    doubled = ukf.filter(p["initial"], p["z"], measurement_std=np.broadcast_to(2 * std,
                                                                                 p["z"].shape))
    assert np.all(doubled.posteriors.std[1:] > constant.posteriors.std[1:])
    with pytest.raises(InputError, match="not both"):
        ukf.filter(p["initial"], p["z"], measurement_noise=std,
                   measurement_std=np.ones(p["z"].shape))


def test_augmented_noise_equals_additive_kalman_filter():
    p = linear_problem(4)
    n, n_w = 4, 2
    rng = np.random.default_rng(40)
    G = rng.standard_normal((n, n_w))
    chol_W = np.diag([0.3, 0.2])

    def transition(points):  # (n_sigma, n + n_w): state then noise
        return points[:, :n] @ p["F"].T + points[:, n:] @ G.T

    ukf = SquareRootUKF(transition, lambda x: x @ p["H"].T, p["chol_Q"],
                        measurement_noise=p["chol_R"], augmented_noise_chol=chol_W)
    result = ukf.filter(p["initial"], p["z"])
    Q = p["chol_Q"] @ p["chol_Q"].T + G @ chol_W @ chol_W.T @ G.T
    reference = kalman_filter(p["initial"].mean, p["initial"].covariance, p["F"], Q, p["H"],
                              p["chol_R"] @ p["chol_R"].T, p["z"])
    assert_equals_kalman(result, reference, rtol=1e-9)


def test_large_negative_zeroth_weight_at_n100_still_exact_on_a_linear_model():
    """alpha = 1e-3 at n = 100: W0 = -1e6; the downdate is possible, so it must succeed."""
    rng = np.random.default_rng(5)
    n, n_z = 100, 20
    F = np.linalg.qr(rng.standard_normal((n, n)))[0]
    H = rng.standard_normal((n_z, n)) / np.sqrt(n)
    prior = Gaussian(rng.standard_normal(n), random_factor(rng, n))
    scheme = ScaledUnscentedTransform(alpha=1e-3)
    chol_Q = 0.1 * np.eye(n)
    predicted = predict(prior, lambda x: x @ F.T, chol_Q, scheme=scheme)
    expected_cov = F @ prior.covariance @ F.T + chol_Q @ chol_Q.T
    # the scaled transform itself cancels ~1e6-fold in the mean: accuracy ~1e-16 * 1e6
    assert relative_error(predicted.covariance, expected_cov) < 1e-7
    z = rng.standard_normal(n_z)
    result = update(predicted, z, lambda x: x @ H.T, np.full(n_z, 0.5), scheme=scheme)
    reference = kalman_filter(predicted.mean, predicted.covariance, F, chol_Q, H,
                              0.25 * np.eye(n_z), z[None])
    assert relative_error(result.posterior.mean, reference.post_means[0]) < 1e-7
    assert relative_error(result.posterior.covariance, reference.post_covs[0]) < 1e-7
    assert np.all(np.isfinite(result.posterior.chol_cov))


def test_impossible_downdate_raises_with_step_name_never_nan():
    """A transform whose weights imply a negative variance (beta = 0, kappa < 0, an even map)."""
    scheme = ScaledUnscentedTransform(alpha=0.5, beta=0.0, kappa=-0.5)
    prior = Gaussian(np.zeros(1), np.eye(1))
    with pytest.raises(FactorizationError) as caught:
        predict(prior, lambda x: x**2, None, scheme=scheme)
    assert caught.value.step.startswith("predict: downdate by sigma point 0")
    assert caught.value.condition_estimate == np.inf
    with pytest.raises(FactorizationError) as caught:
        update(prior, [0.0], lambda x: np.cos(3 * x), [1e-3], scheme=scheme)
    assert caught.value.step.startswith("update: downdate by sigma point 0")


# --------------------------------------------------------------------------------------------
# A nonlinear model: equals filterpy's UnscentedKalmanFilter
# --------------------------------------------------------------------------------------------

BEACONS = np.array([[-5.0, 5.0], [5.0, -5.0], [-5.0, -5.0]])
DT = 0.1


def drag_transition(x):
    """Planar motion with quadratic drag; ``(..., 4) -> (..., 4)`` ([x, y, vx, vy])."""
    position, velocity = x[..., :2], x[..., 2:]
    speed = np.linalg.norm(velocity, axis=-1, keepdims=True)
    return np.concatenate(
        [position + DT * velocity, velocity - DT * 0.05 * speed * velocity], axis=-1
    )


def range_bearing(x):
    """Range and bearing to three beacons; ``(..., 4) -> (..., 6)``."""
    delta = x[..., None, :2] - BEACONS
    ranges = np.linalg.norm(delta, axis=-1)
    bearings = np.arctan2(delta[..., 1], delta[..., 0])
    return np.concatenate([ranges, bearings], axis=-1)


def nonlinear_problem(seed, n_step=100):
    rng = np.random.default_rng(seed)
    chol_Q = np.diag([0.01, 0.01, 0.05, 0.05])
    noise_std = np.array([0.1, 0.1, 0.1, 0.02, 0.02, 0.02])
    x = np.array([3.0, 2.0, 0.6, 0.4])
    measurements = np.empty((n_step, 6))
    for t in range(n_step):
        if t:
            x = drag_transition(x) + chol_Q @ rng.standard_normal(4)
        measurements[t] = range_bearing(x) + noise_std * rng.standard_normal(6)
    measurements[rng.random(measurements.shape) < 0.3] = np.nan
    measurements[[10, 11, n_step // 2]] = np.nan
    initial = Gaussian([2.5, 2.5, 0.5, 0.5], np.diag([0.5, 0.5, 0.2, 0.2]))
    return chol_Q, noise_std, measurements, initial


def run_filterpy(scheme, chol_Q, noise_std, measurements, initial):
    points = MerweScaledSigmaPoints(4, alpha=scheme.alpha, beta=scheme.beta, kappa=scheme.kappa)
    ukf = UnscentedKalmanFilter(dim_x=4, dim_z=6, dt=DT, hx=range_bearing,
                                fx=lambda x, dt: drag_transition(x), points=points)
    ukf.x = initial.mean.copy()
    ukf.P = initial.covariance
    ukf.Q = chol_Q @ chol_Q.T
    priors, posteriors = [], []
    for t, z in enumerate(measurements):
        if t:
            ukf.predict()
        else:  # filterpy updates the sigma points of the last predict
            ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
        priors.append((ukf.x.copy(), ukf.P.copy()))
        used = np.isfinite(z)
        if used.any():
            ukf.update(z[used], R=np.diag(noise_std[used] ** 2),
                       hx=lambda x, used=used: range_bearing(x)[used])
        posteriors.append((ukf.x.copy(), ukf.P.copy()))
    return priors, posteriors


@pytest.mark.parametrize(
    "scheme",
    [ScaledUnscentedTransform(), ScaledUnscentedTransform(alpha=0.5),
     ScaledUnscentedTransform(alpha=0.5, kappa=0.5), ScaledUnscentedTransform(alpha=0.3, beta=0)],
    ids=["default", "negative-covariance-W0", "negative-mean-W0", "strongly-negative-W0"],
)
@pytest.mark.parametrize("n_measured_states", [None, 2, 3], ids=["all", "positions", "three"])
def test_nonlinear_filter_equals_filterpy(scheme, n_measured_states, monkeypatch):
    """Default weights take the information-form update, a negative covariance weight the
    array form with a downdate; both must equal filterpy's dense UKF. The range-bearing
    measurement reads the positions only, so ``n_measured_states`` 2 (or 3) must change
    nothing; folding points into the centre can make its weight positive (information form);
    the strongly negative one stays negative (array form, on the unfolded points)."""
    from batbench.filtering import ukf as ukf_module

    unfolded = []
    original = ukf_module._unfolded
    monkeypatch.setattr(ukf_module, "_unfolded",
                        lambda *args: unfolded.append(1) or original(*args))
    chol_Q, noise_std, measurements, initial = nonlinear_problem(6)
    ukf = SquareRootUKF(drag_transition, range_bearing, chol_Q, measurement_noise=noise_std,
                        scheme=scheme, n_measured_states=n_measured_states)
    result = ukf.filter(initial, measurements)
    weights = scheme.weights(4).covariance
    if n_measured_states is None:
        assert not unfolded
    else:  # the folded centre weight decides the form
        assert bool(unfolded) == (weights[0] + 2 * (4 - n_measured_states) * weights[1] < 0)
    priors, posteriors = run_filterpy(scheme, chol_Q, noise_std, measurements, initial)
    for t in range(len(measurements)):
        assert relative_error(result.priors.mean[t], priors[t][0]) < 1e-8
        assert relative_error(result.priors[t].covariance, priors[t][1]) < 1e-8
        assert relative_error(result.posteriors.mean[t], posteriors[t][0]) < 1e-8
        assert relative_error(result.posteriors[t].covariance, posteriors[t][1]) < 1e-8


# --------------------------------------------------------------------------------------------
# Monte Carlo consistency on a pendulum
# --------------------------------------------------------------------------------------------

PENDULUM_DT = 0.05


def pendulum_transition(x):
    """``(..., 2) -> (..., 2)``: angle (rad) and angular rate (rad/s), g / L = 9.81 / s^2."""
    angle, rate = x[..., 0], x[..., 1]
    return np.stack(
        [angle + PENDULUM_DT * rate, rate - PENDULUM_DT * 9.81 * np.sin(angle)], axis=-1
    )


def pendulum_measurement(x):
    """Horizontal position of the bob on a unit rod, ``(..., 2) -> (..., 1)``."""
    return np.sin(x[..., :1])


def pendulum_runs(filter_noise_scale, *, n_run=40, n_step=100, seed=7):
    rng = np.random.default_rng(seed)
    chol_Q = np.diag([0.01, 0.05])
    noise_std = np.array([0.05])
    initial = Gaussian([1.0, 0.0], np.diag([0.2, 0.2]))
    ukf = SquareRootUKF(pendulum_transition, pendulum_measurement,
                        filter_noise_scale * chol_Q,
                        measurement_noise=filter_noise_scale * noise_std)
    nees_values, nis_values, dofs = [], [], []
    for _ in range(n_run):
        x = initial.mean + initial.chol_cov @ rng.standard_normal(2)
        truth, measurements = [], []
        for t in range(n_step):
            if t:
                x = pendulum_transition(x) + chol_Q @ rng.standard_normal(2)
            truth.append(x)
            measurements.append(pendulum_measurement(x) + noise_std * rng.standard_normal(1))
        result = ukf.filter(initial, np.array(measurements))
        nees_values.append(nees(np.array(truth), result.posteriors))
        nis_values.append(result.nis)
        dofs.append(result.n_observed)
    return np.array(nees_values), np.array(nis_values), np.array(dofs)


def fraction_inside(values, interval) -> float:
    return float(np.mean((values >= interval.lower) & (values <= interval.upper)))


def test_monte_carlo_nees_and_nis_inside_chi_square_bounds():
    """Bar-Shalom's test: run averages (independent runs) against chi2(n * n_run) / n_run.

    At each step the average over runs of a consistent filter's NEES is chi2(2 n_run) / n_run;
    the average over steps as well, with a smaller spread (steps are correlated, so a
    chi2(2 n_run n_step) interval would be too narrow to be valid): the per-step interval is a
    conservative interval for the overall average.
    """
    nees_values, nis_values, dofs = pendulum_runs(1.0, n_run=50)
    n_run = nees_values.shape[0]
    assert np.all(dofs == 1)
    nees_interval = chi_square_interval(2, n_sample=n_run)
    nis_interval = chi_square_interval(1, n_sample=n_run)
    assert nees_interval.contains(nees_values.mean()), (nees_interval, nees_values.mean())
    assert nis_interval.contains(nis_values.mean()), (nis_interval, nis_values.mean())
    # expected 95 % of the steps; correlated steps make the fraction itself noisy
    assert fraction_inside(nees_values.mean(axis=0), nees_interval) >= 0.85
    assert fraction_inside(nis_values.mean(axis=0), nis_interval) >= 0.85


def test_consistency_check_flags_an_overconfident_filter():
    nees_values, nis_values, _ = pendulum_runs(0.5, n_run=10)
    assert not chi_square_interval(2, n_sample=10).contains(nees_values.mean())
    assert not chi_square_interval(1, n_sample=10).contains(nis_values.mean())
    assert fraction_inside(nees_values.mean(axis=0), chi_square_interval(2, n_sample=10)) < 0.5


def test_nees_and_nis_helpers_match_dense_formulas():
    rng = np.random.default_rng(8)
    gaussians = Gaussian.stack([Gaussian(rng.standard_normal(3), random_factor(rng, 3))
                                for _ in range(5)])
    truth = rng.standard_normal((5, 3))
    expected = [
        (truth[i] - gaussians.mean[i]) @ np.linalg.solve(gaussians[i].covariance,
                                                         truth[i] - gaussians.mean[i])
        for i in range(5)
    ]
    np.testing.assert_allclose(nees(truth, gaussians), expected, rtol=1e-12)
    np.testing.assert_allclose(nis(truth - gaussians.mean, gaussians.chol_cov), expected,
                               rtol=1e-12)
    with pytest.raises(InputError):
        nees(truth[:, :2], gaussians)


# --------------------------------------------------------------------------------------------
# Long ill-conditioned run
# --------------------------------------------------------------------------------------------


def test_ten_thousand_steps_at_condition_1e10_keep_a_valid_factor():
    """Two rotating directions of variance ~1e2 and a random walk of variance ~1e-10.

    The small direction decouples: process and measurement variance 1e-10 each, so its
    steady-state posterior variance is ``1e-10 (sqrt(5) - 1) / 2`` exactly.
    """
    rng = np.random.default_rng(9)
    basis = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    angle = 0.01
    turn = np.eye(3)
    turn[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    F = basis @ turn @ basis.T
    chol_Q = np.linalg.cholesky(basis @ np.diag([1.0, 1.0, 1e-10]) @ basis.T)
    H = basis[:, [0, 2]].T
    noise_std = np.array([100.0, 1e-5])
    n_step = 10_000
    measurements = rng.standard_normal((n_step, 2)) * noise_std
    measurements[rng.random(n_step) < 0.2, 0] = np.nan
    ukf = SquareRootUKF(lambda x: x @ F.T, lambda x: x @ H.T, chol_Q,
                        measurement_noise=noise_std)
    initial = Gaussian(np.zeros(3), np.diag([1.0, 1e-3, 1e-5]))
    result = ukf.filter(initial, measurements)
    for factors in (result.priors.chol_cov, result.posteriors.chol_cov):
        assert np.all(np.isfinite(factors))
        assert not np.any(np.triu(factors, 1))
        assert np.all(np.diagonal(factors, axis1=1, axis2=2) > 0)
    assert np.all(np.isfinite(result.posteriors.mean))
    assert np.min(np.linalg.cond(result.posteriors.covariance[-100:])) > 1e10
    small_direction_variance = np.sum((basis[:, 2] @ result.posteriors.chol_cov[-1]) ** 2)
    assert small_direction_variance == pytest.approx(1e-10 * (np.sqrt(5) - 1) / 2, rel=1e-7)
    reference = kalman_filter(initial.mean, initial.covariance, F, chol_Q @ chol_Q.T, H,
                              np.diag(noise_std**2), measurements)
    np.testing.assert_allclose(result.posteriors.std[-1],
                               np.sqrt(np.diag(reference.post_covs[-1])), rtol=1e-6)


# --------------------------------------------------------------------------------------------
# Errors, constraints, mask
# --------------------------------------------------------------------------------------------


def test_bad_shapes_and_values_give_clear_errors():
    prior = Gaussian(np.zeros(2), np.eye(2))
    with pytest.raises(InputError, match=r"once on all sigma points"):
        predict(prior, lambda x: x[0], None)  # a per-point function
    with pytest.raises(InputError, match=r"\(5, 3\)"):
        update(prior, np.zeros(3), lambda x: x, [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="measurement_noise"):
        update(prior, np.zeros(2), lambda x: x, [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="lower-triangular"):
        predict(prior, lambda x: x, [[1.0, 1.0], [0.0, 1.0]])
    with pytest.raises(InputError, match="boolean"):
        update(prior, np.zeros(2), lambda x: x, [1.0, 1.0], mask=[1, 0])
    with pytest.raises(InputError, match="NaN or inf but the mask uses them"):
        update(prior, [np.nan, 0.0], lambda x: x, [1.0, 1.0], mask=np.array([True, True]))
    with pytest.raises(InputError, match="single Gaussian"):
        predict(Gaussian(np.zeros((2, 2)), np.broadcast_to(np.eye(2), (2, 2, 2))),
                lambda x: x, None)
    with pytest.raises(NumericalError, match=r"transition returned NaN .* \[1"):
        predict(prior, lambda x: np.where(x > 0.5, np.nan, x), None)
    with pytest.raises(InputError, match="no measurement noise"):
        SquareRootUKF(lambda x: x, lambda x: x).update(prior, np.zeros(2))
    for bad in (0, 3, 1.5, True):
        with pytest.raises(InputError, match="n_measured_states must be an integer from 1 to"):
            update(prior, np.zeros(2), lambda x: x, [1.0, 1.0], n_measured_states=bad)
    with pytest.raises(InputError, match="measurements must have shape"):
        SquareRootUKF(lambda x: x, lambda x: x, measurement_noise=[1.0, 1.0]).filter(
            prior, np.zeros(2))


def test_singular_innovation_raises_factorization_error():
    prior = Gaussian(np.zeros(2), np.eye(2))
    with pytest.raises(FactorizationError) as caught:  # two identical rows, no noise
        update(prior, [0.0, 0.0], lambda x: x[:, :1] @ np.ones((1, 2)), [0.0, 0.0])
    assert caught.value.step.startswith("update")
    assert caught.value.condition_estimate > 1e20


def test_mask_drops_rows_exactly_as_reduced_model():
    p = linear_problem(10, missing=0.0)
    prior = p["initial"]
    z = p["z"][0]
    mask = np.array([True, False, True])
    masked = update(prior, z, lambda x: x @ p["H"].T, p["chol_R"], mask=mask)
    R = p["chol_R"] @ p["chol_R"].T
    reduced = update(prior, z[mask], lambda x: x @ p["H"][mask].T,
                     np.linalg.cholesky(R[np.ix_(mask, mask)]))
    np.testing.assert_allclose(masked.posterior.mean, reduced.posterior.mean, rtol=1e-12)
    np.testing.assert_allclose(masked.posterior.chol_cov, reduced.posterior.chol_cov,
                               rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(masked.chol_innovation_cov, reduced.chol_innovation_cov,
                               rtol=1e-10)
    assert masked.innovation.shape == (2,) and masked.predicted_measurement.shape == (3,)
    assert masked.log_likelihood == pytest.approx(reduced.log_likelihood, rel=1e-12)
    nothing = update(prior, np.full(3, np.nan), lambda x: x @ p["H"].T, p["chol_R"])
    assert nothing.posterior is prior and nothing.n_observed == 0 and nothing.nis == 0.0


def test_constraint_projects_the_posterior():
    prior = Gaussian([0.9, 0.1, 0.0, 3.0], 0.1 * np.eye(4))
    constraint = UnitNormConstraint((0, 1, 2))
    result = update(prior, [0.5], lambda x: x[:, 3:], [1.0], constraint=constraint)
    assert np.linalg.norm(result.posterior.mean[:3]) == pytest.approx(1.0, rel=1e-14)
    unconstrained = update(prior, [0.5], lambda x: x[:, 3:], [1.0])
    np.testing.assert_array_equal(result.posterior.chol_cov, unconstrained.posterior.chol_cov)
    with pytest.raises(InputError, match="constraint must map"):
        update(prior, [0.5], lambda x: x[:, 3:], [1.0], constraint=lambda g: g.mean)


def test_record_prediction_equals_plain_prediction():
    chol_Q, _, _, initial = nonlinear_problem(11)
    plain = predict(initial, drag_transition, chol_Q)
    record = predict_with_record(initial, drag_transition, chol_Q)
    np.testing.assert_allclose(record.predicted.mean, plain.mean, rtol=1e-14)
    np.testing.assert_allclose(record.predicted.chol_cov, plain.chol_cov, rtol=1e-12,
                               atol=1e-15)


# --------------------------------------------------------------------------------------------
# Layering, docstrings, benchmark
# --------------------------------------------------------------------------------------------


def test_filtering_imports_only_numpy_scipy_and_errors():
    code = (
        "import sys, batbench.filtering\n"
        "print(sorted(m for m in sys.modules if m.startswith(('batbench', 'xarray', "
        "'matplotlib', 'pyvista', 'ipywidgets', 'netCDF4', 'filterpy'))))"
    )
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout
    modules = set(eval(output))  # a printed list of module names
    foreign = {m for m in modules if not m.startswith(("batbench.filtering", "batbench.errors"))}
    assert foreign <= {"batbench"}, foreign


@pytest.mark.parametrize(
    "module", ["gaussian", "sigma_points", "linalg", "ukf", "smoother", "diagnostics"]
)
def test_docstring_examples_hold(module):
    outcome = doctest.testmod(
        importlib.import_module(f"batbench.filtering.{module}"),
        extraglobs={"np": np}, optionflags=doctest.NORMALIZE_WHITESPACE,
    )
    assert outcome.failed == 0 and outcome.attempted > 0


def test_benchmark_runs_small_and_estimates_agree_with_filterpy():
    completed = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "filter_speed.py"), "--json",
         "--n-markers", "4", "--n-cameras", "2", "--n-joints", "5", "--repeats", "3"],
        capture_output=True, text=True, check=True, timeout=120,
    )
    summary = json.loads(completed.stdout.strip().splitlines()[-1])
    assert {"speedup_vs_filterpy", "median_ms", "max_rel_diff_vs_filterpy"} <= set(summary)
    assert summary["max_rel_diff_vs_filterpy"] < 1e-8
    assert summary["dense_max_rel_diff_vs_filterpy"] < 1e-8
    assert summary["n_measured_states"] == 3 + 5
    assert summary["median_ms"] > 0 and summary["dense_median_ms"] > 0


@pytest.mark.parametrize("with_offset", [False, True], ids=["linear", "affine"])
@pytest.mark.parametrize("scheme", [ScaledUnscentedTransform(), ScaledUnscentedTransform(0.5)],
                         ids=["default", "negative-W0"])
def test_linear_transition_in_closed_form_equals_the_unscented_prediction(scheme, with_offset):
    """The closed form of a LinearTransition equals the sigma-point prediction of ``F x + b``."""
    rng = np.random.default_rng(31)
    n = 7
    F = np.eye(n) + 0.2 * rng.standard_normal((n, n))
    b = rng.standard_normal(n) if with_offset else np.zeros(n)
    step = LinearTransition(F, b if with_offset else None)
    prior = Gaussian(rng.standard_normal(n), random_factor(rng, n))
    chol_Q = random_factor(rng, n, 0.1)
    closed = predict_with_record(prior, step, chol_Q, scheme=scheme)
    sigma_points = predict_with_record(prior, lambda x: x @ F.T + b, chol_Q, scheme=scheme)
    for name in ("smoother_gain", "chol_backward_cov"):
        np.testing.assert_allclose(getattr(closed, name), getattr(sigma_points, name),
                                   rtol=0, atol=1e-12)
    for got in (closed.predicted, predict(prior, step, chol_Q, scheme=scheme)):
        np.testing.assert_allclose(got.mean, prior.mean @ F.T + b, rtol=1e-13)
        np.testing.assert_allclose(got.mean, sigma_points.predicted.mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.covariance, F @ prior.covariance @ F.T + chol_Q @ chol_Q.T,
                                   rtol=1e-12)
        np.testing.assert_allclose(got.chol_cov, sigma_points.predicted.chol_cov, atol=1e-12)
    with pytest.raises(InputError, match="finite square matrix"):
        LinearTransition(np.ones((2, 3)))
    with pytest.raises(InputError, match="offset must be finite with shape"):
        LinearTransition(np.eye(3), np.zeros(2))
    with pytest.raises(InputError, match="the state has 7 entries"):
        predict(prior, LinearTransition(np.eye(3)), chol_Q)


@pytest.mark.parametrize("noise_form", ["factor", "std"])
def test_measured_leading_states_equal_the_kalman_filter(noise_form):
    """A measurement of the first 2 of 4 entries, declared: exact, with a full noise factor too."""
    p = linear_problem(17)
    H = p["H"].copy()
    H[:, 2:] = 0.0
    if noise_form == "std":
        p["chol_R"] = np.diag([0.3, 0.5, 0.7])
    noise = p["chol_R"] if noise_form == "factor" else np.diag(p["chol_R"]).copy()
    ukf = SquareRootUKF(lambda x: x @ p["F"].T, lambda x: x @ H.T, p["chol_Q"],
                        measurement_noise=noise, n_measured_states=2)
    result = ukf.filter(p["initial"], p["z"])
    reference = kalman_filter(p["initial"].mean, p["initial"].covariance, p["F"],
                              p["chol_Q"] @ p["chol_Q"].T, H, p["chol_R"] @ p["chol_R"].T,
                              p["z"])
    assert_equals_kalman(result, reference, rtol=1e-9)
    one = update(p["initial"], p["z"][0], lambda x: x @ H.T, noise, n_measured_states=2)
    factor = one.chol_innovation_cov
    used = np.isfinite(p["z"][0])
    R = (p["chol_R"] @ p["chol_R"].T)[np.ix_(used, used)]
    np.testing.assert_allclose(factor @ factor.T,
                               H[used] @ p["initial"].covariance @ H[used].T + R, rtol=1e-12)
