"""The stepwise Tracker in marker mode against simulated truth (issue 5, fast versions).

The full accuracy runs (bundled sample and other seeds, 240 frames) are in
``benchmarks/marker_accuracy.py``; these use a 100-frame flight.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from batbench import schema
from batbench.errors import InputError
from batbench.filtering import Gaussian
from batbench.io import open_sequence, open_track
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import (
    StateLayout,
    Tracker,
    TrackerConfig,
    TrackerStateError,
    estimate_process_noise,
)
from batbench.tracker.baseline import triangulation_baseline
from batbench.tracker.before_start import time_reversed
from batbench.tracker.dynamics import PoseConstraint, chol_process_noise, transition_matrix

WING_AND_LEG = slice(3, None)     # angle axis: body roll/pitch/yaw first, then the joints


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "seq"
    simulate(out, SimulationConfig(n_frames=100, seed=21), progress=False)
    return open_sequence(out)


@pytest.fixture(scope="module")
def tracked(sequence):
    tracker = Tracker(sequence)
    tracker.initialize()
    tracker.run(progress=False)
    smoothed = tracker.smooth()
    return tracker, smoothed


def rms_error(ds, truth, skip=10):
    err = ds.joint_angle.values[skip:, WING_AND_LEG] - truth.joint_angle.values[skip:,
                                                                                 WING_AND_LEG]
    return float(np.sqrt(np.nanmean(err**2))), err


def test_marker_mode_tracks_every_frame_accurately(tracked, sequence):
    tracker, smoothed = tracked
    truth = sequence.truth
    ds = tracker.ds
    assert bool(ds.q.notnull().all())
    rms_filter, err = rms_error(ds, truth)
    rms_smooth, _ = rms_error(smoothed, truth)
    # the targets (filter <= 1 deg, worst joint <= 2.5, smoother <= 0.7) on a short flight
    assert rms_filter < 1.0, rms_filter
    assert np.sqrt(np.nanmean(err**2, axis=0)).max() < 2.5
    assert rms_smooth < min(rms_filter, 0.7)
    # honest uncertainty: the truth inside +-2 sigma for most (frame, joint)
    z = np.abs(err / ds.joint_angle_std.values[10:, WING_AND_LEG])
    assert 0.85 < np.mean(z < 2) < 0.995
    assert int(ds.diverged.sum()) == 0
    nis_ratio = float((ds.nis / ds.n_measurements).mean())
    assert 0.7 < nis_ratio < 1.3
    # marker positions and the reported quaternion
    xyz_err = np.linalg.norm(ds.marker_xyz.values - truth.marker_xyz.values, axis=-1)
    assert np.median(xyz_err[10:]) < 1e-3
    np.testing.assert_allclose(np.linalg.norm(ds.q.values[:, 3:7], axis=1), 1, atol=1e-9)


def test_occluded_markers_are_not_measured(tracked, sequence):
    tracker, _ = tracked
    ds = tracker.ds
    measured = ds.observed_uv.notnull().all("uv_axis").values[1:]
    predicted_visible = ds.visible.values[1:].astype(bool)
    assert not (measured & ~predicted_visible).any()
    truth_hidden = ~sequence.truth.visible.values[1:].astype(bool)
    assert truth_hidden.any() and not (measured & truth_hidden).any()


def test_a_custom_marker_the_mesh_hides_is_measured(sequence):
    """A lab's custom marker sits on a surface the mesh only guesses at: one at the body's
    centre is inside the body's mesh for every camera, and its digitised points are used."""
    model = Tracker(sequence).model.with_custom_markers(
        [("core", "body", [0.0, 0.0, 0.0])])
    q = sequence.truth.q.values[:12]
    uv_core = sequence.rig.project(model.marker_positions(q)[:, -1:])       # (F, C, 1, 2)
    obs = sequence.observations.isel(frame=slice(0, 12))
    core = obs.isel(marker=[0]).assign_coords(marker=["core"]).copy(deep=True)
    core["uv"][:] = uv_core
    core["sigma"][:] = float(np.nanmedian(obs.sigma.values))
    both = xr.concat([obs, core], dim="marker")
    tracker = Tracker(model=model, rig=sequence.rig, observations=both,
                      fps=sequence.fps)
    tracker.initialize(frame=0)
    tracker.run(progress=False)
    ds = tracker.ds
    hidden = ~ds.visible.sel(marker="core").values[1:].astype(bool)
    used = ds.observed_uv.sel(marker="core").notnull().all("uv_axis").values[1:]
    assert hidden.mean() > 0.9 and used[hidden].mean() > 0.9


