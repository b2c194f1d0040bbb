"""Fast versions of the marker-mode benchmarks (the full runs are in ``benchmarks/``)."""

from __future__ import annotations

import json
from pathlib import Path


def test_marker_accuracy_fast_version(benchmarks, capsys):
    marker_accuracy = benchmarks("marker_accuracy")
    marker_accuracy.main(["--no-sample", "--seeds", "21", "--frames", "25", "--variants",
                          "shipped", "paper", "--kinds", "as trained", "legs shifted", "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    report = json.loads(out[-1])
    rows = [(r["variant"], r["kind"]) for r in report["results"]]
    assert rows == [("shipped", "as trained"), ("shipped", "legs shifted"),
                    ("paper", "as trained"), ("paper", "legs shifted")]
    for r in report["results"]:
        assert r["frames"] == 25 and r["tracked_every_frame"]
        # (a fraction is always within [0, 1]: what can fail is the coverage being honest)
        assert 0 < r["filtered"]["rms"] < 5 and r["filtered"]["within_2sigma"] > 0.5
        assert 0 < r["filter_share"] < 1
    # the two kinds are different flights, the two variants different trackers
    by = {(r["variant"], r["kind"]): r for r in report["results"]}
    assert by["shipped", "as trained"]["baseline"] != by["shipped", "legs shifted"]["baseline"]
    assert by["shipped", "as trained"]["filtered"] != by["paper", "as trained"]["filtered"]
    assert len(out) == 4 + 1


def test_marker_accuracy_mismatch_fast_version(benchmarks, capsys):
    """A mismatched animal, personalised; ``--calibration-error 0`` writes the rig that
    rendered (the control that tells what a calibration's error costs)."""
    marker_accuracy = benchmarks("marker_accuracy")
    marker_accuracy.main(["--no-sample", "--seeds", "21", "--frames", "30", "--variants",
                          "--kinds", "--mismatch", "--no-twelve", "--calibration-error", "0",
                          "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    (row,) = json.loads(out[-1])["mismatched"]
    assert row["sequence"] == "seed21_mismatch_calibration0px"
    assert row["calibration_rms_px"] == 0.0
    assert row["frames"] == 30 and row["tracked_every_frame"]
    assert 0 < row["filtered"]["rms"] < 10
    assert 0 < row["bone_length_median_abs_rel_error"] < 0.2


def test_motion_prior_scripts_fast_version(benchmarks, capsys):
    estimate = benchmarks("estimate_motion_prior")
    estimate.main([])                              # prints, writes nothing without --write
    text = capsys.readouterr().out
    shipped = (Path(estimate.NOISE_OUT).read_text(), Path(estimate.POSE_OUT).read_text())
    assert all(part.strip() in text for part in shipped), \
        "the shipped priors differ from what estimate_motion_prior.py computes: rerun --write"
    choose = benchmarks("choose_motion_prior")
    choose.main(["--seeds", "100", "--frames", "15", "--shrinkage", "0.3", "--no-baselines"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and "shrinkage 0.3" in lines[1]
    assert all(kind in lines[1] for kind in ("as trained", "legs shifted", "all perturbed"))


def test_workbench_latency_fast_version(benchmarks, capsys):
    workbench_latency = benchmarks("workbench_latency")
    workbench_latency.main(["--repeat", "2", "--json"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(report) == {"click_before_fit", "click_correction", "step_tracked",
                           "step_tracking"}
    assert report["click_before_fit"]["n"] == 2 * len(workbench_latency.MARKERS)
    for name, r in report.items():
        assert r["n"] >= 2, name
        # the camera views are drawn first, inside the whole; the handler is part of both;
        # one thread's CPU time cannot exceed the wall time it was measured over
        assert 0 < r["handler_median_ms"] <= r["views_median_ms"] <= r["median_ms"], name
        assert 0 < r["cpu_median_ms"] <= r["median_ms"] * 1.001 + 0.1, name
