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
    drift = estimate_skin_drift(model, rig, q, xyz, uv)
    est = xyz + drift.world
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
    z = (est - truth)[one] / np.sqrt(drift.world_var[one])
    assert 0.85 < np.mean(np.abs(z) < 2) <= 1.0


def test_a_known_distance_to_a_triangulated_marker_sets_the_depth():
    """A point pinned across a ray (tiny variance there) with its depth 8 mm off: one
    neighbour at a near-constant distance (sd 0.3 mm) puts it back on that sphere, where the
    ray meets it; a loose neighbour (sd 30 mm) barely moves it; a distance 100 sd off (a
    mislabelled neighbour) is not used."""
    from batbench.tracker.skin import _follow_distances

    ray = np.array([0.0, 0.0, 1.0])                       # the camera looks along z
    truth = np.array([0.0, 0.0, 1.0])
    neighbour = truth + np.array([0.05, 0.0, 0.03])       # 58 mm away, off the ray
    prior = truth + 0.008 * ray
    cov = np.diag([1e-10, 1e-10, 1e-4])                   # across: 10 um; along: 10 mm
    others = np.stack([prior, neighbour])[None]           # (1, 2, 3): the marker itself, one
    var = np.full((1, 2, 3), 1e-8)
    seen = np.array([[False, True]])
    d = np.linalg.norm(neighbour - truth)

    def follow(mean, std):
        x, c = _follow_distances(prior[None], cov[None], others, var, seen,
                                 np.array([np.nan, mean]), np.array([np.nan, std]), 0)
        return x[0], c[0]

    x, c = follow(d, 3e-4)
    assert abs(x[2] - truth[2]) < 1e-3 and np.allclose(x[:2], 0.0, atol=1e-6)
    assert c[2, 2] < 1e-6 < cov[2, 2]                     # the depth is now known to a mm
    x, _ = follow(d, 3e-2)
    assert abs(x[2] - prior[2]) < 1e-3                    # a loose pair: barely moved
    x, c = follow(d + 0.03, 3e-4)
    np.testing.assert_allclose(x, prior)                  # gated out
    np.testing.assert_allclose(c, cov)


def test_near_rigid_pairs_are_told_from_the_triangulations_noise():
    """A pair at a fixed 50 mm seen through noisy triangulations (2.5 mm per axis, so its
    distance scatters by 3.5 mm) is near-rigid; a pair 80 +- 20 mm over a wingbeat is not;
    nor is one seen together in fewer than 20 frames."""
    from batbench.tracker.skin import _pair_distances

    rng = np.random.default_rng(0)
    n = 200
    phase = np.linspace(0, 4 * np.pi, n)
    a = np.zeros((n, 3))
    b = a + [0.05, 0.0, 0.0]
    c = a + (0.08 + 0.02 * np.sin(phase))[:, None] * [0.0, 1.0, 0.0]
    sd = 2.5e-3
    tri = np.stack([a, b, c], axis=1) + rng.normal(0, sd, (n, 3, 3))
    cov = np.broadcast_to(sd**2 * np.eye(3), (n, 3, 3, 3)).copy()
    mean, std = _pair_distances(tri, cov)
    assert abs(mean[0, 1] - 0.05) < 1e-3 and std[0, 1] > 3e-3      # kept: noise, not motion
    assert np.isnan(mean[0, 2]) and np.isnan(mean[1, 2])
    tri[15:, 1] = np.nan                                          # seen together 15 frames
    assert np.isnan(_pair_distances(tri, cov)[0][0, 1])


def test_a_lost_marker_is_replaced_by_the_others_prediction_and_a_carried_one_is_kept():
    """The model swung 60 mm off each marker through its gap (a filter's wing lost in a long
    gap): the other markers' prediction replaces it there, and says how unsure it is; where
    the model is right, nothing (or next to nothing) is replaced."""
    model, rig, q, xyz, truth, uv = _flight()
    hidden = np.isfinite(uv).all(-1).sum(1) < 2                        # (F, M)
    clean = estimate_skin_drift(model, rig, q, xyz, uv)
    assert clean.rescued.sum() <= 0.03 * hidden.sum()        # measured: 2 of 160
    gap = ~np.isfinite(uv).all(-1).any(1)                               # no camera sees it
    assert gap.sum() >= 20 * model.n_marker
    lost = xyz + np.where(gap[..., None], [0.06, 0.0, 0.0], 0.0)
    drift = estimate_skin_drift(model, rig, q, lost, uv)
    assert drift.rescued[gap].mean() > 0.9
    err = (lost + drift.world - truth)[gap]
    # measured: 1.6 mm median, 1.7 mm stated (one 20-frame gap's errors are correlated)
    assert np.median(np.linalg.norm(err, axis=-1)) < 5e-3
    z = err / np.sqrt(drift.world_var[gap])
    assert np.mean(np.abs(z) < 2) > 0.8
    # the points seen once and in the second run are carried and followed as before
    np.testing.assert_array_equal(drift.rescued[~gap], clean.rescued[~gap])