def test_stepwise_calls_equal_run_and_order_is_checked(sequence, tracked):
    tracker, _ = tracked
    stepper = Tracker(sequence)
    with pytest.raises(TrackerStateError, match="initialize"):
        stepper.correct("cam0", "left_wrist", [10.0, 10.0])
    stepper.initialize()
    with pytest.raises(TrackerStateError, match="predict"):
        stepper.update()
    for _ in range(5):
        stepper.predict()
        stepper.measure()
        stepper.update()
    # equal up to rounding (BLAS may use other threads outside run())
    np.testing.assert_allclose(stepper.ds.q.values[:6], tracker.ds.q.values[:6], rtol=0,
                               atol=1e-9)
    assert stepper.frame == 5
    assert np.isnan(stepper.ds.q.values[6:]).all()


def test_run_and_iter_run_finish_a_half_done_cycle(sequence, tracked):
    """After predict() (or predict() and measure()), run and iter_run first finish that frame."""
    tracker, _ = tracked
    a = Tracker(sequence)
    a.initialize()
    a.predict()
    a.run(stop=4, progress=False)
    b = Tracker(sequence)
    b.initialize()
    b.predict()
    b.measure()
    assert list(b.iter_run(stop=4)) == [1, 2, 3]
    for t in (a, b):
        assert t.frame == 3 and t.stage == "updated"
        np.testing.assert_allclose(t.ds.q.values[:4], tracker.ds.q.values[:4], rtol=0,
                                   atol=1e-9)


def test_rewind_then_run_reproduces_the_track(sequence, tracked):
    tracker, _ = tracked
    again = Tracker(sequence)
    again.initialize()
    again.run(stop=40, progress=False)
    again.rewind(20)
    assert again.frame == 20 and np.isnan(again.ds.q.values[21:]).all()
    with pytest.raises(TrackerStateError, match="not been tracked"):
        again.rewind(30)
    again.run(stop=40, progress=False)
    np.testing.assert_allclose(again.ds.q.values[:40], tracker.ds.q.values[:40], rtol=0,
                               atol=1e-12)


def test_correction_is_used_recorded_saved_and_survives_rewind(sequence, tmp_path):
    t = Tracker(sequence)
    t.initialize()
    t.run(stop=31, progress=False)
    before = t.ds.q.values[30].copy()
    truth_uv = sequence.truth.uv.sel(frame=30, camera="cam1", marker="left_d3_tip").values
    t.correct("cam1", "left_d3_tip", truth_uv + [4.0, -3.0], sigma=0.3)
    after = t.ds.q.values[30].copy()
    assert not np.allclose(before, after)
    m, c = t.model.marker_names.index("left_d3_tip"), 1
    np.testing.assert_allclose(t.ds.observed_uv.values[30, c, m], truth_uv + [4.0, -3.0])
    assert t.ds.observed_source.values[30, c, m] == schema.Source.USER
    assert t.ds.correction_frame.values.tolist() == [30]
    t.rewind(25)
    assert t.ds.correction_marker.values.tolist() == ["left_d3_tip"]
    t.run(stop=31, progress=False)
    np.testing.assert_allclose(t.ds.q.values[30], after, atol=1e-12)
    path = t.save(tmp_path / "track.nc")
    back = open_track(path)
    assert back.correction_camera.values.tolist() == ["cam1"]
    np.testing.assert_allclose(back.correction_uv.values[0], truth_uv + [4.0, -3.0])


def test_bad_corrections_are_rejected(sequence):
    t = Tracker(sequence)
    t.initialize()
    with pytest.raises(InputError, match="not a point inside"):
        t.correct("cam0", "left_wrist", [5000.0, 3.0])
    with pytest.raises(InputError, match="unknown marker"):
        t.correct("cam0", "left_pinky", [5.0, 3.0])


def test_save_round_trip_and_plain_netcdf(tracked, tmp_path):
    tracker, smoothed = tracked
    path = tracker.save(tmp_path / "result.nc")
    back = open_track(path)
    xr.testing.assert_identical(back, tracker.ds)
    assert back.attrs["Conventions"] == "CF-1.10" and back.attrs["smoothed"] == 0
    assert TrackerConfig.from_toml(back.attrs["config"]) == tracker.config
    tracker.save(tmp_path / "smoothed.nc", smoothed=True)
    assert open_track(tmp_path / "smoothed.nc").attrs["smoothed"] == 1
    with netCDF4.Dataset(path) as nc:                         # no batbench, no xarray
        assert nc.variables["joint_angle"].units == "degree"
        assert nc.variables["marker_xyz"].units == "m"
        for name in ("q", "joint_angle_std", "observed_uv", "nis"):
            assert nc.variables[name].long_name


