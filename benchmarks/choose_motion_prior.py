"""Choose the motion prior's two free numbers on training flights (never on reported flights).

The pose prior's margin (``POSE_MARGIN`` of ``estimate_motion_prior.py``) and the shrinkage of
the within-limb acceleration correlation (``SHRINKAGE``) are chosen here, on simulated training
flights (seeds 100-102, 150 frames, marker mode, the cameras, noise and misses of
``marker_accuracy.py``) of three kinds:

* ``as trained``: flights like the ones the prior was estimated from;
* ``legs shifted`` and ``all perturbed``: coordination unlike the training flights' (see
  ``flight_kinds.py``).

The last two test what a learned coordination costs when a flight does not share it. The rule
for the shrinkage: the most coupling (smallest shrinkage) whose filtered RMS is no worse than
independent noise's on any kind and whose 2-sigma coverage stays within 93-98% on every kind
(nominal 95.4%: at most 2.5 points overconfident on flights unlike the training ones). For the
process-noise margin: the coverage, filtered and smoothed, averaged over the kinds, closest to
nominal, none below 90%. Measured with the shipped choices elsewhere (mean of seeds 100-102;
filtered RMS / worst joint in degrees, % within 2 sigma, smoothed RMS, %)::

    variant       as trained               legs shifted             all perturbed
    paper         0.77/3.22 94.9 0.39 96.5  0.88/3.63 92.9 0.52 94.8  0.85/4.64 94.7 0.43 96.8
    prior x1.5    0.70/2.48 93.5 0.41 95.9  0.81/3.49 90.6 0.53 94.0  0.78/3.31 93.2 0.45 96.1
    shrink 0.1    0.49/1.32 96.8 0.25 97.3  0.59/2.95 95.4 0.30 97.0  0.61/1.93 87.2 0.36 92.8
    shrink 0.3    0.54/1.62 96.6 0.29 97.1  0.63/2.97 95.3 0.34 96.6  0.61/2.34 94.0 0.32 96.7
    shrink 0.6    0.60/1.93 96.0 0.33 97.1  0.68/3.08 94.3 0.40 96.1  0.66/2.69 94.9 0.35 97.1
    margin 1.5    0.56/1.66 95.4 0.29 96.8  0.66/2.93 93.5 0.36 95.7  0.64/2.44 90.9 0.35 95.3
    margin 2      (= shrinkage 0.3)
    margin 3      0.54/1.71 97.3 0.30 97.6  0.61/3.02 96.5 0.33 97.2  0.58/2.18 96.1 0.31 97.7

(``python benchmarks/choose_motion_prior.py --noise-margins 1.5 2 3``, about 6 minutes.) So
shrinkage 0.3 (0.1 is overconfident on "all perturbed") and margin 2. The pose-prior margin was
chosen earlier the same way on "as trained" flights, with independent noise of margin 3: 1 gave
0.67/2.33 94.9%, 1.5 0.66/2.28 95.7%, 2 0.66/2.29 96.1%, 3 0.67/2.37 96.3%; 1.5 it is. Coupling
across all joints (wings with legs) was tried first: it tracked "legs shifted" flights worse
than no prior at all, and overconfidently (80% within 2 sigma at shrinkage 0.1), which is why
only joints of one limb are paired. A smaller margin for the wing joints alone (the smoother
covers 98.4% of the sample and of seed 12 at margin 2, a little cautious) was tried too: margin 1
for the wings left the "all perturbed" filter at 86.3%, 1.5 at 91.9%, without gaining accuracy;
the wings keep margin 2.

Usage: ``python benchmarks/choose_motion_prior.py [--shrinkage 0.1 0.3 0.6] [--margins 1.5]``
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from estimate_motion_prior import (
    POSE_MARGIN,
    SHRINKAGE,
    pose_prior_table,
    process_noise_values,
    training_flights,
)
from flight_kinds import KINDS, flight_of_kind
from marker_accuracy import errors

from batbench.io import open_sequence
from batbench.model import load
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import (
    PosePrior,
    ProcessNoise,
    Tracker,
    TrackerConfig,
    estimate_noise_correlation,
)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shrinkage", type=float, nargs="*", default=[0.1, 0.3, 0.6])
    parser.add_argument("--margins", type=float, nargs="*", default=[POSE_MARGIN])
    parser.add_argument("--noise-margins", type=float, nargs="*", default=[],
                        help="process-noise margins to try with the chosen prior and shrinkage")
    parser.add_argument("--no-baselines", action="store_true",
                        help="skip the paper's model and the prior without correlation")
    parser.add_argument("--seeds", type=int, nargs="*", default=[100, 101, 102])
    parser.add_argument("--frames", type=int, default=150)
    args = parser.parse_args(argv)
    model = load("bat52")
    flights = training_flights(model)
    independent = ProcessNoise.for_model("bat52")
    independent = replace(independent, correlation=())
    variants = {} if args.no_baselines else {
        "paper (no prior)": TrackerConfig(pose_prior=PosePrior(), process_noise=independent)}
    for m in args.margins:
        prior = PosePrior.from_dict(pose_prior_table(model, flights, m))
        if not args.no_baselines:
            variants[f"pose prior x{m:g}"] = TrackerConfig(pose_prior=prior,
                                                           process_noise=independent)
        for lam in args.shrinkage:
            noise = replace(independent, correlation=estimate_noise_correlation(
                flights, model.dof_names, shrinkage=lam))
            variants[f"x{m:g}, shrinkage {lam:g}"] = TrackerConfig(pose_prior=prior,
                                                                   process_noise=noise)
    prior = PosePrior.from_dict(pose_prior_table(model, flights, POSE_MARGIN))
    pairs = estimate_noise_correlation(flights, model.dof_names, shrinkage=SHRINKAGE)
    for m in args.noise_margins:
        noise = ProcessNoise(per_dof=tuple(process_noise_values(model, flights, m).items()),
                             correlation=pairs)
        variants[f"noise margin {m:g}"] = TrackerConfig(pose_prior=prior, process_noise=noise)
    with tempfile.TemporaryDirectory() as tmp:
        sequences = {}
        for kind in KINDS:
            sequences[kind] = []
            for seed in args.seeds:
                out = Path(tmp) / f"{kind.replace(' ', '_')}{seed}"
                simulate(out, SimulationConfig(seed=seed, n_frames=args.frames,
                                               flight=flight_of_kind(kind)), progress=False)
                sequences[kind].append(open_sequence(out))
        print(f"mean over seeds {args.seeds}: filtered RMS / worst joint (deg), within 2 sigma; "
              "smoothed RMS, within 2 sigma")
        for label, config in variants.items():
            cells = []
            for seqs in sequences.values():
                rows = []
                for seq in seqs:
                    tracker = Tracker(seq, config=replace(config, allow_unobserved=True))
                    tracker.initialize()
                    tracker.run(progress=False)
                    rows.append((errors(tracker.ds, seq.truth),
                                 errors(tracker.smooth(), seq.truth)))
                cells.append(f"{np.mean([r[0]['rms'] for r in rows]):.2f} / "
                             f"{max(r[0]['worst'] for r in rows):.2f}, "
                             f"{np.mean([r[0]['within_2sigma'] for r in rows]):.1%}; "
                             f"{np.mean([r[1]['rms'] for r in rows]):.2f}, "
                             f"{np.mean([r[1]['within_2sigma'] for r in rows]):.1%}")
            print(f"{label:>22} | " + " | ".join(f"{k}: {c}" for k, c in zip(KINDS, cells,
                                                                            strict=True)))


if __name__ == "__main__":
    main()
