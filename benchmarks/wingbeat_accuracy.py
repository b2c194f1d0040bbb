"""Wingbeat parameters of tracked simulated flights against the simulator's truth (issue 14).

Simulated flights (seeds 400-..., the odd ones manoeuvring) are tracked in marker mode and
smoothed (``batbench.batch.track_many``); :func:`batbench.analysis.wingbeats` measures each
wingbeat of the track, with its standard deviation propagated from the posterior, and of the
simulator's noiseless ``truth.nc`` (its poses and bone lengths: the known frequency and
amplitude of each wingbeat under the same definitions). Wingbeats are paired by the time of
their top (within a quarter period). Reported per parameter: the fraction of wingbeats whose
truth lies within +-2 sigma of the estimate (done criterion for frequency and stroke amplitude:
90-98%), the RMS error, and the median sigma; also the mean measured frequency against the
frequency the simulator was given (``[simulation.flight]`` of ``sequence.toml``: the mean of
its per-wingbeat variation).

Usage: ``python benchmarks/wingbeat_accuracy.py [--seeds 10] [--frames 250] [--fps 500] [--json]``
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from flight_kinds import simulate_flights

from batbench.analysis import PARAMETERS, wingbeats
from batbench.batch import track_many
from batbench.io import open_sequence, open_track


def paired(est, truth):
    """Index pairs (estimate, truth) of wingbeats of one side with tops within 1/4 period."""
    pairs = []
    for i in range(est.sizes["wingbeat"]):
        same = np.flatnonzero(truth.side.values == est.side.values[i])
        if same.size == 0:
            continue
        gap = np.abs(truth.t_top.values[same] - est.t_top.values[i])
        j = same[np.argmin(gap)]
        if gap.min() < 0.25 / float(est.frequency[i]):
            pairs.append((i, int(j)))
    return pairs


def compare(est, truth):
    """Per wingbeat: ``{parameter: (estimate, sigma, truth)}`` for the paired wingbeats."""
    rows = []
    for i, j in paired(est, truth):
        rows.append({p: (float(est[p][i]), float(est[f"{p}_std"][i]), float(truth[p][j]))
                     for p in PARAMETERS})
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=400)
    parser.add_argument("--frames", type=int, default=250)
    parser.add_argument("--fps", type=float, default=500.0)
    parser.add_argument("--size", type=int, default=512, help="image size, px")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    rows, given, measured = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        seeds = list(range(args.first_seed, args.first_seed + args.seeds))
        simulate_flights(tmp, seeds, frames=args.frames, fps=args.fps,
                         size=(args.size, args.size))
        result = track_many([{"name": f"s{s}", "sequence": str(tmp / f"s{s}")} for s in seeds],
                            tmp / "tracks", workers=args.workers, progress=False,
                            defaults={"mode": "markers", "smooth": True,
                                      "no_personalise": True, "allow_unobserved": True,
                                      "cross_cov": True})
        assert not result.failed, result.table()
        for seed in seeds:
            seq = open_sequence(tmp / f"s{seed}")
            est = wingbeats(open_track(tmp / "tracks" / f"s{seed}.nc"))
            rows += compare(est, wingbeats(seq.truth))
            table = tomllib.loads((tmp / f"s{seed}" / "sequence.toml").read_text())
            given.append(float(table["simulation"]["flight"]["frequency"]))
            measured.append(float(est.frequency.mean()) if est.sizes["wingbeat"] else np.nan)
    report = {"seeds": args.seeds, "frames": args.frames, "fps": args.fps,
              "wingbeats": len(rows), "parameters": {}}
    for p in PARAMETERS:
        e, s, t = (np.array([r[p][k] for r in rows]) for k in range(3))
        report["parameters"][p] = {"within_2sigma": float(np.mean(np.abs(e - t) <= 2 * s)),
                                   "rms_error": float(np.sqrt(np.mean((e - t) ** 2))),
                                   "median_sigma": float(np.median(s))}
    report["frequency_given_vs_measured_hz"] = [[g, m] for g, m in zip(given, measured,
                                                                         strict=True)]
    report["seconds"] = time.perf_counter() - start
    print(f"{len(rows)} wingbeats of {args.seeds} flights ({args.frames} frames at "
          f"{args.fps:g} fps): truth within 2 sigma / RMS error / median sigma")
    for p, v in report["parameters"].items():
        print(f"  {p:>20}: {v['within_2sigma']:6.1%}  {v['rms_error']:.4g}  "
              f"{v['median_sigma']:.4g}")
    diff = np.array([m - g for g, m in zip(given, measured, strict=True)])
    print(f"  mean measured minus simulated frequency: {np.nanmean(diff):+.3f} Hz "
          f"(flights' own wingbeat variation included); {report['seconds']:.0f} s")
    if args.json:
        print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