def test_mismatched_observations_are_errors(sequence):
    obs = sequence.observations
    renamed = obs.assign_coords(camera=["a", "b", "c", "d"])
    with pytest.raises(InputError, match="do not match the calibration"):
        Tracker(sequence, observations=renamed)
    bad_marker = obs.assign_coords(marker=["wingtip"] + list(obs.marker.values[1:]))
    with pytest.raises(InputError, match="wingtip"):
        Tracker(sequence, observations=bad_marker)


def test_triangulation_baseline_on_the_same_data(sequence):
    obs = sequence.observations
    from batbench.model import load

    model = load("bat52")
    uv = obs.uv.transpose("frame", "camera", "marker", "uv_axis").values[:30]
    res = triangulation_baseline(model, sequence.rig, uv, progress=False)
    seen2 = (np.isfinite(uv).all(-1).sum(1) >= 2)
    np.testing.assert_array_equal(res.complete, seen2.all(-1))
    err = np.degrees(model.joint_angles(res.q)) - sequence.truth.joint_angle.values[:30]
    assert np.sqrt(np.nanmean(err[:, WING_AND_LEG] ** 2)) < 4.0


def test_a_bat_larger_than_the_model_is_measured(tmp_path):
    """The size factor is estimated at initialisation and held as a near-constant state."""
    out = tmp_path / "big"
    simulate(out, SimulationConfig(n_frames=40, seed=22, size=(768, 768), animal_scale=1.08),
             progress=False)
    seq = open_sequence(out)
    t = Tracker(seq)
    fit = t.initialize()
    assert fit.scale == pytest.approx(1.08, abs=0.01)
    t.run(progress=False)
    scale = t.ds.state_mean.sel(state="scale").values
    assert np.all(np.abs(scale[10:] - 1.08) < 0.005)
    xyz_err = np.linalg.norm(t.ds.marker_xyz.values - seq.truth.marker_xyz.values, axis=-1)
    assert np.median(xyz_err[10:]) < 1.5e-3


def test_process_noise_estimate_recovers_a_known_density():
    """Sample the exact discretisation of white-noise acceleration, then estimate its density."""
    rng = np.random.default_rng(0)
    dt, sigma = 1e-3, 50.0
    layout = StateLayout(1, order=1, has_scale=False)
    F = transition_matrix(layout, dt)
    L = chol_process_noise(layout, dt, [sigma])
    x = np.zeros((20000, 2))
    w = rng.normal(size=(20000, 2))
    for k in range(1, len(x)):
        x[k] = F @ x[k - 1] + L @ w[k]
    est = estimate_process_noise([x[:, :1]], 1 / dt, ["left_elbow_flexion"], groups=False)
    assert est["left_elbow_flexion"] == pytest.approx(sigma, rel=0.05)


def test_quaternion_constraint_projects_mean_and_covariance():
    layout = StateLayout(8, order=1, has_scale=False)
    rng = np.random.default_rng(1)
    mean = rng.normal(size=16)
    A = rng.normal(size=(16, 16))
    g = Gaussian.from_covariance(mean, A @ A.T + np.eye(16))
    out = PoseConstraint(layout, radial_std=1e-4)(g)
    u = out.mean[3:7]
    assert np.linalg.norm(u) == pytest.approx(1.0, abs=1e-12)
    assert abs(out.mean[11:15] @ u) < 1e-12
    P = out.covariance
    assert u @ P[3:7, 3:7] @ u == pytest.approx(1e-8, rel=1e-6)
    assert np.allclose(np.triu(out.chol_cov, 1), 0) and (np.diag(out.chol_cov) > 0).all()


def test_config_round_trips_through_toml():
    config = replace(TrackerConfig(), dynamics="constant_acceleration", occlusion="keep")
    assert TrackerConfig.from_toml(config.to_toml()) == config
    with pytest.raises(InputError, match="dynamics"):
        TrackerConfig(dynamics="teleport")


