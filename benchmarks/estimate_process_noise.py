"""Estimate the tracker's default process noise from simulated flights (paper §3.3.1, eq. 7).

The paper estimated its acceleration covariance from 135 tracked flights; we have no tracked bat
flights, so we use simulated ones of seeds that no test or benchmark tracks (100-119; half with
manoeuvres). Each pose entry gets the density that its second differences imply under the
white-noise-acceleration model (:func:`batbench.tracker.estimate_process_noise`), the larger of
its left and right values, times a margin, and a floor for entries the simulation does not move (a
real bat rolls and yaws): 0.5 m s^-1.5, 2 s^-1.5 for the quaternion, 5 rad s^-1.5 for joints.
The result is written to ``batbench/tracker/process_noise_bat52.toml``.

The margin was chosen on training flights (seeds 100-102, 150 frames, marker mode) by the
calibration of the reported uncertainty, the fraction of (frame, joint) whose truth lies within
+-2 sigma (95% is ideal): margin 1.5 gave 92.3% (RMS 0.81 deg filtered, 0.46 smoothed), 3 gave
96.6% (0.75, 0.36), 6 gave 97.3% (0.79, 0.38). The predictive log-likelihood per frame prefers
1.5 slightly (-174.3 against -176.6 and -183.9): it is dominated by the well observed wing
markers, while a smaller margin leaves the weakly observed legs overconfident.

Usage: ``python benchmarks/estimate_process_noise.py [--write]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import tomli_w

from batbench.model import load
from batbench.sim import MANOEUVRES, FlightConfig, wingbeat
from batbench.tracker import estimate_process_noise
from batbench.tracker.config import dof_group

MARGIN = 3.0
FLOORS = {"body_position": 0.5, "body_orientation": 2.0}
JOINT_FLOOR = 5.0
OUT = Path(__file__).resolve().parents[1] / "batbench" / "tracker" / "process_noise_bat52.toml"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"write {OUT.name}")
    args = parser.parse_args(argv)
    model = load("bat52")
    flights = []
    for k, seed in enumerate(range(100, 120)):
        config = FlightConfig(manoeuvres=(MANOEUVRES[k % 3],)) if k % 2 else FlightConfig()
        flights.append(wingbeat(model, 400, config=config, rng=seed).q)
    per_dof = estimate_process_noise(flights, 1000.0, model.dof_names, groups=False)
    values: dict[str, float] = {}
    for name, value in per_dof.items():
        key = name.split("_", 1)[1] if name.startswith(("left_", "right_")) else name
        floor = FLOORS.get(dof_group(name), JOINT_FLOOR)
        values[key] = max(values.get(key, 0.0), round(max(MARGIN * value, floor), 2))
    text = ("# Default process noise of bat52 (rad s^-1.5; m s^-1.5 for body_x/y/z; s^-1.5 for "
            "the quaternion).\n# Written by benchmarks/estimate_process_noise.py --write; "
            "see its docstring.\n" + tomli_w.dumps({"per_dof": values}))
    print(text)
    if args.write:
        OUT.write_text(text)
        print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
