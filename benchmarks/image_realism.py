"""Image-mode accuracy on realistic images beside today's plain ones (issue 11).

For each seed, two flights differing only in their images are simulated (the same flight,
animal, rig, observation noise and clicks): ``plain`` (black backdrop, identical dots, no blur,
8-bit noise: today's) and ``realistic`` (:meth:`batbench.sim.RenderConfig.realistic`: a lit
textured backdrop with specks, dots of 0.7-1.7 times the size and 30-100% of the contrast,
motion blur over a 180-degree shutter, 12-bit shot and read noise). Each is tracked from its
pixels from the frame-0 clicks with the default image evidence (fused prediction,
``TrackerConfig(allow_unobserved=True)`` as in ``ablation.py``) and scored as there: filtered
and smoothed RMS of the 46 wing and leg joint angles (degrees), the worst joint, the fraction
within +-2 sigma, lost markers and wrong measurements (more than 3 px from the truth), the
corner measurements' median distance from the true projections, and the smoothed 3D marker
error against ``truth.marker_xyz`` (median and 95th percentile, mm).

``--mismatch`` adds the issue's true-animal options to every flight (``--bone-length-sd 0.08
--marker-offset-sd 0.003 --calibration-error 1 --outlier-rate 0.01``; the outliers only
touch ``observations.nc``, which the image mode does not use except for the clicks' frame).

Measured (80 frames, 4 cameras 1024 x 1024; degrees; "lost" (frame, marker) pairs, "wrong"
measurements more than 3 px off; corner px median; smoothed 3D marker error in mm; frames
flagged as diverged; worst joints: hip rotation and d3/d4 PIP flexion):

=====  ==============  ===========  ============  ======  ====  =====  =====  ============  ===
seed   images          RMS filt/sm  worst f/sm    in 2sd  lost  wrong  px     3D mm med/p95 div
=====  ==============  ===========  ============  ======  ====  =====  =====  ============  ===
11     plain           0.41 / 0.27  1.72 / 1.23   98.8%   0     0      0.077  0.05 / 0.16   0
11     realistic       0.76 / 0.50  2.24 / 1.67   81.8%   4     244    0.220  0.12 / 1.69   16
12     plain           4.78 / 4.67  28.1 / 27.5   92.0%   80    59     0.077  0.05 / 4.55   2
12     realistic       0.73 / 0.46  2.48 / 1.12   85.3%   49    309    0.221  0.10 / 1.77   18
11     plain+mism.     25.4 / 25.3  73.9 / 73.5   17.6%   1568  173    0.061  13.0 / 227    67
11     realistic+mism. 18.7 / 19.0  45.4 / 48.0    6.4%   1011  180    0.243  5.1 / 48.0    79
=====  ==============  ===========  ============  ======  ====  =====  =====  ============  ===

Realistic images roughly double the joint-angle error, triple the corner measurements' distance
from the truth (blur, noise, fainter and larger dots), bring hundreds of wrong measurements
(specks and blurred dots; none on plain images) and under-cover the truth (82-85% within 2
sigma instead of 92-99%). Seed 12's plain flight goes wrong at the left d3 PIP flexion (80
lost (frame, marker) pairs; main's code gives the same figures, the plain flights being
byte-identical; the realistic flight happens to avoid it). With ``--mismatch`` the image
mode, which only estimates an overall scale, loses the animal on both kinds of image (so does
marker mode on such a flight: 17 degrees RMS, 79 of 80 frames flagged): the tracker's
personalisation (issue 11, deliverable 2) is what these flights measure.

Usage: ``python benchmarks/image_realism.py [--seeds 11] [--frames 80] [--size 1024 1024]
[--mismatch] [--keep DIR] [--json]``; with ``--json`` the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from ablation import CONFIGS, interaction

from batbench.demo import accuracy_summary, corner_errors
from batbench.io import open_sequence
from batbench.sim import RenderConfig, SimulationConfig, simulate
from batbench.tracker import Tracker, TrackerConfig
from batbench.tracker.images import ImageEvidence

MISMATCH = dict(bone_length_sd=0.08, marker_offset_sd=0.003, calibration_error=1.0,
                outlier_rate=0.01)
KINDS = {"plain": RenderConfig(), "realistic": RenderConfig.realistic()}


def marker_error_mm(track, truth) -> dict:
    """Median and 95th percentile of the 3D marker error (mm) over tracked frames."""
    frames = track.frame.values
    markers = [m for m in track.marker.values if m in truth.marker.values]
    est = track["marker_xyz"].sel(marker=markers).transpose("frame", "marker", "xyz_axis")
    true = truth["marker_xyz"].sel(frame=frames, marker=markers).transpose(
        "frame", "marker", "xyz_axis")
    error = np.linalg.norm(est.values - true.values, axis=-1).ravel() * 1e3
    error = error[np.isfinite(error)]
    return {"median": float(np.median(error)), "p95": float(np.percentile(error, 95))}


def evaluate(path, *, frames: int | None = None) -> dict:
    """Track one flight from its pixels (fused prediction) and score it (module docstring)."""
    seq = open_sequence(path)
    n = seq.n_frames if frames is None else min(int(frames), seq.n_frames)
    evidence = ImageEvidence(CONFIGS["fused"])
    tracker = Tracker(seq, config=TrackerConfig(allow_unobserved=True), evidence=evidence)
    tracker.initialize()
    start = time.perf_counter()
    tracker.run(stop=None if n == seq.n_frames else int(tracker.ds.frame.values[n]),
                progress=False)
    elapsed = time.perf_counter() - start
    evidence.close()
    smoothed = tracker.smooth()
    tracked = tracker.ds.frame.values[:n]
    filtered, smoothed = tracker.ds.sel(frame=tracked), smoothed.sel(frame=tracked)
    truth = seq.truth
    return {
        "sequence": Path(path).name, "frames": n,
        "filtered": accuracy_summary(filtered, truth),
        "smoothed": accuracy_summary(smoothed, truth),
        **interaction(filtered, truth),
        "corner_median_px": corner_errors(filtered, truth)["median"],
        "marker_mm": marker_error_mm(smoothed, truth),
        "frames_per_second": (n - 1) / elapsed,
        "diverged_frames": int(filtered.diverged.sum()),
    }


def _row(r) -> str:
    f, s = r["filtered"], r["smoothed"]
    return (f"{r['seed']:>5} {r['kind']:>10}  {f['rms']:5.2f} {s['rms']:5.2f}  "
            f"{f['worst']:5.2f} {s['worst']:5.2f} {s['worst_joint']:<20} "
            f"{f['within_2sigma']:6.1%}  {r['lost']:5d} {r['wrong']:5d}  "
            f"{r['corner_median_px']:5.3f}  {r['marker_mm']['median']:5.2f} "
            f"{r['marker_mm']['p95']:6.2f}  {r['diverged_frames']:4d}")


HEADER = (f"{'seed':>5} {'images':>10}  {'RMS deg':>11}  {'worst deg':>11} {'(smoothed)':<20} "
          f"{'in 2sd':>6}  {'lost':>5} {'wrong':>5}  {'px':>5}  {'3D mm':>12}  {'div':>4}\n"
          f"{'':>5} {'':>10}  {'filt':>5} {'smth':>5}  {'filt':>5} {'smth':>5} {'':<20} "
          f"{'filt':>6}  {'':>5} {'':>5}  {'':>5}  {'med':>5} {'p95':>6}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[11])
    parser.add_argument("--frames", type=int, default=80, help="frames per flight")
    parser.add_argument("--size", type=int, nargs=2, default=(1024, 1024), metavar=("W", "H"))
    parser.add_argument("--kinds", nargs="*", default=list(KINDS), choices=list(KINDS))
    parser.add_argument("--mismatch", action="store_true",
                        help="a true animal unlike the model, an imperfect calibration")
    parser.add_argument("--keep", metavar="DIR", help="simulate into DIR and keep the flights")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep or tmp)
        print(HEADER, flush=True)
        for seed in args.seeds:
            for kind in args.kinds:
                config = SimulationConfig(seed=seed, n_frames=args.frames,
                                          size=tuple(args.size), render=KINDS[kind],
                                          **(MISMATCH if args.mismatch else {}))
                out = root / f"{kind}{seed}"
                simulate(out, config, overwrite=True, progress=False)
                r = evaluate(out, frames=args.frames)
                r.update(seed=seed, kind=kind, mismatch=bool(args.mismatch))
                results.append(r)
                print(_row(r), flush=True)
    if args.json:
        print(json.dumps({"results": results,
                          "config": {"frames": args.frames, "seeds": args.seeds,
                                     "size": list(args.size), "mismatch": args.mismatch}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
