"""Wingbeat segmentation and parameters (issue 14) on simulator kinematics with known truth."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from batbench.analysis import PARAMETERS, WingbeatConfig, phase_average, wingbeats
from batbench.errors import InputError
from batbench.model import load
from batbench.sim import FlightConfig, wingbeat

FPS = 500.0


def flight_dataset(config: FlightConfig, n_frames=260, *, sigma=None, rng=0):
    """A track-like Dataset of simulated poses; with ``sigma`` a posterior of that spread."""
    model = load("bat52")
    flight = wingbeat(model, n_frames, config=config, rng=None)
    q = flight.q
    v = np.gradient(q, 1 / FPS, axis=0)
    dofs = list(model.dof_names)
    ds = xr.Dataset(
        {"q": (("frame", "dof"), q),
         "joint_angle": (("frame", "angle"), np.degrees(model.joint_angles(q)))},
        coords={"frame": np.arange(n_frames), "dof": dofs, "angle": list(model.angle_names)},
        attrs={"fps": FPS, "model": "bat52"})
    if sigma is not None:
        states = dofs + ["scale"] + [f"d_{d}" for d in dofs]
        x = np.concatenate([q, np.ones((n_frames, 1)), v], axis=1)
        sd = np.concatenate([np.full(len(dofs), sigma[0]), [1e-3],
                             np.full(len(dofs), sigma[1])])
        chol = np.broadcast_to(np.diag(sd), (n_frames, len(sd), len(sd)))
        ds = ds.assign_coords(state=states, state_col=states)
        ds["state_mean"] = (("frame", "state"), x)
        ds["chol_cov"] = (("frame", "state", "state_col"), chol.copy())
        ds["joint_angle_std"] = (("frame", "angle"),
                                 np.full(ds.joint_angle.shape, np.degrees(sigma[0])))
    return ds, flight


PERIODIC = FlightConfig(fps=FPS, frequency=9.0, period_cv=0.0, amplitude_cv=0.0)


def test_periodic_flight_gives_the_simulated_frequency_every_wingbeat():
    ds, flight = flight_dataset(PERIODIC)
    w = wingbeats(ds)
    assert w.sizes["wingbeat"] >= 6                       # 4.7 wingbeats: 3-4 per wing
    assert set(w.side.values) == {"left", "right"}
    np.testing.assert_allclose(w.frequency, 9.0, rtol=2e-3)
    # a periodic motion gives the same wingbeat again: amplitude, ratio, plane, span
    for p in ("stroke_amplitude", "downstroke_ratio", "stroke_plane_angle", "span_ratio"):
        left = w[p].values[w.side.values == "left"]
        assert np.ptp(left) < 0.01 * max(abs(left.mean()), 1), p
    assert float(w.stroke_amplitude.mean()) > 60                     # a full wingbeat
    assert 0.4 < float(w.downstroke_ratio.mean()) < 0.6
    assert np.all(w.frequency_std.values == 0)                       # no posterior: no sigma


def test_stroke_amplitude_follows_the_simulated_amplitude():
    small, _ = flight_dataset(PERIODIC)
    big, _ = flight_dataset(FlightConfig(fps=FPS, frequency=9.0, period_cv=0.0,
                                         amplitude_cv=0.0, amplitude_scale=1.2))
    a, b = wingbeats(small).stroke_amplitude.mean(), wingbeats(big).stroke_amplitude.mean()
    assert 1.1 < float(b / a) < 1.3


def test_per_wingbeat_period_variation_is_measured():
    """With period variation the measured periods follow the simulator's tops of the stroke."""
    config = FlightConfig(fps=FPS, frequency=9.0, period_cv=0.1, amplitude_cv=0.0,
                          cycle_seed=3)
    ds, flight = flight_dataset(config, n_frames=400)
    w = wingbeats(ds)
    left = w.where(w.side == "left", drop=True)
    # the simulator's tops: integer crossings of the cycle count (phase / 2 pi)
    s = flight.phase / (2 * np.pi)
    t = np.arange(len(s)) / FPS
    tops = [np.interp(k, s, t) for k in range(int(np.ceil(s[0])), int(s[-1]) + 1)]
    true_periods = np.diff(tops)
    measured = 1 / left.frequency.values
    assert np.std(measured) > 0.02 * np.mean(measured)            # it does vary
    # each measured wingbeat matches the simulator's period that starts nearest its top
    for t0, period in zip(left.t_top.values, measured, strict=True):
        k = int(np.argmin(np.abs(np.array(tops[:-1]) - t0)))
        assert abs(period - true_periods[k]) < 0.03 * true_periods[k]


def test_gaps_drop_only_the_wingbeats_they_touch():
    ds, _ = flight_dataset(PERIODIC)
    full = wingbeats(ds)
    left = full.where(full.side == "left", drop=True)
    gapped = ds.copy(deep=True)
    top = int(left.frame_top.values[1])
    gapped["q"][top - 1:top + 2] = np.nan                   # a gap on the second top
    w = wingbeats(gapped)
    kept = w.where(w.side == "left", drop=True)
    # the wingbeats ending and starting at that top are gone, the others are unchanged
    assert top not in set(kept.frame_top.values)
    assert kept.sizes["wingbeat"] == left.sizes["wingbeat"] - 2
    assert set(kept.frame_top.values) <= set(left.frame_top.values)
    for ft in kept.frame_top.values:
        a = float(kept.frequency.where(kept.frame_top == ft, drop=True)[0])
        b = float(left.frequency.where(left.frame_top == ft, drop=True)[0])
        assert a == pytest.approx(b)


