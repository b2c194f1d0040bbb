"""Leave-one-flight-out check of a motion prior estimated from tracked flights (issue 14).

What a lab does with its own bats, done on simulated flights whose truth is known: track N
flights with the shipped prior (smoothed, marker mode), estimate a prior from N - 1 of the
tracks with ``batbench prior estimate``'s estimators, track the held-out flight with it, and
count how often the truth lies within +-2 sigma of the estimate (fraction of frames x joint
angles, body roll/pitch/yaw excluded as in ``marker_accuracy.py``; 95.4% is nominal). The
flights are of test seeds (300-...), none of the shipped prior's training seeds (100-119); the
odd ones manoeuvre. Flights are tracked with ``batbench.batch.track_many``.

Done criterion of issue 14: the prior estimated from 10 simulated tracked flights gives a
coverage of 88-98% on held-out flights.

Usage: ``python benchmarks/prior_coverage.py [--flights 10] [--frames 150] [--size 1024]
[--workers 2] [--json]`` (``--size``: the rendered frames' width and height, px; the flights
are tracked in marker mode, so it changes only the rig's focal lengths and the time spent
rendering).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from flight_kinds import simulate_flights

from batbench.batch import track_many
from batbench.io import open_sequence, open_track
from batbench.tracker.prior import estimate_prior_from_tracks

JOINTS = slice(3, None)


def coverage(track, truth) -> tuple[float, float]:
    """(fraction within 2 sigma, RMS error deg) of the joint angles over all tracked frames."""
    err = track.joint_angle.values[:, JOINTS] - truth.joint_angle.values[:, JOINTS]
    z = np.abs(err) / track.joint_angle_std.values[:, JOINTS]
    ok = np.isfinite(z)
    return float(np.mean(z[ok] < 2)), float(np.sqrt(np.mean(err[ok] ** 2)))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=10)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--first-seed", type=int, default=300)
    parser.add_argument("--size", type=int, default=1024, help="image size, px")
    parser.add_argument("--workers", type=int, default=2, help="0: serially, no Dask")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        seeds = list(range(args.first_seed, args.first_seed + args.flights))
        simulate_flights(tmp / "seq", seeds, frames=args.frames, size=(args.size, args.size))
        common = {"mode": "markers", "no_personalise": True, "allow_unobserved": True}
        shipped = track_many([{"name": f"s{s}", "sequence": str(tmp / "seq" / f"s{s}"),
                               "smooth": True} for s in seeds], tmp / "shipped",
                             workers=args.workers, defaults=common, progress=False)
        assert not shipped.failed, shipped.table()
        held = []
        for seed in seeds:
            others = [tmp / "shipped" / f"s{s}.nc" for s in seeds if s != seed]
            estimate_prior_from_tracks(others).write(tmp / f"prior_s{seed}.toml")
            for smooth in (False, True):
                held.append({"name": f"s{seed}_{'smoothed' if smooth else 'filtered'}",
                             "sequence": str(tmp / "seq" / f"s{seed}"), "smooth": smooth,
                             "prior": str(tmp / f"prior_s{seed}.toml")})
        result = track_many(held, tmp / "held_out", workers=args.workers, defaults=common,
                            progress=False)
        assert not result.failed, result.table()
        rows = []
        for seed in seeds:
            truth = open_sequence(tmp / "seq" / f"s{seed}").truth
            row = {"seed": seed}
            for kind in ("filtered", "smoothed"):
                cov, rms = coverage(open_track(tmp / "held_out" / f"s{seed}_{kind}.nc"), truth)
                row[kind] = {"within_2sigma": cov, "rms_deg": rms}
            cov, rms = coverage(open_track(tmp / "shipped" / f"s{seed}.nc"), truth)
            row["shipped_prior_smoothed"] = {"within_2sigma": cov, "rms_deg": rms}
            rows.append(row)
    report = {"flights": args.flights, "frames": args.frames, "results": rows,
              "mean_within_2sigma": {k: float(np.mean([r[k]["within_2sigma"] for r in rows]))
                                     for k in ("filtered", "smoothed",
                                               "shipped_prior_smoothed")},
              "range_within_2sigma": {k: [float(min(r[k]["within_2sigma"] for r in rows)),
                                          float(max(r[k]["within_2sigma"] for r in rows))]
                                      for k in ("filtered", "smoothed")},
              "seconds": time.perf_counter() - start}
    for r in rows:
        print(f"seed {r['seed']}: held out, prior from the others: filtered "
              f"{r['filtered']['within_2sigma']:.1%} ({r['filtered']['rms_deg']:.2f} deg), "
              f"smoothed {r['smoothed']['within_2sigma']:.1%} "
              f"({r['smoothed']['rms_deg']:.2f} deg); shipped prior smoothed "
              f"{r['shipped_prior_smoothed']['within_2sigma']:.1%}")
    m = report["mean_within_2sigma"]
    print(f"mean within 2 sigma: filtered {m['filtered']:.1%}, smoothed {m['smoothed']:.1%} "
          f"(target 88-98%); {report['seconds']:.0f} s")
    if args.json:
        print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
