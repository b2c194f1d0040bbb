"""Initialisation from clicks: the fit, its propagated covariance, and the errors (issue 5)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from batbench.cameras import Camera, CameraRig
from batbench.model import load
from batbench.tracker.initialize import InitializationError, fit_initial_pose
from batbench.visibility import marker_visibility

MODEL = load("bat52")


def four_camera_rig():
    positions = [(1.2, 0.8, 0.9), (-1.0, 1.0, 0.8), (0.2, -1.3, 1.0), (1.0, -0.6, -0.7)]
    return CameraRig(tuple(Camera.look_at(f"cam{i}", (1024, 1024), 1400.0, np.array(p),
                                          np.zeros(3)) for i, p in enumerate(positions)))


def mid_flight_pose(rng):
    """A pose with every joint bent (no straight joint hides a rotation)."""
    q = MODEL.neutral()
    q[7:] = MODEL.limits[7:].mean(1) * 0.6 + rng.uniform(-0.15, 0.15, q.size - 7)
    q[3:7] = [0.98, 0.05, 0.1, 0.15]
    return MODEL.normalize(q)


def make_scene(seed=0, scale=1.07):
    """Rig, mid-flight pose, size factor and exact clicks of the visible markers."""
    rig = four_camera_rig()
    q = mid_flight_pose(np.random.default_rng(seed))
    vis = marker_visibility(MODEL, q, rig, scale=scale)
    uv = np.where(vis[..., None], rig.project(MODEL.marker_positions(q, scale=scale)), np.nan)
    return rig, q, scale, uv


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def test_fit_recovers_pose_and_scale_from_exact_clicks(scene):
    rig, q, scale, uv = scene
    fit = fit_initial_pose(MODEL, rig, uv, np.ones(uv.shape[:2]))
    # the weak joint prior (1 rad) pulls the fit by a few thousandths of a pixel, no more
    assert fit.rms_whitened < 0.01
    np.testing.assert_allclose(fit.q[7:], q[7:], atol=1e-2)
    np.testing.assert_allclose(fit.q[:7], q[:7], atol=1e-3)
    assert fit.scale == pytest.approx(scale, abs=1e-3)
    assert np.linalg.norm(fit.q[3:7]) == pytest.approx(1.0, abs=1e-12)


def test_propagated_covariance_matches_monte_carlo_refits(scene):
    """Eq. 4–6 against re-fits of perturbed clicks: within 20% along the dominant directions.

    With 300 re-fits a variance along a fixed direction is itself uncertain by about 8%
    (chi-square with 299 degrees of freedom), so the 20% bound is widened by the two-sided 99%
    interval of that sampling error; ``benchmarks/init_covariance.py`` measures the ratios
    with 1000 re-fits.
    """
    rig, q, scale, uv = scene
    click_sigma = 0.7
    sigma = np.full(uv.shape[:2], click_sigma)
    rng = np.random.default_rng(1)
    fit0 = fit_initial_pose(MODEL, rig, uv, sigma, q_guess=q)
    samples = []
    for _ in range(300):
        noisy = uv + rng.normal(0, click_sigma, uv.shape)
        f = fit_initial_pose(MODEL, rig, noisy, sigma, q_guess=fit0.q)
        samples.append(np.append(f.q, f.scale))
    cov_mc = np.cov(np.array(samples).T)
    w, V = np.linalg.eigh(fit0.cov_clicks)
    ratios = [V[:, -k] @ cov_mc @ V[:, -k] / w[-k] for k in range(1, 6)]
    n = len(samples) - 1
    lo, hi = stats.chi2.ppf([0.005, 0.995], n) / n
    assert all(0.8 * lo < r < 1.2 * hi for r in ratios), (ratios, lo, hi)
    # and joint by joint, the spread is the predicted one
    std_ratio = np.sqrt(np.diag(cov_mc)[7:53] / np.diag(fit0.cov_clicks)[7:53])
    assert 0.9 < np.median(std_ratio) < 1.1
    assert std_ratio.min() > 0.7 and std_ratio.max() < 1.3


def test_unclicked_joint_keeps_the_prior_spread(scene):
    rig, q, scale, uv = scene
    partial = uv.copy()
    thumb = MODEL.marker_names.index("left_thumb")
    partial[:, thumb] = np.nan
    with pytest.raises(InitializationError, match=r"left_thumb_flexion.*left_thumb \(seen in 0\)"):
        fit_initial_pose(MODEL, rig, partial, np.ones(uv.shape[:2]))
    fit = fit_initial_pose(MODEL, rig, partial, np.ones(uv.shape[:2]), allow_unobserved=True,
                           joint_prior_std=0.8)
    assert set(fit.unobserved) == {"left_thumb_flexion", "left_thumb_abduction"}
    i = MODEL.dof_index("left_thumb_flexion")
    assert np.sqrt(fit.cov[i, i]) == pytest.approx(0.8, rel=0.05)


def test_unclicked_joint_takes_a_pose_prior_mean_and_spread(scene):
    """Per-joint prior: a joint the clicks do not see ends at the prior's mean with its spread."""
    rig, q, scale, uv = scene
    partial = uv.copy()
    partial[:, MODEL.marker_names.index("left_thumb")] = np.nan
    mean = np.zeros(MODEL.n_q - 7)
    std = np.full(MODEL.n_q - 7, 1.0)
    j = MODEL.dof_index("left_thumb_flexion") - 7
    mean[j], std[j] = 0.3, 0.05
    fit = fit_initial_pose(MODEL, rig, partial, np.ones(uv.shape[:2]), allow_unobserved=True,
                           joint_prior_mean=mean, joint_prior_std=std)
    assert fit.q[7 + j] == pytest.approx(0.3, abs=1e-3)
    assert np.sqrt(fit.cov[7 + j, 7 + j]) == pytest.approx(0.05, rel=0.05)
    # joints the clicks determine are not dragged to the prior (the thumb's two are unclicked)
    others = np.abs(fit.q[7:] - q[7:])
    others[[j, MODEL.dof_index("left_thumb_abduction") - 7]] = 0
    assert np.max(np.degrees(others)) < 1.0
    with pytest.raises(InitializationError, match="positive standard deviations"):
        fit_initial_pose(MODEL, rig, uv, np.ones(uv.shape[:2]), joint_prior_std=0.0)


def test_click_errors_are_specific(scene):
    rig, q, scale, uv = scene
    sigma = np.ones(uv.shape[:2])
    outside = uv.copy()
    outside[1, 5] = [1500.0, 20.0]
    with pytest.raises(InitializationError, match="'left_thumb' in camera 'cam1'.*outside"):
        fit_initial_pose(MODEL, rig, outside, sigma)
    swapped = uv.copy()
    a, b = MODEL.marker_names.index("left_wrist"), MODEL.marker_names.index("right_wrist")
    swapped[2, [a, b]] = swapped[2, [b, a]]
    with pytest.raises(InitializationError, match="epipolar"):
        fit_initial_pose(MODEL, rig, swapped, sigma)
    few = np.full_like(uv, np.nan)
    few[:, :2] = uv[:, :2]
    with pytest.raises(InitializationError, match="too few markers.*left_shoulder"):
        fit_initial_pose(MODEL, rig, few, sigma)
    with pytest.raises(InitializationError, match="shape"):
        fit_initial_pose(MODEL, rig, uv[:3], sigma[:3])