def test_sigma_points_agree_with_monte_carlo():
    """The documented propagation: sigma-point std within 15% of Monte Carlo (5000 draws)."""
    ds, _ = flight_dataset(PERIODIC, sigma=(np.radians(0.5), np.radians(20.0)))
    sp = wingbeats(ds)
    mc = wingbeats(ds, WingbeatConfig(method="monte_carlo", n_samples=5000), rng=1)
    assert sp.sizes["wingbeat"] == mc.sizes["wingbeat"] > 0
    for p in PARAMETERS:
        a, b = sp[f"{p}_std"].values, mc[f"{p}_std"].values
        assert np.all(a > 0)
        np.testing.assert_allclose(a, b, rtol=0.15, err_msg=p)
        # and the means agree to a small fraction of the spread
        assert np.all(np.abs(sp[p].values - mc[p].values) < 0.2 * b), p


def test_three_frame_events_sigma_points_agree_with_monte_carlo():
    """With the smoother's cross-covariance the tops and bottoms come from three frames' poses
    jointly: sigma points agree with Monte Carlo draws of that joint Gaussian, and the more the
    frames' errors move together the smaller the timing's spread (none of it from rates)."""
    ds, _ = flight_dataset(PERIODIC, sigma=(np.radians(0.5), np.radians(20.0)))
    P = np.einsum("fij,fkj->fik", ds.chol_cov.values, ds.chol_cov.values)
    stds = {}
    for rho in (0.8, 0.98):
        # Cov(x_k, x_k+1) = rho P: a stationary Gauss-Markov chain, Cov(x_k-1, x_k+1) = rho² P
        joint = ds.assign(cross_cov=(("frame", "state", "state_col"), rho * P))
        sp = wingbeats(joint)
        mc = wingbeats(joint, WingbeatConfig(method="monte_carlo", n_samples=5000), rng=2)
        assert sp.sizes["wingbeat"] == mc.sizes["wingbeat"] > 0
        for p in ("frequency", "downstroke_ratio", "stroke_amplitude"):
            a, b = sp[f"{p}_std"].values, mc[f"{p}_std"].values
            assert np.all(a > 0)
            np.testing.assert_allclose(a, b, rtol=0.15, err_msg=f"{p}, rho {rho}")
        stds[rho] = float(np.median(sp.frequency_std))
    assert stds[0.98] < 0.5 * stds[0.8]


def test_phase_average_of_identical_wingbeats_has_no_spread():
    ds, _ = flight_dataset(PERIODIC)
    avg = phase_average(ds, angles=("shoulder_elevation", "elbow_flexion"))
    assert avg.attrs["n_wingbeats"] >= 6
    assert float(avg.sd.max()) < 0.5                         # degrees: one wingbeat, repeated
    # the averaged curve spans the joint's whole range over the (periodic) flight
    curve = avg["mean"].sel(joint="shoulder_elevation").values
    whole = ds.joint_angle.sel(angle="left_shoulder_elevation").values
    assert np.ptp(curve) == pytest.approx(np.ptp(whole), abs=1.0)


def test_bad_inputs_are_named():
    ds, _ = flight_dataset(PERIODIC, n_frames=60)
    with pytest.raises(InputError, match="no joint angle 'knee_bend'"):
        wingbeats(ds, WingbeatConfig(angles=("knee_bend",)))
    with pytest.raises(InputError, match="no skeleton point 'elbowtip'"):
        wingbeats(ds, WingbeatConfig(landmark="elbowtip"))
    with pytest.raises(InputError, match="method"):
        WingbeatConfig(method="bootstrap")


def test_plots_draw_one_artist_per_wingbeat_and_parameter():
    from batbench.viz import (
        plot_phase_average,
        plot_wingbeat_table,
        plot_wingtip_path,
        wingbeat_table,
    )

    ds, _ = flight_dataset(PERIODIC, sigma=(np.radians(0.5), np.radians(20.0)))
    beats = wingbeats(ds)
    rows = wingbeat_table(beats)
    assert sorted(r[0].split(" (")[0] for r in rows) == sorted(p.replace("_", " ")
                                                             for p in PARAMETERS)
    assert rows[0][1].startswith("9.00")                     # the simulated 9 Hz
    table = plot_wingbeat_table(beats)
    assert len(table.get_celld()) == 3 * (len(PARAMETERS) + 1)
    lines = plot_wingtip_path(beats, side="right")
    assert len(lines) == int((beats.side == "right").sum())
    np.testing.assert_allclose(lines[0].get_xdata(), 100 * beats.wingtip_path.values[
        int(np.flatnonzero(beats.side.values == "right")[0]), :, 0])
    fig = plot_phase_average(phase_average(ds, angles=("shoulder_elevation", "elbow_flexion")))
    assert len([a for a in fig.axes if a.has_data()]) == 2
