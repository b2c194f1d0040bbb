"""Simulated flights whose coordination differs from the training flights' (for robustness).

``legs shifted``: the hind limbs move otherwise (every leg joint 5 degrees further on average,
1.5 times the amplitude, a quarter wingbeat later), as a bat holding its legs differently would.
``all perturbed``: every joint's mean, amplitude and phase moved at random (+-5 degrees, x0.7
to 1.3, +-45 degrees of the wingbeat), the same draw for every flight.

:func:`simulate_flights` writes the held-out flight sets of the issue-14 benchmarks
(``prior_coverage.py``, ``wingbeat_accuracy.py``): one flight per seed, the odd ones
manoeuvring.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from batbench.sim import MANOEUVRES, FlightConfig, SimulationConfig, simulate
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


def simulate_flights(root, seeds, *, frames: int, fps: float = 1000.0,
                     size: tuple[int, int] = (1024, 1024)) -> dict[int, Path]:
    """Simulate one flight per seed into ``root/s<seed>``; the k-th flight manoeuvres if k is odd.

    The odd flights cycle through :data:`batbench.sim.MANOEUVRES`, so a set of flights holds
    straight and manoeuvring ones in equal shares, with every manoeuvre kind.

    Parameters
    ----------
    root : str or Path
        Folder for the sequences.
    seeds : sequence of int
        One simulation seed per flight.
    frames : int
        Frames per flight.
    fps : float
        Frame rate, Hz (the simulator's default 1000).
    size : (width, height)
        Image size, px (the simulator's default 1024 x 1024).

    Returns
    -------
    dict of int to Path
        Sequence folder by seed.
    """
    out = {}
    for k, seed in enumerate(seeds):
        flight = FlightConfig(fps=fps, manoeuvres=(MANOEUVRES[k % 3],) if k % 2 else ())
        out[seed] = Path(root) / f"s{seed}"
        simulate(out[seed], SimulationConfig(n_frames=frames, seed=seed, flight=flight,
                                             size=tuple(size)), progress=False)
    return out
