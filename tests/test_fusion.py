"""Fusion of the Kalman and optical-flow predictions (paper eq. 9) against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from batbench.errors import InputError, NumericalError
from batbench.features import FusionSource, fuse_predictions


def _random_spd(rng, shape, scale=2.0):
    a = rng.normal(size=(*shape, 2, 2)) * scale
    return a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(2)


def _information_form(mu1, m1, mu2, m2):
    """Oracle: the product of two Gaussians in information form (inverses are fine here)."""
    i1, i2 = np.linalg.inv(m1), np.linalg.inv(m2)
    cov = np.linalg.inv(i1 + i2)
    mean = (cov @ ((i1 @ mu1[..., None]) + (i2 @ mu2[..., None])))[..., 0]
    return mean, cov


def test_fusion_equals_product_of_gaussians():
    rng = np.random.default_rng(0)
    shape = (3, 4, 32)  # frames, cameras, markers
    mu1, mu2 = rng.uniform(0, 1000, (*shape, 2)), rng.uniform(0, 1000, (*shape, 2))
    m1, m2 = _random_spd(rng, shape), _random_spd(rng, shape, scale=0.5)
    fused = fuse_predictions(mu1, m1, mu2, m2)
    mean, cov = _information_form(mu1, m1, mu2, m2)
    np.testing.assert_allclose(fused.uv, mean, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(fused.cov, cov, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fused.cov, np.swapaxes(fused.cov, -1, -2))
    assert (fused.source == FusionSource.BOTH).all() and fused.source.dtype == np.int8
    # eq. 9 written literally
    s_inv = np.linalg.inv(m1 + m2)
    literal = (m2 @ s_inv @ mu1[..., None] + m1 @ s_inv @ mu2[..., None])[..., 0]
    np.testing.assert_allclose(fused.uv, literal, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(fused.cov, m1 - m1 @ s_inv @ m1, rtol=1e-9, atol=1e-12)


def test_fusion_scalar_example():
    # variances 4 and 1 along u: weights 1/5 and 4/5; fused variance 4 * 1 / 5
    fused = fuse_predictions(np.array([10.0, 20.0]), 4.0 * np.eye(2), np.array([12.0, 21.0]),
                             np.eye(2))
    np.testing.assert_allclose(fused.uv, [11.6, 20.8])
    np.testing.assert_allclose(fused.cov, 0.8 * np.eye(2))


def test_missing_values_follow_the_paper():
    rng = np.random.default_rng(1)
    mu1, mu2 = rng.uniform(0, 100, (6, 2)), rng.uniform(0, 100, (6, 2))
    m1, m2 = _random_spd(rng, (6,)), _random_spd(rng, (6,))
    mu2[0] = np.nan  # flow missing -> Kalman alone
    mu1[1] = np.nan  # Kalman missing -> flow alone
    mu1[2] = mu2[2] = np.nan  # both missing -> missing
    m2[3] = np.inf  # infinite covariance is missing too
    mu1[4, 1] = np.nan  # half a point is a missing point
    fused = fuse_predictions(mu1, m1, mu2, m2)
    assert fused.source.tolist() == [FusionSource.KALMAN, FusionSource.FLOW, FusionSource.NONE,
                                     FusionSource.KALMAN, FusionSource.FLOW, FusionSource.BOTH]
    np.testing.assert_array_equal(fused.uv[[0, 3]], mu1[[0, 3]])
    np.testing.assert_array_equal(fused.cov[[0, 3]], m1[[0, 3]])
    np.testing.assert_array_equal(fused.uv[[1, 4]], mu2[[1, 4]])
    np.testing.assert_array_equal(fused.cov[[1, 4]], m2[[1, 4]])
    assert np.isnan(fused.uv[2]).all() and np.isnan(fused.cov[2]).all()
    mean, cov = _information_form(mu1[5], m1[5], mu2[5], m2[5])
    np.testing.assert_allclose(fused.uv[5], mean)
    np.testing.assert_allclose(fused.cov[5], cov)


def test_missing_is_the_limit_of_infinite_covariance():
    rng = np.random.default_rng(2)
    mu1, mu2 = rng.uniform(0, 100, (5, 2)), rng.uniform(0, 100, (5, 2))
    m1, m2 = _random_spd(rng, (5,)), _random_spd(rng, (5,))
    huge = fuse_predictions(mu1, m1, mu2, 1e12 * m2)
    missing = fuse_predictions(mu1, m1, np.full_like(mu2, np.nan), m2)
    np.testing.assert_allclose(huge.uv, missing.uv, atol=1e-6)
    np.testing.assert_allclose(huge.cov, missing.cov, rtol=1e-6, atol=1e-8)


def test_fusion_is_symmetric():
    rng = np.random.default_rng(3)
    mu1, mu2 = rng.uniform(0, 100, (4, 10, 2)), rng.uniform(0, 100, (4, 10, 2))
    m1, m2 = _random_spd(rng, (4, 10)), _random_spd(rng, (4, 10))
    mu1[0, :3] = np.nan
    mu2[1, 5:] = np.nan
    ab = fuse_predictions(mu1, m1, mu2, m2)
    ba = fuse_predictions(mu2, m2, mu1, m1)
    np.testing.assert_allclose(ab.uv, ba.uv, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ab.cov, ba.cov, rtol=1e-10, atol=1e-12)
    swap = {FusionSource.KALMAN: FusionSource.FLOW, FusionSource.FLOW: FusionSource.KALMAN}
    assert [swap.get(s, s) for s in ab.source.ravel()] == ba.source.ravel().tolist()


def test_a_certain_prediction_wins_and_broadcasting():
    rng = np.random.default_rng(4)
    mu1, mu2 = rng.uniform(0, 100, (2, 3, 2)), rng.uniform(0, 100, (3, 2))  # broadcast frames
    m2 = _random_spd(rng, (3,))
    fused = fuse_predictions(mu1, np.zeros((2, 3, 2, 2)), mu2, m2)
    np.testing.assert_allclose(fused.uv, mu1)
    np.testing.assert_allclose(fused.cov, 0.0, atol=1e-12)
    assert fused.uv.shape == (2, 3, 2) and fused.cov.shape == (2, 3, 2, 2)


def test_fusion_errors():
    with pytest.raises(NumericalError, match="positive definite"):
        fuse_predictions(np.zeros(2), np.zeros((2, 2)), np.ones(2), np.zeros((2, 2)))
    with pytest.raises(InputError, match="broadcast"):
        fuse_predictions(np.zeros((3, 2)), np.eye(2), np.zeros((4, 2)), np.eye(2))
    with pytest.raises(InputError, match=r"\(\.\.\., N, 2, 2\)"):
        fuse_predictions(np.zeros((3, 2)), np.ones((3, 2)), np.zeros((3, 2)), np.ones((3, 2)))
    with pytest.raises(InputError, match="not symmetric"):
        fuse_predictions(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]), np.zeros(2), np.eye(2))


_coord = st.floats(-1e3, 1e3, allow_nan=False)
_entry = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(_coord, _coord, _coord, _coord), st.lists(_entry, min_size=8, max_size=8),
       st.floats(1e-3, 1e3))
def test_fused_covariance_is_no_larger_than_either(means, entries, ratio):
    a = np.array(entries[:4]).reshape(2, 2)
    b = np.array(entries[4:]).reshape(2, 2)
    m1 = a @ a.T + 1e-2 * np.eye(2)
    m2 = ratio * (b @ b.T + 1e-2 * np.eye(2))
    fused = fuse_predictions(np.array(means[:2]), m1, np.array(means[2:]), m2)
    for m in (m1, m2):
        gap = np.linalg.eigvalsh(m - fused.cov)
        assert gap.min() >= -1e-9 * np.abs(m).max()
    # the fused mean lies on the segment between the two means when covariances are scaled
    # copies of each other
    same = fuse_predictions(np.array(means[:2]), m1, np.array(means[2:]), ratio * m1)
    w = ratio / (1 + ratio)
    np.testing.assert_allclose(same.uv, w * np.array(means[:2]) + (1 - w) * np.array(means[2:]),
                               atol=1e-9 * (1 + np.abs(means).max()))
