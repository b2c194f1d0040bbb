"""Speed of one square-root UKF predict + update at the bat's size, against filterpy's UKF.

The synthetic problem has the bat tracker's shape: a state of ``n_x = 2 * (3 + n_joints)``
(positions and rates; 106 by default), ``n_markers`` 3D points that depend nonlinearly on the
state (a translation plus sinusoids of linear mixes of the joint coordinates), seen by
``n_cameras`` pinhole cameras on a circle (``n_z = 2 * n_cameras * n_markers``; 256 by
default). Both filters run the same model functions on the same measurements from the same
prior, with the same sigma points (``MerweScaledSigmaPoints(alpha=1, beta=2, kappa=0)``).

The measurement reads the positions ``q`` only, not the rates, as in every tracker with a
constant-velocity model (the bat tracker's included). Ours is told so (``n_measured_states``):
it then evaluates the measurement on ``2 n_q + 1`` of the 213 sigma points and its update works
in that smaller space, with the same result. That is the headline (``median_ms``,
``speedup_vs_filterpy``); the same filter without the declaration is timed too
(``dense_median_ms``, ``dense_speedup_vs_filterpy``). All three alternate step by step.

Usage::

    python benchmarks/filter_speed.py                 # bat size, human-readable
    python benchmarks/filter_speed.py --json          # last line: one JSON object

The JSON object has ``median_ms`` (ours, per predict + update step), ``filterpy_median_ms``,
``speedup_vs_filterpy`` and ``max_rel_diff_vs_filterpy`` (max over steps of
``max|ours - filterpy| / max|filterpy|`` for means and covariances after each update), and
the ``dense_*`` figures of ours without ``n_measured_states``.

``--blas-threads`` (default 1) sets the BLAS thread count for both filters before NumPy is
imported: at these sizes threads cost more than they give, the more so on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-joints", type=int, default=50, help="joint coordinates (default 50)")
    parser.add_argument("--n-markers", type=int, default=32, help="3D points (default 32)")
    parser.add_argument("--n-cameras", type=int, default=4, help="pinhole cameras (default 4)")
    parser.add_argument("--repeats", type=int, default=20, help="timed steps (default 20)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed first steps (default 2)")
    parser.add_argument("--blas-threads", type=int, default=1,
                        help="BLAS threads, set before NumPy loads (default 1; 0 = leave as is)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    return parser.parse_args(argv)


ARGS = parse_arguments()
if ARGS.blas_threads > 0:
    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = str(ARGS.blas_threads)

import numpy as np  # noqa: E402  (after the thread count is set)
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from batbench.filtering import Gaussian, ScaledUnscentedTransform, predict, update  # noqa: E402

DT = 1.0 / 250.0  # s, a high-speed camera frame


class SyntheticBat:
    """Batched model functions of the synthetic problem (work on ``(..., n_x)``)."""

    def __init__(self, n_joints: int, n_markers: int, n_cameras: int, rng) -> None:
        self.n_q = 3 + n_joints
        self.n_x = 2 * self.n_q
        self.n_markers = n_markers
        self.n_z = 2 * n_cameras * n_markers
        # marker offsets (x rows, then y, then z; markers within) mix the joints' sines, in m
        self.mixing = 0.1 * rng.standard_normal((3 * n_markers, n_joints)) / np.sqrt(n_joints)
        self.joint_phase = rng.uniform(0, 2 * np.pi, n_joints)
        # cameras on a circle of radius 3 m, 1 m up, looking at the origin
        azimuths = np.linspace(0, 2 * np.pi, n_cameras, endpoint=False)
        rotations, translations = [], []
        for azimuth in azimuths:
            centre = np.array([3 * np.cos(azimuth), 3 * np.sin(azimuth), 1.0])
            forward = -centre / np.linalg.norm(centre)
            right = np.cross(forward, [0.0, 0.0, 1.0])
            right /= np.linalg.norm(right)
            down = np.cross(forward, right)
            rotation = np.stack([right, down, forward])  # world -> camera
            rotations.append(rotation)
            translations.append(-rotation @ centre)
        self.n_cameras = n_cameras
        self.stacked_rotations = np.concatenate(rotations)  # (3 n_cameras, 3), world -> cameras
        self.translations = np.concatenate(translations)[:, None]  # (3 n_cameras, 1)
        self.focal, self.centre = 1000.0, np.array([640.0, 512.0])  # px

    def transition(self, x):
        """Positions advance by the rates; rates feel a weak nonlinear restoring force."""
        q, rate = x[..., : self.n_q], x[..., self.n_q :]
        moved = np.empty_like(x)
        np.multiply(rate, DT, out=moved[..., : self.n_q])
        moved[..., : self.n_q] += q
        np.sin(q, out=moved[..., self.n_q :])
        moved[..., self.n_q :] *= -2.0 * DT
        moved[..., self.n_q :] += rate
        return moved

    def markers(self, x):
        """3D points ``(3, n_markers, n_batch)`` in metres for states ``(..., n_x)``."""
        q = x.reshape(-1, self.n_x)[:, : self.n_q]  # (n_batch, n_q)
        angles = q[:, 3:] + self.joint_phase
        np.sin(angles, out=angles)  # (n_batch, n_joints)
        points = (self.mixing @ angles.T).reshape(3, self.n_markers, -1)
        points += q[:, :3].T[:, None, :]
        return points

    def measure(self, x):
        """Pinhole projections ``(..., n_z)`` in pixels, ordered camera, marker, (u, v)."""
        points = self.markers(x)  # (3, n_markers, n_batch)
        n_batch = points.shape[2]
        camera = self.stacked_rotations @ points.reshape(3, -1)
        camera += self.translations
        camera = camera.reshape(self.n_cameras, 3, self.n_markers, n_batch)
        scale = np.divide(self.focal, camera[:, 2])  # (n_cameras, n_markers, n_batch)
        pixels = np.empty((n_batch, self.n_cameras, self.n_markers, 2))
        for axis in (0, 1):  # u, v
            projected = camera[:, axis]
            projected *= scale
            projected += self.centre[axis]
            np.copyto(pixels[..., axis], projected.transpose(2, 0, 1))
        return pixels.reshape(*x.shape[:-1], self.n_z)


    # filterpy calls its functions once per sigma point: give it the same model written for
    # one state (checked against the batched functions in main) so it is not slowed down by
    # batch bookkeeping.
    def transition_point(self, x):
        """:meth:`transition` for one state ``(n_x,)``."""
        q, rate = x[: self.n_q], x[self.n_q :]
        return np.concatenate([q + DT * rate, rate - DT * 2.0 * np.sin(q)])

    def measure_point(self, x):
        """:meth:`measure` for one state ``(n_x,)``."""
        q = x[: self.n_q]
        offsets = self.mixing @ np.sin(q[3:] + self.joint_phase)
        points = offsets.reshape(3, self.n_markers).T + q[:3]  # (n_markers, 3)
        camera = (points @ self.stacked_rotations.T + self.translations[:, 0]).reshape(
            self.n_markers, self.n_cameras, 3)
        pixels = self.focal * camera[..., :2] / camera[..., 2:] + self.centre
        return pixels.transpose(1, 0, 2).reshape(self.n_z)


def main() -> int:
    rng = np.random.default_rng(ARGS.seed)
    model = SyntheticBat(ARGS.n_joints, ARGS.n_markers, ARGS.n_cameras, rng)
    n_x, n_z = model.n_x, model.n_z
    process_std = np.concatenate([np.full(model.n_q, 1e-4), np.full(model.n_q, 0.05)])
    pixel_std = np.full(n_z, 1.0)
    n_step = ARGS.warmup + ARGS.repeats
    truth = np.concatenate([0.05 * rng.standard_normal(model.n_q), 0.5 * rng.standard_normal(
        model.n_q)])
    measurements = []
    for _ in range(n_step):
        truth = model.transition(truth) + process_std * rng.standard_normal(n_x)
        measurements.append(model.measure(truth) + pixel_std * rng.standard_normal(n_z))
    initial = Gaussian(np.zeros(n_x), np.diag(np.concatenate(
        [np.full(model.n_q, 0.05), np.full(model.n_q, 0.5)])))

    scheme = ScaledUnscentedTransform(alpha=1.0, beta=2.0, kappa=0.0)
    chol_process_noise = np.diag(process_std)
    probe = initial.mean + initial.chol_cov @ rng.standard_normal(n_x)
    for batched, single in ((model.measure, model.measure_point),
                            (model.transition, model.transition_point)):
        assert np.allclose(batched(probe[None])[0], single(probe), rtol=1e-13, atol=1e-9)
    points = MerweScaledSigmaPoints(n_x, alpha=1.0, beta=2.0, kappa=0.0)
    reference = UnscentedKalmanFilter(dim_x=n_x, dim_z=n_z, dt=DT, hx=model.measure_point,
                                      fx=lambda x, dt: model.transition_point(x), points=points)
    reference.x = initial.mean.copy()
    reference.P = initial.covariance
    reference.Q = np.diag(process_std**2)
    reference.R = np.diag(pixel_std**2)
    # The filters alternate step by step, so all see the same load on a shared machine.
    times = {name: ([], []) for name in ("ours", "dense", "filterpy")}  # wall, CPU
    max_rel_diff = {"ours": 0.0, "dense": 0.0}
    estimates = {"ours": initial, "dense": initial}
    measured = {"ours": model.n_q, "dense": None}  # the measurement reads q, not the rates

    def timed(name, step):
        start, start_cpu = time.perf_counter(), time.process_time()
        step()
        times[name][0].append(time.perf_counter() - start)
        times[name][1].append(time.process_time() - start_cpu)

    for z in measurements:
        for name in ("ours", "dense"):
            def ours_step(name=name, z=z):
                predicted = predict(estimates[name], model.transition, chol_process_noise,
                                    scheme=scheme)
                estimates[name] = update(predicted, z, model.measure, pixel_std, scheme=scheme,
                                         n_measured_states=measured[name]).posterior
            timed(name, ours_step)
        timed("filterpy", lambda z=z: (reference.predict(), reference.update(z)))
        for name, estimate in estimates.items():
            for a, b in ((estimate.mean, reference.x), (estimate.covariance, reference.P)):
                max_rel_diff[name] = max(max_rel_diff[name],
                                         float(np.max(np.abs(a - b)) / np.max(np.abs(b))))

    def median_ms(samples):
        return 1e3 * statistics.median(samples[ARGS.warmup :])

    ours_ms, reference_ms = median_ms(times["ours"][0]), median_ms(times["filterpy"][0])
    ours_cpu_ms, reference_cpu_ms = median_ms(times["ours"][1]), median_ms(times["filterpy"][1])
    dense_ms, dense_cpu_ms = median_ms(times["dense"][0]), median_ms(times["dense"][1])
    summary = {
        "n_x": n_x,
        "n_z": n_z,
        "n_sigma": 2 * n_x + 1,
        "repeats": ARGS.repeats,
        "blas_threads": ARGS.blas_threads,
        "median_ms": round(ours_ms, 4),
        "filterpy_median_ms": round(reference_ms, 4),
        "speedup_vs_filterpy": round(reference_ms / ours_ms, 2),
        "max_rel_diff_vs_filterpy": max_rel_diff["ours"],
        "n_measured_states": model.n_q,
        "dense_median_ms": round(dense_ms, 4),
        "dense_speedup_vs_filterpy": round(reference_ms / dense_ms, 2),
        "dense_max_rel_diff_vs_filterpy": max_rel_diff["dense"],
        # process CPU time: the same ratio without the waits of a shared machine
        "median_cpu_ms": round(ours_cpu_ms, 4),
        "filterpy_median_cpu_ms": round(reference_cpu_ms, 4),
        "speedup_cpu_vs_filterpy": round(reference_cpu_ms / ours_cpu_ms, 2),
    }
    print(f"square-root UKF predict+update, n_x={n_x}, n_z={n_z}, {2 * n_x + 1} sigma points, "
          f"{ARGS.repeats} steps, BLAS threads {ARGS.blas_threads or 'default'}")
    print(f"  filterpy           median {reference_ms:8.3f} ms/step  (CPU "
          f"{reference_cpu_ms:.3f} ms)")
    for label, wall, cpu, name in (
            ("batbench (q only) ", ours_ms, ours_cpu_ms, "ours"),
            ("batbench (dense)  ", dense_ms, dense_cpu_ms, "dense")):
        print(f"  {label} median {wall:8.3f} ms/step  (CPU {cpu:.3f} ms)   speedup "
              f"{reference_ms / wall:.1f}x (CPU {reference_cpu_ms / cpu:.1f}x), max relative "
              f"difference {max_rel_diff[name]:.1e}")
    print(f"  (q only: the measurement reads the first {model.n_q} of {n_x} state entries)")
    if ARGS.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
