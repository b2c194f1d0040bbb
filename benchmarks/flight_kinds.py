"""Simulated flights whose coordination differs from the training flights' (for robustness).

``legs shifted``: the hind limbs move otherwise (every leg joint 5 degrees further on average,
1.5 times the amplitude, a quarter wingbeat later), as a bat holding its legs differently would.
``all perturbed``: every joint's mean, amplitude and phase moved at random (+-5 degrees, x0.7
to 1.3, +-45 degrees of the wingbeat), the same draw for every flight.
"""

from __future__ import annotations

import numpy as np

from batbench.sim import FlightConfig
from batbench.sim.kinematics import DEFAULT_JOINT_WAVES, JointWave


def legs_shifted(name, wave, rng=None):
    if not name.startswith(("hip_", "knee_")):
        return wave
    return JointWave(wave.mean + 5.0, tuple(1.5 * a for a in wave.amplitude),
                     tuple(p + 0.5 * np.pi for p in wave.peak))


def all_perturbed(name, wave, rng):
    return JointWave(wave.mean + rng.uniform(-5, 5),
                     tuple(a * rng.uniform(0.7, 1.3) for a in wave.amplitude),
                     tuple(p + rng.uniform(-0.25, 0.25) * np.pi for p in wave.peak))


KINDS = {"as trained": None, "legs shifted": legs_shifted, "all perturbed": all_perturbed}


def flight_of_kind(kind: str) -> FlightConfig:
    """The flight configuration of one kind (its joint waves; the seed varies the rest)."""
    change = KINDS[kind]
    if change is None:
        return FlightConfig()
    rng = np.random.default_rng(2024)
    return FlightConfig(joint_waves=tuple((n, change(n, w, rng)) for n, w in DEFAULT_JOINT_WAVES))