def test_a_replaced_point_states_the_replacements_variance_alone():
    """``with_skin_drift``: where the drift was added to the model's point, the variances add;
    where a lost point was replaced, the model's variance no longer applies."""
    import xarray as xr

    from batbench.tracker.skin import SkinDrift
    from batbench.tracker.track_dataset import with_skin_drift

    F, M = 4, 2
    ds = xr.Dataset({"marker_xyz": (("frame", "marker", "xyz_axis"), np.zeros((F, M, 3))),
                     "marker_xyz_std": (("frame", "marker", "xyz_axis"),
                                        np.full((F, M, 3), 0.05))})
    rescued, fused = np.zeros((F, M), bool), np.zeros((F, M), bool)
    rescued[2, 1] = True
    fused[3, 0] = True
    drift = SkinDrift(np.full((F, M, 3), 1e-3), np.full((F, M, 3), 1e-4), np.full(M, 1e-5),
                      rescued, fused)
    out = with_skin_drift(ds, drift)
    std = out["marker_xyz_std"].values
    np.testing.assert_allclose(std[2, 1], 1e-2)
    np.testing.assert_allclose(std[3, 0], 1e-2)         # the fusion's variance holds the model's
    np.testing.assert_allclose(std[~(rescued | fused)], np.hypot(0.05, 1e-2))
    np.testing.assert_allclose(out["marker_xyz"].values, 1e-3)
    assert out.attrs["skin_rescued"] == 1 and out["skin_rescued"].values[2, 1] == 1
    assert out.attrs["skin_fused"] == 1 and out["skin_rescued"].values[3, 0] == 2
    assert (out["skin_rescued"].values > 0).sum() == 2


def test_the_one_view_outranks_the_others_prediction(monkeypatch):
    """A prediction 60 mm off (and sure of itself) everywhere: the points no camera sees take
    it, as they must (nothing else speaks against it), but a point that one camera sees where
    the carried point says it is, is kept."""
    import batbench.tracker.skin as skin

    model, rig, q, xyz, truth, uv = _flight(one_view=True)
    views = np.isfinite(uv).all(-1).sum(1)

    def wrong(tri, R, p):
        return truth + [0.06, 0.0, 0.0], np.broadcast_to(np.eye(3) * 1e-6, (*tri.shape, 3))

    monkeypatch.setattr(skin, "predict_from_others", wrong)
    drift = skin.estimate_skin_drift(model, rig, q, xyz, uv)
    assert drift.rescued[views == 0].all()
    assert not drift.rescued[views == 1].any() and (views == 1).sum() > 100
    assert not drift.rescued[views >= 2].any()


def test_a_much_surer_prediction_is_fused_with_a_carried_point_that_says_it_does_not_know(
        monkeypatch):
    """The model carries each marker through its gap where it is, but says it may be 30 mm
    off (a half-rate wingtip: the drift's random walk has grown): the others' prediction,
    good to 2 mm and saying so, is fused with it, and the fused point is as good and as honest
    as the prediction. Where the carried point states millimetres, nothing is fused."""
    import batbench.tracker.skin as skin

    model, rig, q, xyz, truth, uv = _flight()
    rng = np.random.default_rng(5)
    sd = 2e-3
    guess = truth + rng.normal(0, sd, truth.shape)

    def sure(tri, R, p):
        return guess, np.broadcast_to(np.eye(3) * sd**2, (*tri.shape, 3))

    monkeypatch.setattr(skin, "predict_from_others", sure)
    gap = ~np.isfinite(uv).all(-1).any(1)                               # no camera sees it
    assert gap.sum() >= 20 * model.n_marker
    unsure = np.where(gap[..., None], 0.03**2, 1e-8) * np.ones(3)      # (F, M, 3) m²
    drift = skin.estimate_skin_drift(model, rig, q, xyz, uv, marker_var=unsure)
    assert drift.fused[gap].mean() > 0.9 and not drift.fused[~gap].any()
    assert not drift.rescued[gap].any()            # no disagreement: none taken as lost
    err = (xyz + drift.world - truth)[gap]
    assert np.median(np.linalg.norm(err, axis=-1)) < 1.3 * np.median(
        np.linalg.norm((guess - truth)[gap], axis=-1))
    z = err / np.sqrt(drift.world_var[gap])
    assert 0.85 < np.mean(np.abs(z) < 2) <= 1.0
    # the carried point's own few millimetres: it is kept
    sure_of_itself = skin.estimate_skin_drift(model, rig, q, xyz, uv)
    assert not sure_of_itself.fused.any()


def test_the_one_view_vetoes_a_fusion_with_a_prediction_it_contradicts(monkeypatch):
    """A prediction 60 mm off and sure of itself, a carried point that states 30 mm: where one
    camera sees the marker where the carried point is, the prediction is neither taken nor
    fused; where no camera does, nothing speaks against it."""
    import batbench.tracker.skin as skin

    model, rig, q, xyz, truth, uv = _flight(one_view=True)
    views = np.isfinite(uv).all(-1).sum(1)

    def wrong(tri, R, p):
        return truth + [0.06, 0.0, 0.0], np.broadcast_to(np.eye(3) * 1e-6, (*tri.shape, 3))

    monkeypatch.setattr(skin, "predict_from_others", wrong)
    unsure = np.where((views < 2)[..., None], 0.03**2, 1e-8) * np.ones(3)
    drift = skin.estimate_skin_drift(model, rig, q, xyz, uv, marker_var=unsure)
    one = views == 1
    assert one.sum() > 100
    assert not drift.rescued[one].any() and not drift.fused[one].any()
    assert (drift.rescued | drift.fused)[views == 0].all()
