"""Throughput of ``batbench batch``: serial against a 2-worker LocalCluster, in the same run.

Eight simulated flights (marker mode, personalised, smoothed: ``batbench track``'s defaults for a
sequence with observations) are tracked three times: serially in this process
(``track_many(workers=0)``), on a warm 2-worker ``LocalCluster`` (one thread per worker
process), and on the same cluster with one worker SIGKILLed while it tracks a flight (the nanny
restarts it, the scheduler re-runs the task).

Both sides are warm before their clock starts: this process and each worker first track a
short flight (:func:`warm_up`). A process's first flight pays its imports (xarray's backends,
netCDF4, SciPy's optimisers, Dask) and numbagg's JIT compilation, about 5-8 s here; a study of
dozens of flights pays that once per process, so the throughput a lab sees is the warm one.
Without this the comparison was unfair to the workers: this process had already imported most
of it by simulating the flights, the workers had not (their first flights took 3.6-6 s longer
than the same flights serially, the later ones 0-2.5 s). The worker restarted after the kill
starts cold, as it would in a study. Reported: the wall times and the ratios serial /
parallel, the warm-up times, the peak resident memory of each worker (sampled every 0.5 s),
whether every result file equals the serial one (values, coordinates, attributes except
``created``), and the load average before and after (the machine is shared: ratios measured
under load are lower).

Done criterion of issue 14: ratio >= 1.7 on this 2-core machine; results equal the serial ones.

Usage: ``python benchmarks/batch_throughput.py [--flights 8] [--frames 60] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import xarray as xr

from batbench.batch import local_cluster, track_many
from batbench.sim import SimulationConfig, simulate


def equal_results(a_dir: Path, b_dir: Path, names) -> bool:
    for name in names:
        with xr.open_dataset(a_dir / f"{name}.nc") as a, xr.open_dataset(b_dir / f"{name}.nc") \
                as b:
            if not a.assign_attrs(created="").identical(b.assign_attrs(created="")):
                return False
    return True


def cpu_seconds(process=None) -> float:
    """User + system CPU seconds of a process (all its threads; this one by default)."""
    import psutil

    t = (process or psutil.Process()).cpu_times()
    return t.user + t.system


def workers_cpu_seconds(client) -> dict:
    """``{worker address: CPU seconds}`` of each worker process (its threads included)."""
    return client.run(cpu_seconds)


class MemorySampler(threading.Thread):
    """Peak RSS (bytes) of each worker process, sampled with ``client.run`` every 0.5 s."""

    def __init__(self, client):
        super().__init__(daemon=True)
        self.client, self.peak, self.stop = client, {}, threading.Event()

    def run(self):
        import psutil

        while not self.stop.is_set():
            try:
                for w, rss in self.client.run(lambda: psutil.Process().memory_info().rss).items():
                    self.peak[w] = max(self.peak.get(w, 0), rss)
            except Exception:  # noqa: BLE001 - a worker restarting after the kill
                pass
            self.stop.wait(0.5)


def kill_one_mid_flight(client, killed: dict, after: float = 2.0):
    """SIGKILL the first worker seen tracking a flight, ``after`` s into it."""
    pids = client.run(os.getpid)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and not killed:
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            time.sleep(after)
            if client.processing().get(busy[0]):
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed[busy[0]] = time.monotonic()
        time.sleep(0.1)


#: ``batbench track``'s defaults for a sequence with observations, for every flight tracked
OPTIONS = {"mode": "markers", "smooth": True}


def warm_up(sequence, out_dir) -> float:
    """Track ``sequence`` once in this process (imports, JIT) and return the seconds it took."""
    t = time.perf_counter()
    result = track_many([{"name": "warm_up", "sequence": str(sequence)}], out_dir, workers=0,
                        defaults=OPTIONS, progress=False)
    assert not result.failed, result.table()
    return time.perf_counter() - t


def main(argv=None):
    from distributed import Client

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=8)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--no-kill", action="store_true",
                        help="leave out the run with a worker killed")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    report = {"flights": args.flights, "frames": args.frames, "load_before": os.getloadavg(),
              "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS", "")}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        names = [f"f{k}" for k in range(args.flights)]
        for k, name in enumerate(names):
            simulate(tmp / "seq" / name, SimulationConfig(n_frames=args.frames, seed=500 + k,
                                                          size=(args.size, args.size)),
                     progress=False)
        simulate(tmp / "warm_up", SimulationConfig(n_frames=10, seed=499,
                                                    size=(args.size, args.size)), progress=False)
        flights = [{"name": n, "sequence": str(tmp / "seq" / n)} for n in names]
        report["warm_up_s_serial"] = warm_up(tmp / "warm_up", tmp / "warm_serial")
        t, c = time.perf_counter(), cpu_seconds()
        serial = track_many(flights, tmp / "serial", workers=0, defaults=OPTIONS,
                            progress=False)
        report["serial_s"] = time.perf_counter() - t
        report["serial_cpu_s"] = cpu_seconds() - c
        assert not serial.failed, serial.table()
        t = time.perf_counter()
        with local_cluster(2) as cluster, Client(cluster) as client:
            report["cluster_start_s"] = time.perf_counter() - t
            # each worker its own output folder: client.run runs on all of them at once
            report["warm_up_s_per_worker"] = sorted(client.run(
                lambda dask_worker: warm_up(tmp / "warm_up", tmp / "warm" / str(dask_worker.name))
            ).values())
            sampler = MemorySampler(client)
            sampler.start()
            t, c = time.perf_counter(), workers_cpu_seconds(client)
            par = track_many(flights, tmp / "parallel", client=client, defaults=OPTIONS,
                             progress=False)
            report["parallel_s"] = time.perf_counter() - t
            after = workers_cpu_seconds(client)
            report["parallel_cpu_s_per_worker"] = sorted(after[w] - c[w] for w in after)
            if not args.no_kill:
                killed: dict = {}
                killer = threading.Thread(target=kill_one_mid_flight, args=(client, killed),
                                          daemon=True)
                killer.start()
                t = time.perf_counter()
                kil = track_many(flights, tmp / "killed", client=client, defaults=OPTIONS,
                                 progress=False)
                report["killed_s"] = time.perf_counter() - t
                killer.join(5)
            sampler.stop.set()
            sampler.join(5)
        parallel_cpu = sum(report["parallel_cpu_s_per_worker"])
        report.update(
            ratio=report["serial_s"] / report["parallel_s"],
            parallel_efficiency=report["serial_s"] / report["parallel_s"] / 2,
            serial_cores_used=report["serial_cpu_s"] / report["serial_s"],
            cpu_s_per_flight_serial=report["serial_cpu_s"] / args.flights,
            cpu_s_per_flight_parallel=parallel_cpu / args.flights,
            parallel_cores_used=parallel_cpu / report["parallel_s"],
            peak_rss_mb_per_worker=sorted(v / 1e6 for v in sampler.peak.values()),
            parallel_equal_to_serial=not par.failed and equal_results(tmp / "serial",
                                                                       tmp / "parallel", names),
            seconds_per_flight_serial=[r.seconds for r in serial.flights],
            seconds_per_flight_parallel=[r.seconds for r in par.flights],
            load_after=os.getloadavg())
        if not args.no_kill:
            report.update(
                ratio_with_a_worker_killed=report["serial_s"] / report["killed_s"],
                worker_killed=bool(killed),
                killed_equal_to_serial=not kil.failed and equal_results(tmp / "serial",
                                                                         tmp / "killed", names))
    killed_text = ("" if args.no_kill else
                   f", with a worker killed {report['killed_s']:.1f} s (ratio "
                   f"{report['ratio_with_a_worker_killed']:.2f}, results equal serial: "
                   f"{report['killed_equal_to_serial']})")
    print(f"{args.flights} flights x {args.frames} frames: serial {report['serial_s']:.1f} s, "
          f"2 workers {report['parallel_s']:.1f} s (ratio {report['ratio']:.2f}, efficiency "
          f"{report['parallel_efficiency']:.0%}; results equal serial: "
          f"{report['parallel_equal_to_serial']}){killed_text}\n"
          f"CPU s per flight: serial {report['cpu_s_per_flight_serial']:.1f}, 2 workers "
          f"{report['cpu_s_per_flight_parallel']:.1f}; cores used: serial "
          f"{report['serial_cores_used']:.2f}, 2 workers {report['parallel_cores_used']:.2f}; "
          f"cluster start {report['cluster_start_s']:.1f} s; warm-up (10 frames) serial "
          f"{report['warm_up_s_serial']:.1f} s, workers "
          f"{', '.join(f'{s:.1f}' for s in report['warm_up_s_per_worker'])} s; peak worker RSS "
          f"{', '.join(f'{m:.0f}' for m in report['peak_rss_mb_per_worker'])} MB; load "
          f"{report['load_before'][0]:.1f} -> {report['load_after'][0]:.1f} (OPENBLAS_NUM_THREADS"
          f"={report['openblas_num_threads'] or 'unset'})")
    if args.json:
        print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
