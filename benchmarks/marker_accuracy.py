"""Marker-mode accuracy, calibration and speed against simulated truth, with the baseline.

For the bundled sample and freshly simulated flights of other seeds (4 cameras, 0.5 px marker
noise, true self-occlusion plus 10% random misses, frame-0 clicks of 1.5 px), track in marker
mode and report, over all wing and leg joints (the 46 joint angles; the first 10 frames after
initialisation are included):

* filtered and smoothed RMS joint-angle error (degrees) and the worst joint's RMS;
* the fraction of (frame, joint) whose truth lies within +-2 sigma;
* the triangulation baseline on the same observations: the fraction of frames where it cannot
  triangulate every marker, and its RMS error;
* frames per second of marker-mode tracking and the share of that time spent in the SR-UKF
  (``predict``, ``update`` and ``iterated_update``, measurement function included; the
  smoother's records are made by ``smooth()``, not timed).

``--variants`` adds the same runs with other motion models: ``paper`` (constant velocity with
independent acceleration noise and a weak neutral-pose prior at initialisation, as in the paper
but with M_a diagonal) and ``pose-prior`` (the shipped pose prior, independent noise); the
default (``shipped``) adds the within-limb correlation of the noise. ``--kinds`` adds flights of
the seeds whose coordination differs from the training flights' (``flight_kinds.py``), to show
what the learned prior costs when a bat moves otherwise.

Usage: ``python benchmarks/marker_accuracy.py [--seeds 11 12] [--frames 240]
[--variants shipped paper pose-prior] [--kinds "as trained" "legs shifted"] [--json]``
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from flight_kinds import KINDS, flight_of_kind

import batbench.tracker.tracker as tracker_module
from batbench.io import open_sequence
from batbench.model import load
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import PosePrior, ProcessNoise, Tracker, TrackerConfig
from batbench.tracker.baseline import triangulation_baseline

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"
JOINTS = slice(3, None)


class _Timer:
    """Wraps a function of the tracker module and adds up the time spent in it."""

    def __init__(self, name):
        self.name, self.total = name, 0.0
        self.inner = getattr(tracker_module, name)

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.inner(*args, **kwargs)
        finally:
            self.total += time.perf_counter() - start


def errors(ds, truth):
    err = ds.joint_angle.values[:, JOINTS] - truth.joint_angle.values[:, JOINTS]
    per_joint = np.sqrt(np.nanmean(err**2, axis=0))
    names = ds.angle.values[JOINTS]
    z = np.abs(err / ds.joint_angle_std.values[:, JOINTS])
    return {"rms": float(np.sqrt(np.nanmean(err**2))), "worst": float(per_joint.max()),
            "worst_joint": str(names[np.argmax(per_joint)]),
            "within_2sigma": float(np.nanmean(z < 2))}


@functools.cache
def baseline(path):
    """The triangulation baseline's incomplete-frame fraction and errors on one sequence."""
    seq = open_sequence(path)
    model = load("bat52")
    uv = seq.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    base = triangulation_baseline(model, seq.rig, uv, progress=False)
    err = np.degrees(model.joint_angles(base.q))[:, JOINTS] - \
        seq.truth.joint_angle.values[:, JOINTS]
    return {"fraction_frames_incomplete": base.fraction_incomplete,
            "rms": float(np.sqrt(np.nanmean(err**2))),
            "worst": float(np.sqrt(np.nanmean(err**2, axis=0)).max())}


def variant_config(name: str) -> TrackerConfig:
    """The tracker configuration of a ``--variants`` name."""
    independent = replace(ProcessNoise.for_model("bat52"), correlation=())
    return {"shipped": TrackerConfig(),
            "pose-prior": TrackerConfig(process_noise=independent),
            "paper": TrackerConfig(pose_prior=PosePrior(), process_noise=independent)}[name]


def evaluate(path, config=None):
    seq = open_sequence(path)
    timers = {n: _Timer(n) for n in ("ukf_predict", "update", "iterated_update")}
    for n, t in timers.items():
        setattr(tracker_module, n, t)
    try:
        tracker = Tracker(seq, config=config)
        tracker.initialize()
        start = time.perf_counter()
        tracker.run(progress=False)
        elapsed = time.perf_counter() - start
    finally:
        for n, t in timers.items():
            setattr(tracker_module, n, t.inner)
    smoothed = tracker.smooth()
    n_steps = tracker.n_frames - 1
    return {
        "sequence": str(path.name if hasattr(path, "name") else path),
        "frames": tracker.n_frames,
        "filtered": errors(tracker.ds, seq.truth),
        "smoothed": errors(smoothed, seq.truth),
        "baseline": baseline(path),
        "frames_per_second": n_steps / elapsed,
        "filter_share": sum(t.total for t in timers.values()) / elapsed,
        "diverged_frames": int(tracker.ds.diverged.sum()),
        "tracked_every_frame": bool(tracker.ds.q.notnull().all()),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[11, 12])
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--no-sample", action="store_true")
    parser.add_argument("--variants", nargs="*", default=["shipped"],
                        choices=["shipped", "pose-prior", "paper"])
    parser.add_argument("--kinds", nargs="*", default=["as trained"], choices=list(KINDS),
                        help="kinds of flight simulated for the seeds (the sample is as trained)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = [] if args.no_sample else [(SAMPLE, "as trained")]
        for kind in args.kinds:
            for seed in args.seeds:
                out = Path(tmp) / f"seed{seed}" if kind == "as trained" else \
                    Path(tmp) / f"seed{seed}_{kind.replace(' ', '_')}"
                simulate(out, SimulationConfig(seed=seed, n_frames=args.frames,
                                               flight=flight_of_kind(kind)), progress=False)
                paths.append((out, kind))
        for variant in args.variants:
            for p, kind in paths:
                r = evaluate(p, variant_config(variant))
                r["variant"], r["kind"] = variant, kind
                results.append(r)
                f, s, b = r["filtered"], r["smoothed"], r["baseline"]
                print(f"{variant:>10} {r['sequence']:>24}: filtered {f['rms']:.2f} deg "
                      f"(worst {f['worst']:.2f} {f['worst_joint']}), smoothed {s['rms']:.2f} "
                      f"(worst {s['worst']:.2f}), "
                      f"within 2 sigma {f['within_2sigma']:.1%} / {s['within_2sigma']:.1%}; "
                      f"baseline {b['rms']:.2f} deg, incomplete frames "
                      f"{b['fraction_frames_incomplete']:.0%}; {r['frames_per_second']:.0f} "
                      f"frames/s, filter {r['filter_share']:.0%} of it")
    summary = {
        "median_frames_per_second": float(np.median([r["frames_per_second"] for r in results])),
        "median_filter_share": float(np.median([r["filter_share"] for r in results])),
        "results": results,
    }
    if args.json:
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
