"""batbench.tracker.gapfill: a hidden marker from the markers seen with it, on synthetic truth."""

from __future__ import annotations

import numpy as np

from batbench.model.rotations import quat_to_matrix, rotvec_to_quat
from batbench.tracker.gapfill import _em_gaussian, predict_from_others


def _flapping_markers(rng, n_frame=400, n_marker=5, noise=0.3e-3):
    """Markers whose body-frame positions follow a wingbeat phase (linear in cos, sin and a
    slow second factor), seen through a moving, turning body; world (F, M, 3), R, p."""
    t = np.arange(n_frame) / 100.0
    phase = 2 * np.pi * 9.0 * t + 0.3 * np.sin(2 * np.pi * 0.7 * t)
    latent = np.stack([np.cos(phase), np.sin(phase), np.sin(2 * np.pi * 0.4 * t)], -1)
    base = rng.normal(scale=0.05, size=(n_marker, 3))
    loadings = rng.normal(scale=0.02, size=(3, n_marker, 3))
    body = base + np.einsum("fk,kmi->fmi", latent, loadings)
    body += rng.normal(scale=noise, size=body.shape)
    rotvec = np.stack([0.2 * np.sin(t), 0.1 * t, 0.3 * np.cos(0.5 * t)], -1)
    R = quat_to_matrix(rotvec_to_quat(rotvec))
    p = np.stack([3.0 * t, 0.1 * np.sin(t), 1.0 + 0.0 * t], -1)
    world = np.einsum("fij,fmj->fmi", R, body) + p[:, None]
    return world, R, p


def test_em_without_missing_data_is_the_sample_mean_and_covariance():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 4)) @ rng.normal(size=(4, 4))
    mu, S = _em_gaussian(X, np.ones_like(X, bool), iterations=3)
    np.testing.assert_allclose(mu, X.mean(0), atol=1e-12)
    np.testing.assert_allclose(S, np.cov(X.T, bias=True) + np.eye(4) * 0.5e-3**2, atol=1e-12)


def test_em_with_missing_data_finds_the_covariance_of_correlated_coordinates():
    """Half the second coordinate missing (at random): EM's covariance matches the full data's,
    where the complete cases alone or zero-filling would not."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=4000)
    X = np.stack([x, 0.8 * x + 0.6 * rng.normal(size=4000)], -1) * 1e-2
    observed = np.ones_like(X, bool)
    observed[rng.random(4000) < 0.5, 1] = False
    X_seen = np.where(observed, X, np.nan)
    mu, S = _em_gaussian(X_seen, observed, iterations=50)
    truth = np.cov(X.T, bias=True)
    np.testing.assert_allclose(S - np.eye(2) * 0.5e-3**2, truth, rtol=0.06)
    np.testing.assert_allclose(mu, X.mean(0), atol=2e-4)


def test_a_hidden_marker_comes_back_from_the_others_with_an_honest_spread():
    rng = np.random.default_rng(2)
    world, R, p = _flapping_markers(rng)
    tri = world.copy()
    hidden = np.zeros(len(world), bool)
    for start in range(20, 380, 60):           # gaps of 25 frames in marker 0
        hidden[start:start + 25] = True
    tri[hidden, 0] = np.nan
    tri[rng.random(len(world)) < 0.1, 3] = np.nan     # another marker missing now and then
    mean, cov = predict_from_others(tri, R, p)
    assert np.isnan(mean[~hidden, 0]).all()             # a triangulated marker is left alone
    err = mean[hidden, 0] - world[hidden, 0]
    assert np.isfinite(err).all()
    # the latent structure is linear, so the prediction is good to about the noise
    assert np.median(np.linalg.norm(err, axis=-1)) < 2e-3
    # and the stated covariance holds the errors: Mahalanobis^2 about 3 (three axes)
    d2 = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov[hidden, 0]), err)
    assert 1.5 < np.mean(d2) < 6.0
    # the model's own spread is far larger than the prediction's: it carries information
    assert np.sqrt(np.trace(cov[hidden, 0], axis1=1, axis2=2)).max() < 0.02


def test_too_few_frames_or_markers_predict_nothing():
    rng = np.random.default_rng(3)
    world, R, p = _flapping_markers(rng, n_frame=15)
    tri = world.copy()
    tri[3:8, 0] = np.nan
    mean, cov = predict_from_others(tri, R, p)
    assert np.isnan(mean).all() and np.isnan(cov).all()


def test_a_marker_the_others_do_not_explain_is_not_predicted():
    """A marker moving independently of the others (its own noise): the others explain none
    of its variance, so no prediction is made, rather than the flight's mean stated as one."""
    rng = np.random.default_rng(4)
    world, R, p = _flapping_markers(rng)
    world[:, 0] = np.einsum("fij,fj->fi", R, rng.normal(scale=0.03, size=(len(world), 3))) + p
    tri = world.copy()
    tri[100:125, 0] = np.nan
    tri[200:225, 1] = np.nan
    mean, _ = predict_from_others(tri, R, p)
    assert np.isnan(mean[100:125, 0]).all()
    assert np.isfinite(mean[200:225, 1]).all()             # a flapping marker still is
