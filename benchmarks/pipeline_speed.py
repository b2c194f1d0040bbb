"""Frames per second of the whole pixel pipeline, with a breakdown by stage.

Tracks the bundled sample (4 cameras, 1024 x 1024 px PNG frames) in image mode: reading the
frames, optical flow, fusion (eq. 9), Harris corners, visibility (mesh rays), SR-UKF prediction
and update, and the track's outputs (angles, marker positions, reprojection errors).

Two runs of the same frames:

1. **as shipped** (``ImageConfig()``: the next frames are read in a background thread while
   the filter works) — the headline ``frames_per_second``, no instrumentation;
2. **serial and instrumented** (``prefetch=False``): every stage is wrapped with a timer (module
   attributes and methods replaced for the run, restored afterwards) and reported in ms per
   frame; ``other`` is the rest of the step (the tracker's gating and bookkeeping, Python).

Timing is wall-clock (``time.perf_counter``); run with ``OPENBLAS_NUM_THREADS=1`` on an otherwise
idle machine. Frame 0 (initialisation) is not timed.

Measured (2-core shared machine, 239 frames): median 51.6 frames/s as shipped over eleven runs,
48.7-55.4 (about 19.4 ms/frame), 38-40 serial; with the motion prior of the README (pose prior,
within-limb correlated noise) median 54.7 over five runs, 52.3-55.2, 38-40 serial. Per frame,
serial (before the motion prior): reading 7.4 ms (hidden by the
read-ahead thread), optical flow 6.0 (on crops around the markers), corners 3.9, start points
and fusion 0.65; the tracker's own work 7.1 ms: predicted markers (FK and projection of 109
sigma points) 1.7, posterior outputs 1.65, mesh visibility 1.4, update 0.7 (iterated 0.1),
SR-UKF prediction 0.45 (closed form: the transition is linear; the smoother's records are made
by ``smooth()``), the rest 1.2 (gating, bookkeeping). Running the four cameras' flow and corner
searches on two threads was slower (the numpy parts hold the GIL), so they run in turn.

Usage: ``python benchmarks/pipeline_speed.py [--frames 240] [--sequence DIR] [--json]``; with
``--json`` the last line is one JSON object with ``frames_per_second``,
``frames_per_second_serial`` and ``breakdown_ms_per_frame``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import batbench.io.sequence as sequence_module
import batbench.tracker.images as images_module
import batbench.tracker.tracker as tracker_module
from batbench.demo import SAMPLE
from batbench.features import OpticalFlowTracker
from batbench.io import open_sequence
from batbench.tracker import Tracker, TrackerConfig
from batbench.tracker.images import ImageConfig, ImageEvidence

# stage name -> (owner, attribute): what is wrapped
STAGES = {
    "read frames": (sequence_module.Sequence, "frames"),
    "optical flow": (OpticalFlowTracker, "predict"),
    "flow start points": (images_module.ImageEvidence, "start_points"),
    "fusion (eq. 9)": (images_module, "fuse_predictions"),
    "corners": (images_module, "refine_markers"),
    "kalman prediction": (tracker_module, "ukf_predict"),
    "predicted markers": (tracker_module.Tracker, "_predicted_markers"),
    "visibility": (tracker_module, "marker_visibility"),
    "update": (tracker_module, "update"),
    "iterated update": (tracker_module, "iterated_update"),
    "outputs": (tracker_module.Tracker, "_write_posterior"),
}


@contextmanager
def instrumented(stages=STAGES):
    """Wrap every stage with a timer; yields ``{stage: seconds}`` (filled as it runs)."""
    totals = {name: 0.0 for name in stages}
    saved = []
    for name, (owner, attr) in stages.items():
        if not hasattr(owner, attr):
            continue
        inner = getattr(owner, attr)

        def timed(*args, _inner=inner, _name=name, **kwargs):
            start = time.perf_counter()
            try:
                return _inner(*args, **kwargs)
            finally:
                totals[_name] += time.perf_counter() - start

        saved.append((owner, attr, inner))
        setattr(owner, attr, timed)
    try:
        yield totals
    finally:
        for owner, attr, inner in saved:
            setattr(owner, attr, inner)


def track(path, frames: int, config: ImageConfig) -> tuple[float, Tracker]:
    """Seconds to track ``frames`` frames after initialisation, and the tracker."""
    seq = open_sequence(path)
    evidence = ImageEvidence(config)
    tracker = Tracker(seq, config=TrackerConfig(allow_unobserved=True), evidence=evidence)
    tracker.initialize()
    stop = None if frames >= seq.n_frames else int(tracker.ds.frame.values[frames])
    start = time.perf_counter()
    tracker.run(stop=stop, progress=False)
    elapsed = time.perf_counter() - start
    evidence.close()
    return elapsed, tracker


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--sequence", default=str(SAMPLE), metavar="DIR")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args(argv)
    path = Path(args.sequence)
    seq = open_sequence(path)
    n = min(args.frames, seq.n_frames)
    steps = n - 1
    size = [int(x) for x in seq.rig[0].size]

    elapsed, _ = track(path, n, ImageConfig())
    fps = steps / elapsed
    with instrumented() as totals:
        elapsed_serial, _ = track(path, n, ImageConfig(prefetch=False))
    fps_serial = steps / elapsed_serial
    breakdown = {k: 1e3 * v / steps for k, v in totals.items() if v > 0}
    breakdown["other"] = 1e3 * elapsed_serial / steps - sum(breakdown.values())

    print(f"{path.name}: {len(seq.rig)} cameras x {size[0]}x{size[1]} px, {steps} frames")
    print(f"  as shipped (frames read ahead): {fps:6.1f} frames/s ({1e3 / fps:.1f} ms/frame)")
    print(f"  serial, instrumented          : {fps_serial:6.1f} frames/s "
          f"({1e3 / fps_serial:.1f} ms/frame)")
    for name, ms in sorted(breakdown.items(), key=lambda kv: -kv[1]):
        share = ms * fps_serial / 1e3
        print(f"    {name:<20} {ms:6.2f} ms/frame  {share:6.1%}")
    if args.json:
        print(json.dumps({"frames_per_second": fps, "frames_per_second_serial": fps_serial,
                          "breakdown_ms_per_frame": breakdown, "frames": steps,
                          "cameras": len(seq.rig), "size": size,
                          "sequence": path.name}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
