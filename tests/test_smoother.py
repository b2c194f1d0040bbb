"""Tests of the square-root unscented RTS smoother: exact RTS, filterpy's URTS, invariants."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from kalman_oracle import kalman_filter, rts_smoother
from test_filtering import (
    DT,
    drag_transition,
    linear_problem,
    nonlinear_problem,
    random_factor,
    range_bearing,
    relative_error,
    run_filterpy,
)

from batbench.errors import FactorizationError, InputError
from batbench.filtering import (
    Gaussian,
    PredictionRecord,
    ScaledUnscentedTransform,
    SquareRootUKF,
    UnitNormConstraint,
    predict_with_record,
    smooth,
)


@pytest.mark.parametrize(
    "scheme", [ScaledUnscentedTransform(), ScaledUnscentedTransform(alpha=0.5)],
    ids=["default", "negative-W0"],
)
def test_smoother_equals_exact_rts_with_missing_measurements(scheme):
    p = linear_problem(20)
    ukf = SquareRootUKF(lambda x: x @ p["F"].T, lambda x: x @ p["H"].T, p["chol_Q"],
                        measurement_noise=p["chol_R"], scheme=scheme)
    forward = ukf.filter(p["initial"], p["z"])
    smoothed = ukf.smooth(forward)
    reference_track = kalman_filter(p["initial"].mean, p["initial"].covariance, p["F"],
                                    p["chol_Q"] @ p["chol_Q"].T, p["H"],
                                    p["chol_R"] @ p["chol_R"].T, p["z"])
    means, covs = rts_smoother(reference_track, p["F"])
    assert relative_error(smoothed.mean, means) < 1e-9
    assert relative_error(smoothed.covariance, covs) < 1e-9
    np.testing.assert_array_equal(smoothed.mean[-1], forward.posteriors.mean[-1])


def test_smoother_with_augmented_noise_equals_exact_rts():
    p = linear_problem(21, n_step=30)
    n = 4
    G = np.random.default_rng(21).standard_normal((n, 2))
    chol_W = np.diag([0.4, 0.1])
    ukf = SquareRootUKF(lambda x: x[:, :n] @ p["F"].T + x[:, n:] @ G.T,
                        lambda x: x @ p["H"].T, None, measurement_noise=p["chol_R"],
                        augmented_noise_chol=chol_W)
    smoothed = ukf.smooth(ukf.filter(p["initial"], p["z"]))
    reference_track = kalman_filter(p["initial"].mean, p["initial"].covariance, p["F"],
                                    G @ chol_W @ chol_W.T @ G.T, p["H"],
                                    p["chol_R"] @ p["chol_R"].T, p["z"])
    means, covs = rts_smoother(reference_track, p["F"])
    assert relative_error(smoothed.mean, means) < 1e-9
    assert relative_error(smoothed.covariance, covs) < 1e-9


def test_nonlinear_smoother_equals_filterpy_urts():
    chol_Q, noise_std, measurements, initial = nonlinear_problem(22)
    scheme = ScaledUnscentedTransform()
    ukf = SquareRootUKF(drag_transition, range_bearing, chol_Q, measurement_noise=noise_std)
    forward = ukf.filter(initial, measurements)
    smoothed = ukf.smooth(forward)
    _, posteriors = run_filterpy(scheme, chol_Q, noise_std, measurements, initial)
    points = MerweScaledSigmaPoints(4, alpha=scheme.alpha, beta=scheme.beta, kappa=scheme.kappa)
    reference = UnscentedKalmanFilter(dim_x=4, dim_z=6, dt=DT, hx=range_bearing,
                                      fx=lambda x, dt: drag_transition(x), points=points)
    reference.Q = chol_Q @ chol_Q.T
    means, covs, _ = reference.rts_smoother(np.array([m for m, _ in posteriors]),
                                            np.array([c for _, c in posteriors]))
    assert relative_error(smoothed.mean, means) < 1e-8
    assert relative_error(smoothed.covariance, covs) < 1e-8


def test_smoothing_never_increases_the_covariance():
    chol_Q, noise_std, measurements, initial = nonlinear_problem(23, n_step=40)
    ukf = SquareRootUKF(drag_transition, range_bearing, chol_Q, measurement_noise=noise_std)
    forward = ukf.filter(initial, measurements)
    smoothed = ukf.smooth(forward)
    gap = forward.posteriors.covariance - smoothed.covariance
    assert np.min(np.linalg.eigvalsh(gap)) > -1e-12
    factors = smoothed.chol_cov
    assert not np.any(np.triu(factors, 1)) and np.all(np.diagonal(factors, 0, 1, 2) > 0)


def test_smoother_applies_the_constraint():
    rng = np.random.default_rng(24)
    n_step = 10
    ukf = SquareRootUKF(lambda x: x, lambda x: x[:, :1], 0.1 * np.eye(3),
                        measurement_noise=[0.1], constraint=UnitNormConstraint((1, 2)))
    forward = ukf.filter(Gaussian([0.0, 1.0, 0.0], np.eye(3)), rng.standard_normal((n_step, 1)))
    smoothed = ukf.smooth(forward)
    np.testing.assert_allclose(np.linalg.norm(smoothed.mean[:, 1:], axis=1), 1.0, rtol=1e-14)


def test_backward_factor_may_be_singular_with_default_weights():
    """Constant velocity with noise on the velocity only: x_k | x_{k+1} is degenerate."""
    F = np.array([[1.0, 1.0], [0.0, 1.0]])
    record = predict_with_record(Gaussian([0.0, 1.0], np.eye(2)), lambda x: x @ F.T,
                                 [0.0, 0.5])
    backward = record.chol_backward_cov
    assert np.linalg.matrix_rank(backward @ backward.T) == 1
    assert np.all(np.diag(backward) >= 0)
    prior = Gaussian([0.0, 1.0], np.eye(2))
    forward_cov = F @ prior.covariance @ F.T + np.diag([0.0, 0.25])
    cross = prior.covariance @ F.T
    np.testing.assert_allclose(record.smoother_gain, np.linalg.solve(forward_cov, cross.T).T,
                               rtol=1e-12)


def test_negative_weight_with_singular_backward_factor_raises_with_step():
    F = np.array([[1.0, 1.0], [0.0, 1.0]])
    with pytest.raises(FactorizationError) as caught:
        predict_with_record(Gaussian([0.0, 1.0], np.eye(2)), lambda x: x @ F.T, [0.0, 0.5],
                            scheme=ScaledUnscentedTransform(alpha=0.5))
    assert caught.value.step.startswith("predict (smoother record): downdate by sigma point 0")


def test_smoother_rejects_mismatched_records():
    rng = np.random.default_rng(25)
    posteriors = Gaussian.stack([Gaussian(rng.standard_normal(2), random_factor(rng, 2))
                                 for _ in range(3)])
    records = PredictionRecord.stack([], n_state=2)
    with pytest.raises(InputError, match="n_step - 1 = 2"):
        smooth(posteriors, records)
    with pytest.raises(InputError, match="one batch axis"):
        smooth(posteriors[0], records)
    with pytest.raises(InputError, match="smoother_gain must have shape"):
        PredictionRecord(posteriors[0], np.eye(3), np.eye(2))