def test_streaming_smoother_equals_the_batch_smoother(sequence):
    """smooth() makes each record from its posterior as its backward pass reaches it: the
    records' predictions equal the forward pass's priors bit for bit, the result equals the batch
    smoother over the stored posteriors bit for bit, and a correction is smoothed with the
    corrected posterior (never a stale record)."""
    from threadpoolctl import threadpool_limits

    from batbench.filtering import Gaussian, PredictionRecord
    from batbench.filtering import smooth as batch_smooth

    t = Tracker(sequence)
    t.initialize()
    priors = {}
    for _ in range(20):
        frame = t.frame + 1
        priors[frame] = t.predict()
        t.measure()
        t.update()

    def batch():
        idx = list(range(t.initial_frame, t.frame + 1))     # frame numbers = positions here
        posts = Gaussian(t.ds.state_mean.values[idx], t.ds.chol_cov.values[idx])
        records = PredictionRecord.stack([t.prediction_record(k) for k in idx[:-1]])
        # on the tracker's one BLAS thread: with more, LAPACK rounds otherwise (1e-14)
        with threadpool_limits(limits=t.config.blas_threads, user_api="blas"):
            return idx, batch_smooth(posts, records, constraint=t.pose_constraint)

    for k in range(t.initial_frame, t.frame):
        record = t.prediction_record(k)
        np.testing.assert_array_equal(record.predicted.mean, priors[k + 1].mean)
        np.testing.assert_array_equal(record.predicted.chol_cov, priors[k + 1].chol_cov)
    first = t.smooth()
    idx, ref = batch()
    np.testing.assert_array_equal(first.state_mean.values[idx], ref.mean)
    np.testing.assert_array_equal(first.chol_cov.values[idx], ref.chol_cov)
    truth_uv = sequence.truth.uv.sel(frame=20, camera="cam1", marker="left_d3_tip").values
    t.correct("cam1", "left_d3_tip", truth_uv + [3.0, 2.0], sigma=0.3)
    again = t.smooth()
    idx, ref = batch()
    np.testing.assert_array_equal(again.state_mean.values[idx], ref.mean)
    np.testing.assert_array_equal(again.chol_cov.values[idx], ref.chol_cov)
    assert not np.array_equal(again.state_mean.values[idx], first.state_mean.values[idx])


def test_open_track_names_what_is_wrong(tmp_path):
    from batbench.errors import FormatError

    with pytest.raises(FormatError, match="no such track file"):
        open_track(tmp_path / "missing.nc")
    (tmp_path / "text.nc").write_text("not netcdf")
    with pytest.raises(FormatError, match="not a readable NetCDF file"):
        open_track(tmp_path / "text.nc")
    xr.Dataset({"x": ("t", np.arange(3.0))}).to_netcdf(tmp_path / "other.nc")
    with pytest.raises(FormatError, match=r"not a batbench track \(missing q, joint_angle"):
        open_track(tmp_path / "other.nc")


