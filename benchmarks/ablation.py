"""Ablation of the image mode's prediction: Kalman only, optical flow only, fused (eq. 9).

Each configuration tracks the same flights from their pixels, without corrections, from the
frame-0 clicks (``TrackerConfig(allow_unobserved=True)`` for every run: the clicks of seed 12
leave the hip rotation undetermined, a straight knee hides it). Configurations
(:class:`batbench.tracker.images.ImageConfig`):

* ``kalman`` — the corner search is centred and sized by the SR-UKF prediction alone;
* ``flow`` — by the Lucas–Kanade prediction alone (markers it loses are not measured);
* ``fused`` — eq. 9 on both (the default, the paper's);
* ``fused+fallback`` — fused, and a marker whose corner search fails is measured at its flow
  prediction (``flow_fallback=True``, ``Source.FLOW``).

Flights: the bundled sample and freshly simulated flights of other seeds (default 11 and 12;
``batbench.sim.simulate`` into a temporary folder). Reported per flight and configuration:

* ``filtered`` / ``smoothed``: RMS error of the 46 wing and leg joint angles (degrees, every
  tracked frame including the initial one), the worst joint angle and its RMS, and the fraction
  of (frame, joint) whose truth lies within ±2σ;
* ``lost_frame_fraction``: the fraction of frames after the initial one in which *some marker
  is lost*. A marker is lost at a frame when the truth has it visible (``truth.visible``: in the
  image, in front of the camera and not hidden by the mesh, at its rendered sub-pixel position)
  in at least one camera, but no camera measured it (``observed_uv`` NaN in every camera);
  ``lost``: the number of such (frame, marker) pairs;
* ``wrong``: measurements used in an update (``observed_uv`` finite, corner or flow source)
  more than 3 px from the marker's true projection — another dot, or a feature that is not a
  dot;
* ``corrections``: how many corrections a user would have had to make, counted as ``wrong +
  lost`` (one click per wrong measurement to move it, one click per lost (frame, marker) to
  supply it in one camera). This is an upper bound of the interaction: a lost marker the
  filter carries through from its neighbours would in practice be left alone;
* ``corner_median_px``: median distance of the corner measurements from the true projections;
* ``frames_per_second`` of tracking (filter and images; smoothing excluded) and
  ``diverged_frames``.

Measured (240 frames each; degrees; "lost" (frame, marker) pairs, "wrong" measurements):

==============  ==============  ===========  ===========  ===================  ====  =====
flight          prediction      RMS filt.    RMS smth.    worst filt. / smth.  lost  wrong
==============  ==============  ===========  ===========  ===================  ====  =====
sample (7)      kalman          0.46         0.33         1.56 / 1.43          19    0
sample (7)      flow            0.45         0.33         1.55 / 1.43          0     0
sample (7)      fused           0.45         0.33         1.56 / 1.43          0     0
sample (7)      fused+fallback  0.45         0.33         1.56 / 1.44          0     0
seed 11         kalman          0.61         0.44         2.05 / 1.72          17    0
seed 11         flow            0.60         0.44         1.94 / 1.66          0     0
seed 11         fused           0.59         0.44         2.03 / 1.72          0     1
seed 11         fused+fallback  0.60         0.44         2.04 / 1.73          0     1
seed 12         kalman          0.58         0.42         1.76 / 1.86          37    0
seed 12         flow            0.56         0.42         1.80 / 1.88          0     0
seed 12         fused           0.55         0.42         1.78 / 1.88          0     0
seed 12         fused+fallback  0.55         0.42         1.77 / 1.87          0     0
==============  ==============  ===========  ===========  ===================  ====  =====

Corner measurements lie a median 0.08 px from the true projections on every flight.
The flow carries the search through the first frames, where the Kalman prediction is wide
(seed 12's clicks leave the hip rotation free); fused and flow-only agree within 0.02 degree.
The worst joint is the hip rotation everywhere. With the tracker's motion prior (pose prior and
within-limb correlated noise; the README's "The motion prior") every filtered RMS above fell
by 0.06-0.15 degree and every worst joint by 0.3-1.1 degree from the paper's model.

Usage: ``python benchmarks/ablation.py [--seeds 11 12] [--frames 240] [--no-sample]
[--sequence DIR ...] [--modes kalman flow fused fused+fallback] [--json]``; with ``--json`` the
last line is one JSON object ``{"results": [...], "config": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from batbench.demo import SAMPLE, accuracy_summary, corner_errors
from batbench.io import open_sequence
from batbench.schema import Source
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import Tracker, TrackerConfig
from batbench.tracker.images import ImageConfig, ImageEvidence

CONFIGS = {
    "kalman": ImageConfig(prediction="kalman"),
    "flow": ImageConfig(prediction="flow"),
    "fused": ImageConfig(prediction="fused"),
    "fused+fallback": ImageConfig(prediction="fused", flow_fallback=True),
}
WRONG_PX = 3.0


def interaction(track, truth) -> dict:
    """Lost markers, wrong measurements and the corrections they call for (see the docstring).

    Parameters
    ----------
    track : xarray.Dataset
        Filtered track (``observed_uv``, ``observed_source``), frames from the initial one.
    truth : xarray.Dataset
        ``uv`` and ``visible`` over the same frames, cameras and markers.
    """
    dims = ("frame", "camera", "marker")
    frames = track.frame.values
    truth = truth.sel(frame=frames, camera=track.camera.values, marker=track.marker.values)
    obs = track["observed_uv"].transpose(*dims, "uv_axis").values[1:]
    source = track["observed_source"].transpose(*dims).values[1:]
    visible = truth["visible"].transpose(*dims).values[1:].astype(bool)
    true_uv = truth["uv"].transpose(*dims, "uv_axis").values[1:]
    measured = np.isfinite(obs).all(-1)
    lost = visible.any(axis=1) & ~measured.any(axis=1)                     # (F, M)
    automatic = measured & np.isin(source, (Source.CORNER, Source.FLOW))
    wrong = automatic & (np.linalg.norm(obs - true_uv, axis=-1) > WRONG_PX)
    return {"lost_frame_fraction": float(lost.any(axis=1).mean()) if len(lost) else 0.0,
            "lost": int(lost.sum()), "wrong": int(wrong.sum()),
            "corrections": int(lost.sum() + wrong.sum()),
            "flow_measurements": int((measured & (source == Source.FLOW)).sum())}


def evaluate(path, mode: str, *, frames: int | None = None) -> dict:
    """Track one flight with one configuration; the numbers of the module docstring."""
    seq = open_sequence(path)
    n = seq.n_frames if frames is None else min(int(frames), seq.n_frames)
    evidence = ImageEvidence(CONFIGS[mode])
    tracker = Tracker(seq, config=TrackerConfig(allow_unobserved=True), evidence=evidence)
    tracker.initialize()
    start = time.perf_counter()
    stop = None if n == seq.n_frames else int(tracker.ds.frame.values[n])
    tracker.run(stop=stop, progress=False)
    elapsed = time.perf_counter() - start
    evidence.close()
    smoothed = tracker.smooth()
    tracked = tracker.ds.frame.values[:n]
    filtered, smoothed = tracker.ds.sel(frame=tracked), smoothed.sel(frame=tracked)
    truth = seq.truth
    return {
        "sequence": Path(path).name, "mode": mode, "frames": n,
        "filtered": accuracy_summary(filtered, truth),
        "smoothed": accuracy_summary(smoothed, truth),
        **interaction(filtered, truth),
        "corner_median_px": corner_errors(filtered, truth)["median"],
        "frames_per_second": (n - 1) / elapsed,
        "diverged_frames": int(filtered.diverged.sum()),
    }


def _row(r) -> str:
    f, s = r["filtered"], r["smoothed"]
    return (f"{r['sequence']:>14} {r['mode']:>15}  {f['rms']:5.2f} {s['rms']:5.2f}  "
            f"{f['worst']:5.2f} {s['worst']:5.2f} {s['worst_joint']:<20}  "
            f"{f['within_2sigma']:6.1%} {s['within_2sigma']:6.1%}  "
            f"{r['lost_frame_fraction']:6.1%} {r['lost']:5d} {r['wrong']:5d} "
            f"{r['corrections']:5d}  {r['corner_median_px']:5.3f} {r['frames_per_second']:5.1f}")


HEADER = (f"{'sequence':>14} {'prediction':>15}  {'RMS deg':>11}  {'worst deg':>11} "
          f"{'(smoothed)':<20}  {'within 2 sigma':>13}  {'lost frm':>6} {'lost':>5} "
          f"{'wrong':>5} {'corr':>5}  {'px':>5} {'fps':>5}\n"
          f"{'':>14} {'':>15}  {'filt':>5} {'smth':>5}  {'filt':>5} {'smth':>5} {'':<20}  "
          f"{'filt':>6} {'smth':>6}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[11, 12],
                        help="simulate flights of these seeds (default 11 12)")
    parser.add_argument("--frames", type=int, default=240, help="frames per flight")
    parser.add_argument("--no-sample", action="store_true", help="skip the bundled sample")
    parser.add_argument("--sequence", nargs="*", default=[], metavar="DIR",
                        help="more sequence folders (with truth.nc and clicks)")
    parser.add_argument("--modes", nargs="*", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = ([] if args.no_sample else [SAMPLE]) + [Path(p) for p in args.sequence]
        for seed in args.seeds:
            out = Path(tmp) / f"seed{seed}"
            simulate(out, SimulationConfig(seed=seed, n_frames=args.frames), progress=False)
            paths.append(out)
        print(HEADER, flush=True)
        for path in paths:
            for mode in args.modes:
                r = evaluate(path, mode, frames=args.frames)
                results.append(r)
                print(_row(r), flush=True)
    if args.json:
        print(json.dumps({"results": results,
                          "config": {"frames": args.frames, "seeds": args.seeds,
                                     "modes": args.modes, "wrong_px": WRONG_PX}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
