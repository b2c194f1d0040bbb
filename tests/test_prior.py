"""Motion priors from a lab's own flights (issue 14): estimate, file, tracker, LOFO check."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
import xarray as xr

from batbench.cli import main, run_command
from batbench.errors import InputError
from batbench.model import load
from batbench.sim import FlightConfig, wingbeat
from batbench.tracker import PosePrior, ProcessNoise, TrackerConfig
from batbench.tracker.prior import MotionPrior, estimate_motion_prior, read_prior


def test_library_estimators_reproduce_the_shipped_prior(benchmarks):
    """The shipped prior came from these estimators: the same flights give the same tables."""
    emp = benchmarks("estimate_motion_prior")
    model = load("bat52")
    flights = emp.training_flights(model)
    prior = estimate_motion_prior(flights, model.dof_names, 1000.0)
    noise = ProcessNoise.for_model("bat52")            # as the shipped TOML files give them
    assert dict(prior.process_noise.per_dof) == dict(noise.per_dof)
    shipped_pairs = [(a, b, round(r, 3)) for a, b, r in noise.correlation]
    assert [(a, b, round(r, 3)) for a, b, r in prior.process_noise.correlation] == shipped_pairs
    assert prior.pose_prior.to_dict() == PosePrior.for_model("bat52").to_dict()


def _track_file(path, q, fps=1000.0, model="bat52"):
    m = load("bat52")
    n = len(q)
    xr.Dataset({"q": (("frame", "dof"), q),
                "joint_angle": (("frame", "angle"), np.degrees(m.joint_angles(q))),
                "marker_xyz": (("frame", "marker", "xyz_axis"), m.marker_positions(q))},
               coords={"frame": np.arange(n), "dof": list(m.dof_names),
                       "angle": list(m.angle_names), "marker": list(m.marker_names),
                       "xyz_axis": ["x", "y", "z"]},
               attrs={"fps": fps, "model": model}).to_netcdf(path)


def test_prior_estimate_command_round_trip_and_tracker_config(tmp_path, capsys):
    model = load("bat52")
    flights = [wingbeat(model, 200, config=FlightConfig(), rng=s).q for s in (1, 2, 3)]
    flights[1][50:60] = np.nan                               # an untracked stretch is skipped
    paths = []
    for k, q in enumerate(flights):
        paths.append(tmp_path / f"t{k}.nc")
        _track_file(paths[-1], q)
    out = tmp_path / "prior.toml"
    assert main(["prior", "estimate", *map(str, paths), "--out", str(out)]) == 0
    assert "--prior" in capsys.readouterr().out
    tomllib.loads(out.read_text())                           # plain TOML
    prior = read_prior(out)
    direct = estimate_motion_prior(flights, model.dof_names, 1000.0)
    assert prior.process_noise.per_dof == direct.process_noise.per_dof
    np.testing.assert_allclose([r for *_, r in prior.process_noise.correlation],
                               [r for *_, r in direct.process_noise.correlation])
    assert prior.pose_prior == direct.pose_prior
    # the tracker takes it, and its saved configuration holds the values themselves
    config = TrackerConfig(prior=out)
    assert config.prior is None and config.process_noise == prior.process_noise
    assert config.pose_prior == prior.pose_prior
    assert TrackerConfig.from_toml(config.to_toml()) == config
    assert TrackerConfig(prior=prior) == config


def test_prior_errors_are_named(tmp_path):
    with pytest.raises(InputError, match="no such prior file"):
        TrackerConfig(prior=tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[process_noise]\nx = 1\n")
    with pytest.raises(InputError, match=r"\[pose_prior.per_dof\]"):
        read_prior(bad)
    prior = MotionPrior(ProcessNoise(), PosePrior())
    with pytest.raises(InputError, match="not both"):
        TrackerConfig(prior=prior, process_noise=ProcessNoise())
    model = load("bat52")
    q = wingbeat(model, 50, rng=1).q
    _track_file(tmp_path / "a.nc", q)
    _track_file(tmp_path / "b.nc", q, fps=500.0)
    with pytest.raises(InputError, match="frame rates"):
        run_command(["prior", "estimate", str(tmp_path / "a.nc"), str(tmp_path / "b.nc"),
                     "--out", str(tmp_path / "p.toml")])


def test_leave_one_flight_out_fast_version(benchmarks, capsys):
    """The benchmark's mechanics on 3 short flights. Two 30-frame flights are too little to
    learn a prior from (the held-out RMS reached 5 degrees); the 10-flight criterion is
    measured by the benchmark itself (README). Small frames: marker mode never reads them."""
    report = benchmarks("prior_coverage").main(["--flights", "3", "--frames", "30",
                                                "--size", "384", "--workers", "0", "--json"])
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["flights"] == 3 and len(printed["results"]) == 3
    assert printed == json.loads(json.dumps(report))
    for row in report["results"]:
        for kind in ("filtered", "smoothed", "shipped_prior_smoothed"):
            assert np.isfinite(row[kind]["rms_deg"]) and row[kind]["rms_deg"] > 0
            assert 0 <= row[kind]["within_2sigma"] <= 1
        # the held-out flight was tracked with its own leave-one-out prior, not the shipped one
        assert row["smoothed"] != row["shipped_prior_smoothed"]
    assert report["mean_within_2sigma"]["filtered"] == pytest.approx(
        np.mean([r["filtered"]["within_2sigma"] for r in report["results"]]))
