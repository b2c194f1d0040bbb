"""Measurement assembly: what the filter's update is given for one frame.

The pieces between the evidence (marker observations, or optical flow and corners) and the
SR-UKF measurement update (:func:`batbench.filtering.update`):

- :class:`MeasurementFunction`, the batched ``h(x)``: filter states to the pixels of every
  marker in every camera;
- :func:`marker_moments`, the unscented mean and covariance of the predicted markers;
- :func:`skin_jacobian`, how each marker's 3D skin noise shows in each camera;
- :func:`gate_outliers`, the outlier gate against the prediction;
- :func:`measurement_noise`, the noise of the update (diagonal, or correlated across a
  marker's cameras by its skin noise);
- :class:`MarkerEvidence`, the marker mode's evidence (the frame's observations).

Shapes: ``C`` cameras, ``M`` model markers; pixels are OpenCV pixels, NaN = missing.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import stats

from batbench.cameras import projection_jacobian
from batbench.errors import InputError
from batbench.features import mahalanobis_squared_2x2

__all__ = ["MarkerEvidence", "MeasurementFunction", "chi2_quantile", "evidence_for_mode",
           "gate_outliers", "marker_moments", "measurement_noise", "skin_jacobian"]


@functools.lru_cache(maxsize=256)
def chi2_quantile(probability: float, dof: int) -> float:
    """``stats.chi2.ppf`` (40 us a call), remembered: the tracker asks for few distinct ones."""
    return float(stats.chi2.ppf(probability, dof))


class MeasurementFunction:
    """Batched h(x): states ``(k, n_state)`` -> pixels ``(k, n_camera * n_marker * 2)``.

    Remembers its last input and output: the update evaluates it on the same sigma points the
    prediction statistics were computed from, and an identical input gives an identical output.

    Parameters
    ----------
    model : ArticulatedModel
    rig : CameraRig
    layout : StateLayout
    limits : (n_q, 2) ndarray, optional
        Sigma points are clipped into them (see :meth:`pixels`).
    """

    def __init__(self, model, rig, layout, *, limits=None):
        self.model, self.rig, self.layout = model, rig, layout
        self.limits = limits            # (n_q, 2): sigma points are clipped into them
        self._last = None

    def pixels(self, x):
        """``(k, C, M, 2)`` px of states ``x (k, n_state)``."""
        x = np.asarray(x, dtype=float)
        if self._last is not None and self._last[0].shape == x.shape and np.array_equal(
                self._last[0], x):
            return self._last[1]
        q = x[..., self.layout.q]
        if self.limits is not None:
            # sigma points beyond a joint limit are evaluated on the limit (sigma-point
            # constraining, Kandepu, Foss & Imsland 2008): a joint that cannot go there must not
            # pull the estimate towards a mirror solution that only exists past its limit
            q = np.clip(q, self.limits[:, 0], self.limits[:, 1])
        xyz = self.model.marker_positions(q, scale=self.layout.scale_of(x))
        uv = self.rig.project(xyz)                                   # (k, C, M, 2)
        self._last = (x.copy(), uv)
        return uv

    def __call__(self, x):
        uv = self.pixels(x)
        return uv.reshape(uv.shape[0], -1)


class MarkerEvidence:
    """Marker mode: the measurements of a frame are its 2D observations (no images).

    The image mode provides the same two methods from optical flow and corners
    (:class:`batbench.tracker.images.ImageEvidence`); both are given a frozen
    :class:`~batbench.tracker.context.FrameContext` (the protocol: ``batbench.tracker.context``).
    """

    name = "markers"

    def measure(self, context):
        """``uv (C, M, 2)``, ``sigma (C, M)`` px and ``source (C, M)`` of ``context``'s frame."""
        return context.observed

    def snap(self, context, camera, uv):
        """Without images there is nothing to snap to: the click is used as given."""
        return uv, False


def evidence_for_mode(mode):
    """The evidence of a Tracker ``mode``: ``"markers"`` (or None) or ``"images"``."""
    if mode in (None, "markers"):
        return MarkerEvidence()
    if mode == "images":
        from batbench.tracker.images import ImageEvidence

        return ImageEvidence()
    raise InputError(f"Tracker mode must be 'markers' or 'images', got {mode!r}")


