"""Propagated initial covariance (paper eq. 4-6) against Monte Carlo re-fits of noisy clicks.

Perturb exact clicks with Gaussian noise of the stated sigma, re-fit, and compare the variance of
the re-fits along the dominant eigen-directions of the propagated covariance (clicks only).
A ratio of 1 is a perfect match; the issue asks for 20%. ``--pose-prior`` fits with the
tracker's shipped pose prior (per-joint mean and spread, :class:`batbench.tracker.PosePrior`) in
place of the weak neutral-pose prior, as ``Tracker.initialize`` does.

Usage: ``python benchmarks/init_covariance.py [--refits 1000] [--sigma 1.0] [--pose-prior]
[--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_initialize import MODEL, make_scene  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from batbench.tracker import PosePrior  # noqa: E402
from batbench.tracker.initialize import fit_initial_pose  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--refits", type=int, default=1000)
    parser.add_argument("--sigma", type=float, default=1.0, help="click noise, px")
    parser.add_argument("--pose-prior", action="store_true",
                        help="fit with the shipped pose prior, as the tracker does")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rig, q, scale, uv = make_scene()
    sigma = np.full(uv.shape[:2], args.sigma)
    prior = {}
    if args.pose_prior:
        mean, std, _ = PosePrior.for_model(MODEL.name).arrays(MODEL.joint_names)
        prior = {"joint_prior_mean": mean, "joint_prior_std": std}
    fit0 = fit_initial_pose(MODEL, rig, uv, sigma, q_guess=q, **prior)
    noise_rng = np.random.default_rng(2)
    samples = []
    for _ in tqdm(range(args.refits), desc="re-fits"):
        f = fit_initial_pose(MODEL, rig, uv + noise_rng.normal(0, args.sigma, uv.shape), sigma,
                             q_guess=fit0.q, **prior)
        samples.append(np.append(f.q, f.scale))
    cov_mc = np.cov(np.array(samples).T)
    w, V = np.linalg.eigh(fit0.cov_clicks)
    names = list(MODEL.dof_names) + ["scale"]
    ratios = []
    for k in range(1, 11):
        v = V[:, -k]
        ratio = float(v @ cov_mc @ v / w[-k])
        ratios.append(ratio)
        lead = ", ".join(f"{names[i]} {v[i]:+.2f}" for i in np.argsort(-np.abs(v))[:2])
        print(f"direction {k:2d}: std {np.sqrt(w[-k]):.4f}  MC/propagated variance "
              f"{ratio:.3f}  ({lead})")
    std_ratio = np.sqrt(np.diag(cov_mc)[7:53] / np.diag(fit0.cov_clicks)[7:53])
    print(f"joint std ratio: median {np.median(std_ratio):.3f}, range "
          f"{std_ratio.min():.3f}..{std_ratio.max():.3f}")
    if args.json:
        print(json.dumps({"refits": args.refits, "pose_prior": args.pose_prior,
                          "variance_ratios_top10": ratios,
                          "max_abs_deviation_top5": max(abs(r - 1) for r in ratios[:5]),
                          "joint_std_ratio_median": float(np.median(std_ratio))}))


if __name__ == "__main__":
    main()
