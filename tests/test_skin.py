"""Skin drift (batbench.tracker.skin) against synthetic truth: a known drift, known noise."""

from __future__ import annotations

import numpy as np

from batbench.cameras import triangulate
from batbench.model import load
from batbench.sim import corridor_rig
from batbench.tracker.skin import camera_noise, estimate_skin_drift


def _flight(seed=3, n_frame=300, noise_px=0.5, one_view=False):
    """A wing flapping in front of four cameras; every marker's true position is the model's
    plus a smooth drift of a few millimetres (what the model misses). ``one_view``: each
    marker also seen by the first camera alone for 30 frames."""
    rng = np.random.default_rng(seed)
    model = load("bird_wing")
    t = np.arange(n_frame) / 250.0
    q = np.zeros((n_frame, model.n_q))
    q[:, model.position_slice] = [0.0, 0.0, 1.0]
    q[:, model.quaternion_slice] = [1.0, 0.0, 0.0, 0.0]
    joints = np.arange(model.n_q)[model.joint_slice]
    q[:, joints] = 0.5 * np.sin(2 * np.pi * 12 * t[:, None] + rng.uniform(0, 6, joints.size))
    xyz = model.marker_positions(q)
    drift = np.cumsum(rng.normal(0, 2e-4, xyz.shape), axis=0)        # random walk, 0.2 mm/frame
    drift += 3e-3 * np.sin(2 * np.pi * 3 * t)[:, None, None]
    truth = xyz + drift
    rig = corridor_rig(truth, n_camera=4, size=(1024, 1024), rng=seed)
    uv = rig.project(truth) + rng.normal(0, noise_px, (n_frame, 4, model.n_marker, 2))
    # runs hidden: each marker in all cameras for 20 frames, and in two cameras for 40
    for m in range(model.n_marker):
        start = rng.integers(20, n_frame - 80)
        uv[start:start + 20, :, m] = np.nan
        uv[start + 30:start + 70, :2, m] = np.nan
        if one_view:
            uv[(start + 120) % (n_frame - 30):][:30, 1:, m] = np.nan
    return model, rig, q, xyz, truth, uv


def test_camera_noise_is_the_two_d_noise():
    model, rig, q, xyz, truth, uv = _flight(noise_px=0.5)
    sigma = camera_noise(rig, uv)
    assert np.all(np.abs(sigma - 0.5) < 0.08), sigma


def test_drift_follows_the_marker_where_seen_and_bridges_where_not():
    model, rig, q, xyz, truth, uv = _flight()
    drift = estimate_skin_drift(model, rig, q, xyz, uv)
    est = xyz + drift.world
    err = np.linalg.norm(est - truth, axis=-1)
    model_err = np.linalg.norm(xyz - truth, axis=-1)
    tri = triangulate(rig, uv)
    tri_err = np.linalg.norm(tri - truth, axis=-1)
    seen = np.isfinite(tri).all(-1)
    # where two cameras see the marker: as good as triangulation (the drift's smoothing
    # averages its noise over neighbouring frames, so a little better)
    assert np.median(err[seen]) <= 1.05 * np.median(tri_err[seen])
    # where no camera sees it: far better than the model alone, and honest about it
    hidden = ~seen
    assert np.median(err[hidden]) < 0.5 * np.median(model_err[hidden])
    z = (est - truth)[hidden] / np.sqrt(drift.world_var[hidden])
    assert 0.85 < np.mean(np.abs(z) < 2) <= 1.0


def test_one_view_pins_the_marker_across_its_ray():
    """Where one camera alone sees a marker, its 3D moves onto that camera's ray: two of the
    three coordinates come from the view, the depth from the drift, and the variance says so."""
    model, rig, q, xyz, truth, uv = _flight(one_view=True)
    one = np.isfinite(uv).all(-1).sum(1) == 1                          # (F, M)
    assert one.sum() > 100
    est = xyz + estimate_skin_drift(model, rig, q, xyz, uv).world
    blind = uv.copy()
    blind[np.broadcast_to(one[:, None], uv.shape[:3])] = np.nan          # the same, unseen
    drift_blind = estimate_skin_drift(model, rig, q, xyz, blind)
    f, m = np.nonzero(one)
    ray = truth[f, m] - rig.cameras[0].center
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)

    def across_and_total(e):
        return np.linalg.norm(e - np.sum(e * ray, -1, keepdims=True) * ray, axis=-1), \
            np.linalg.norm(e, axis=-1)

    across, total = across_and_total((est - truth)[f, m])
    across_blind, total_blind = across_and_total((xyz + drift_blind.world - truth)[f, m])
    # measured: across 0.13 mm against 1.6 mm unseen; the depth error stays the drift's
    assert np.median(across) < 0.2 * np.median(across_blind)
    assert np.median(total) < 0.8 * np.median(total_blind)
    drift = estimate_skin_drift(model, rig, q, xyz, uv)
    z = (est - truth)[one] / np.sqrt(drift.world_var[one])
    assert 0.85 < np.mean(np.abs(z) < 2) <= 1.0