def marker_moments(scheme, prior, h: MeasurementFunction, n_measured: int):
    """Unscented mean ``(C, M, 2)`` px and covariance ``(C, M, 2, 2)`` px² of the markers.

    Parameters
    ----------
    scheme : ScaledUnscentedTransform
    prior : Gaussian
        The predicted state.
    h : MeasurementFunction
        Evaluated on the sigma points of the states that move pose or size (the update
        evaluates the same ones: ``h`` remembers them).
    n_measured : int
        Leading states ``h`` depends on (``StateLayout.n_measured``).
    """
    sp = scheme.sigma_points(prior, n_leading=n_measured)
    uv = h.pixels(sp.points)                                      # (k, C, M, 2)
    k = uv.shape[0]
    flat = uv.reshape(k, -1)
    mean = (sp.weights.mean @ flat).reshape(uv.shape[1:])
    du, dv = np.moveaxis((flat - mean.reshape(-1)).reshape(uv.shape), -1, 0)
    wc = sp.weights.covariance
    uu, uv_, vv = (wc @ (a * b).reshape(k, -1) for a, b in ((du, du), (du, dv), (dv, dv)))
    cov = np.stack([np.stack([uu, uv_], -1), np.stack([uv_, vv], -1)], -2)
    return mean, cov.reshape(*uv.shape[1:], 2)


def skin_jacobian(model, rig, layout, mean, skin_var) -> np.ndarray:
    """``J s`` per camera and marker ``(C, M, 2, 3)`` px: how each marker's 3D skin noise (std
    ``s = sqrt(skin_var)``, m) shows in each camera at the state ``mean (n_state,)``."""
    xyz = model.marker_positions(mean[layout.q], scale=layout.scale_of(mean))
    return projection_jacobian(rig, xyz) * np.sqrt(skin_var)[None, :, None, None]


def gate_outliers(uv, sigma, predicted_uv, predicted_uv_cov, skin, outlier_gate: float):
    """Measurements far from their prediction set to NaN.

    Parameters
    ----------
    uv : (C, M, 2) ndarray
        Measurements, px (changed in place).
    sigma : (C, M) ndarray
        Their standard deviations, px.
    predicted_uv, predicted_uv_cov : (C, M, 2), (C, M, 2, 2) ndarray
        The prediction, px and px².
    skin : (C, M, 2, 3) ndarray or None
        :func:`skin_jacobian` (its noise adds to the gate's covariance).
    outlier_gate : float
        Probability of a good measurement outside the gate (chi-square, 2 dof).

    Returns
    -------
    int
        Measurements rejected.
    """
    cov = predicted_uv_cov + np.eye(2) * (sigma**2)[..., None, None]
    if skin is not None:                   # the marker's 3D skin noise, as each camera sees it
        cov = cov + np.einsum("cmai,cmbi->cmab", skin, skin)
    d = uv - predicted_uv
    seen = np.isfinite(d).all(-1)
    maha = np.full(seen.shape, np.nan)
    if seen.any():
        maha[seen] = mahalanobis_squared_2x2(cov[seen], d[seen])
    rejected = seen & (maha > chi2_quantile(1 - outlier_gate, 2))
    uv[rejected] = np.nan
    return int(rejected.sum())


def measurement_noise(sigma, skin) -> np.ndarray:
    """The update's measurement noise for the flattened ``(C * M * 2,)`` measurements.

    Parameters
    ----------
    sigma : (C, M) ndarray
        Standard deviations, px (NaN where not measured: 1, the row is dropped anyway).
    skin : (C, M, 2, 3) ndarray or None
        :func:`skin_jacobian`.

    Returns
    -------
    ndarray
        ``(C * M * 2,)`` standard deviations without skin noise; with it the lower Cholesky
        factor ``(C * M * 2, C * M * 2)`` of ``R = diag(sigma²) + G Gᵀ``.
    """
    noise = np.repeat(np.nan_to_num(sigma, nan=1.0).reshape(-1), 2)
    if skin is None:
        return noise
    # a marker's skin moves it in 3D, one error for all its cameras: rows of one marker
    # are correlated, R = diag(sigma²) + G Gᵀ with G = J_m s_m per marker
    C, M = skin.shape[:2]
    G = np.zeros((C, M, 2, M, 3))
    G[:, np.arange(M), :, np.arange(M), :] = np.moveaxis(skin, 1, 0)
    G = G.reshape(C * M * 2, M * 3)
    return np.linalg.cholesky(np.diag(noise**2) + G @ G.T)