def test_restart_after_divergence_recovers_the_animal():
    """The animal jumps 4.5 cm (in 3D, seen consistently by every camera) at frame 60: the
    filter flags the frames it cannot follow, re-initialises from the frame's observations
    after ``restart_after`` of them, records where, tracks on, and the smoother handles the
    break."""
    seq = open_sequence(Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight")
    obs = seq.observations.copy(deep=True)
    uv = obs.uv.transpose("frame", "camera", "marker", "uv_axis").values.copy()
    xyz = seq.truth.marker_xyz.values[60:] + [0.0, 0.04, 0.02]
    uv[60:] = np.where(np.isfinite(uv[60:]), seq.rig.project(xyz), np.nan)
    obs["uv"] = (("frame", "camera", "marker", "uv_axis"), uv)
    tracker = Tracker(rig=seq.rig, observations=obs, fps=seq.fps)
    k, stop = tracker.config.restart_after, 90
    tracker.initialize()
    ds = tracker.run(stop=stop, progress=False)
    restarted = np.flatnonzero(ds.restarted.values)
    assert restarted.size == 1 and 60 < restarted[0] <= 60 + 2 * k
    assert ds.diverged.values[60:restarted[0] + 1].all()
    assert not ds.diverged.values[restarted[0] + 1:stop].any()
    assert np.nanmedian(ds.reprojection_error.values[restarted[0] + 1:stop]) < 0.5
    assert any("re-initialised" in m for m in tracker.messages)
    smoothed = tracker.smooth()
    assert int(smoothed.q.notnull().all("dof").sum()) == stop
    # without restarts the same flight stays lost through the frames the restart recovered
    after = slice(restarted[0] + 1, restarted[0] + 11)
    tracker = Tracker(rig=seq.rig, observations=obs, fps=seq.fps,
                      config=TrackerConfig(restart_after=0))
    tracker.initialize()
    ds = tracker.run(stop=stop, progress=False)
    assert ds.restarted.sum() == 0 and ds.diverged.values[after].sum() >= 5
    assert np.nanmedian(ds.reprojection_error.values[after]) > 0.5


def test_a_filter_that_keeps_most_points_is_given_time_before_a_restart():
    """Diverged frames with most points kept (a model that misfits the animal for a while)
    restart only after a long run; frames whose points the gate mostly rejected (the animal
    predicted elsewhere) restart after ``restart_after``."""
    from batbench.tracker.restart import LONG_DIVERGED_RUN, lost_frames, restart_due

    n = 40
    diverged = np.zeros(n, int)
    diverged[5:] = 1
    kept_measurements = np.full(n, 12)

    def due(i, rejected, tried=(), restart_after=3):
        return restart_due(diverged, rejected, kept_measurements, i, init_index=0,
                           restart_after=restart_after, tried=tried)

    rejected = np.where(diverged, 7, 0)            # 7 of 13 points rejected: not lost
    assert not lost_frames(diverged, rejected, kept_measurements).any()
    first = next(i for i in range(n) if due(i, rejected))
    assert first == 5 + LONG_DIVERGED_RUN - 1
    rejected = np.where(diverged, 20, 0)           # 20 of 26: three quarters or more
    lost = lost_frames(diverged, rejected, kept_measurements)
    assert lost[5:].all() and not lost[:5].any()
    assert next(i for i in range(n) if due(i, rejected)) == 7
    # a restart tried (or refused) waits restart_after frames before the next try
    assert not due(8, rejected, tried=[7])
    assert due(10, rejected, tried=[7])
    assert not due(30, rejected, restart_after=0)


def test_smoother_cross_covariance_is_the_joint_posteriors(sequence):
    """smooth(cross_cov=True) changes no estimate (bit for bit) and adds Cov(x_k, x_k+1) =
    G_k P_k+1^s: each pair of frames' joint covariance is then positive semi-definite (over the
    entries the unit-quaternion projection leaves alone: it shrinks P_k^s after the step), and
    its correlation is close to 1 for the slowly moving body (the frames move together)."""
    t = Tracker(sequence)
    t.initialize()
    t.run(stop=12, progress=False)
    plain = t.smooth()
    joint = t.smooth(cross_cov=True)
    assert "cross_cov" not in plain
    for name in ("state_mean", "chol_cov", "q", "q_std"):
        np.testing.assert_array_equal(joint[name].values, plain[name].values)
    frames = range(t.initial_frame, t.frame)
    C = joint["cross_cov"].values
    assert np.isnan(C[t.frame]).all() and np.isfinite(C[list(frames)]).all()
    L = joint["chol_cov"].values
    states = [str(s) for s in joint.state.values]
    free = [i for i, s in enumerate(states) if not s.startswith(("body_q", "d_body_q"))]
    free2 = np.r_[free, np.add(free, len(states))]
    for k in frames:
        G = t._record(k).smoother_gain
        np.testing.assert_allclose(C[k], G @ (L[k + 1] @ L[k + 1].T), rtol=1e-12,
                                   atol=1e-12 * np.abs(C[k]).max())
        P0, P1 = L[k] @ L[k].T, L[k + 1] @ L[k + 1].T
        pair = np.block([[P0, C[k]], [C[k].T, P1]])[np.ix_(free2, free2)]
        assert np.linalg.eigvalsh(0.5 * (pair + pair.T)).min() > -1e-9 * np.trace(pair)
        i = states.index("body_x")
        assert C[k][i, i] / np.sqrt(P0[i, i] * P1[i, i]) > 0.9


def test_frames_before_the_start_are_tracked_backward_then_forward(sequence, tracked):
    """A start at frame 30: the frames before it come back (a time-reversed pass finds the
    first frame's state, then one forward track), nearly as accurate as a track started at
    frame 0; switched off, they stay NaN."""
    truth = sequence.truth
    tracker = Tracker(sequence)
    tracker.initialize(frame=30)
    ds = tracker.run(progress=False)
    assert tracker.initial_frame == 0
    assert ds.q.notnull().all().item()
    assert any("before the start tracked backward from frame 30" in m for m in tracker.messages)
    early = slice(0, 30)

    def rms(track):
        err = track.joint_angle.values[early, WING_AND_LEG] - \
            truth.joint_angle.values[early, WING_AND_LEG]
        return float(np.sqrt(np.mean(err**2)))

    reference = rms(tracked[0].ds)                       # the same frames, started at frame 0
    assert rms(ds) < 1.5 * reference + 0.5, (rms(ds), reference)
    smoothed = tracker.smooth()
    assert rms(smoothed) < rms(ds)
    # coverage of the truth by the filtered +-2 sigma on those frames: not overconfident
    z = (ds.joint_angle - truth.joint_angle.sel(frame=ds.frame)) / ds.joint_angle_std
    assert float((abs(z.values[early, WING_AND_LEG]) < 2).mean()) > 0.85

    forward_only = Tracker(sequence, config=TrackerConfig(track_before_start=False))
    forward_only.initialize(frame=30)
    ds = forward_only.run(progress=False)
    assert forward_only.initial_frame == 30
    assert ds.q.isnull().all("dof").values[:30].all()
    assert ds.q.notnull().all("dof").values[30:].all()


def test_a_tracker_of_other_frames_shares_the_parts_and_starts_empty(sequence):
    """The backward pass of track_before_start is made by Tracker._sharing: it must hold every
    field a tracker made by __init__ holds (a field added to __init__ but not to _PARTS or
    _begin fails here), the parts the very objects, the state its own."""
    from batbench.tracker.corrections import Corrections

    tracker = Tracker(sequence)
    tracker.initialize()
    frames, uv, sigma, source = tracker._obs
    rev = Tracker._sharing(tracker, (np.arange(5), uv[4::-1], sigma[4::-1], source[4::-1]),
                           Corrections())
    assert set(vars(rev)) == set(vars(Tracker(sequence)))
    for name in Tracker._PARTS:
        assert getattr(rev, name) is getattr(tracker, name), name
    assert rev.stage == "new" and rev.frame is None and rev.messages == []
    assert rev._arrays is not tracker._arrays and rev.n_frames == 5
    assert rev.ds.q.isnull().all()


def test_time_reversal_negates_rates_only(sequence):
    tracker = Tracker(sequence)
    tracker.initialize()
    g = tracker._posterior(tracker._init_index)
    back = time_reversed(tracker.layout, g)
    lay = tracker.layout
    np.testing.assert_array_equal(back.mean[lay.velocity], -g.mean[lay.velocity])
    np.testing.assert_array_equal(back.mean[lay.q], g.mean[lay.q])
    assert (np.diag(back.chol_cov) >= 0).all()
    np.testing.assert_allclose(time_reversed(tracker.layout, back).covariance, g.covariance)


def test_the_tracker_does_its_linear_algebra_on_the_configured_blas_threads(sequence,
                                                                            monkeypatch):
    """Every stage runs on ``config.blas_threads``, whatever the caller's BLAS uses.

    A batch worker has one BLAS thread; with more, LAPACK's rounding differs and a serial
    run's track would not equal the workers' (it did, by 1e-14, through the constructor's
    Cholesky of the process noise; the stepwise methods called on their own, the records for
    the smoother and the skin drift were also outside the limit)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import batbench.tracker.dynamics as dynamics
    import batbench.tracker.skin as skin
    import batbench.tracker.tracker as tracker_module

    seen = []

    def recording(function):
        def wrapped(*args, **kwargs):
            seen.append((function.__name__, max(p["num_threads"] for p in threadpool_info()
                                                if p["user_api"] == "blas")))
            return function(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(dynamics, "chol_process_noise", recording(dynamics.chol_process_noise))
    monkeypatch.setattr(skin, "estimate_skin_drift", recording(skin.estimate_skin_drift))
    monkeypatch.setattr(tracker_module, "ukf_predict", recording(tracker_module.ukf_predict))
    with threadpool_limits(limits=2, user_api="blas"):
        tracker = Tracker(sequence, config=TrackerConfig(blas_threads=1))
        tracker.initialize()
        tracker.run(stop=int(tracker.ds["frame"][5]), progress=False)
        tracker.predict()                   # the stepwise calls on their own, as a script may
        tracker.measure()
        tracker.update()
        tracker.prediction_record(tracker.frame - 1)
        tracker.follow_skin()
        outside = max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
    assert outside == 2                         # the caller's setting is restored afterwards
    assert {name for name, _ in seen} == {"chol_process_noise", "estimate_skin_drift",
                                          "predict"}
    assert all(threads == 1 for _, threads in seen), seen
