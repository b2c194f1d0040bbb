"""Many flights at once: ``batbench batch`` and :func:`track_many` on ``dask.distributed``.

A study is dozens of flights. This module tracks each flight of a *manifest* (or of a glob of
sequence folders) as one task on a Dask cluster and writes ``DIR/<name>.nc``, byte for byte the
track that ``batbench track`` writes for the same inputs: each task runs the ``track`` command
itself (the ``track`` entry of :data:`batbench.cli.COMMANDS`), so every option of the command is
an option of the manifest and the two can never drift apart.

Manifest (TOML; paths are relative to the manifest's folder)::

    [defaults]                 # optional: applied to every flight, a flight's own keys win
    mode = "markers"
    smooth = true

    [[flight]]
    name = "bat1_f01"
    sequence = "bat1/f01"      # a sequence folder ...

    [[flight]]
    name = "bat2_f07"          # ... or the inputs of `batbench track --points` (or --dlc)
    points = "bat2/f07xypts.csv"
    calibration = "bat2/dltCoefs.csv"
    marker_map = "bat2/map.toml"
    fps = 500

A key is the long option of ``batbench track`` with ``_`` for ``-`` (``marker_map`` is
``--marker-map``); ``true``/``false`` switch a flag. ``out``, ``quiet`` and ``xyzpts`` are
decided by the batch and may not be given.

Decisions (a biologist's batch run should survive a long night):

* **Atomic results.** A task writes ``DIR/.<name>.<random>.partial.nc`` and renames it onto
  ``DIR/<name>.nc`` only when the track is complete (``os.replace`` is atomic), then writes the
  record ``DIR/<name>.done.json`` (the track command's arguments, the file's SHA-256 and the
  summary row). A reader never sees half a file.
* **Resume.** A flight is skipped when its ``.nc`` exists *and* its record names the same
  arguments *and* the file's SHA-256 matches the record; anything else (a file copied in by
  hand, truncated, or tracked with other options) is tracked again.
* **A worker that dies** (killed, out of memory) loses only its partial file: the scheduler
  re-runs the task on another worker (Dask's ``allowed-failures``, 3 by default), which writes the
  same result under the same name, so nothing is lost or duplicated. Stale partial files are
  removed at the end of the run.
* **A flight that fails** (a missing folder, a bad file, a numerical failure) does not stop the
  others: it is a ``failed`` row of the summary with its error, and ``batbench batch`` exits 1.
  Missing inputs are found before any work is submitted.
* **The cluster.** By default a :class:`~dask.distributed.LocalCluster` of ``workers`` processes
  with one thread each (the tracker is single-threaded numpy; processes sidestep the GIL and
  keep each flight's BLAS to one thread), without the ``MALLOC_TRIM_THRESHOLD_`` Dask sets in
  its workers (:func:`local_cluster`). ``scheduler="tcp://host:8786"`` uses a running
  cluster; an address that does not answer within ``connect_timeout`` seconds raises
  :class:`~batbench.errors.SchedulerUnavailableError` before anything is submitted.
  ``workers=0`` tracks the flights one after another in this process (no Dask).

Dask's local processes are started with ``spawn``: a script that calls :func:`track_many` needs
the ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import contextlib
import glob as globmod
import hashlib
import io
import json
import os
import shlex
import time
import tomllib
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from batbench.errors import InputError, ManifestError, SchedulerUnavailableError

__all__ = ["FlightSpec", "FlightResult", "BatchResult", "read_manifest", "flights_from_glob",
           "track_many", "track_flight", "local_cluster"]

# keys whose values are paths, resolved against the manifest's folder
PATH_KEYS = frozenset({"sequence", "points", "calibration", "profile", "marker_map", "animal",
                       "dlc", "prior"})
_FORBIDDEN = {"out": "the batch writes DIR/<name>.nc", "quiet": "the batch is always quiet",
              "xyzpts": "export the 3D points afterwards from DIR/<name>.nc"}


@dataclass(frozen=True)
class FlightSpec:
    """One flight of a batch: its name and the arguments of ``batbench track`` (without --out).

    Attributes
    ----------
    name : str
        Result file stem (``DIR/<name>.nc``); unique within the batch.
    argv : tuple of str
        Arguments of ``batbench track`` with absolute paths.
    inputs : tuple of (str, str)
        ``(key, absolute path)`` of every path the flight reads, checked before the run.
    """

    name: str
    argv: tuple[str, ...]
    inputs: tuple[tuple[str, str], ...] = ()

    def missing(self) -> str | None:
        """A sentence naming the first input that does not exist, or None."""
        for key, path in self.inputs:
            if not Path(path).exists():
                kind = "folder" if key == "sequence" else "file"
                return f"flight {self.name!r}: {key} {kind} {path} does not exist"
        return None


@dataclass
class FlightResult:
    """One row of the batch summary.

    Attributes
    ----------
    name : str
    status : {"done", "skipped", "failed"}
        ``skipped``: a complete result of the same arguments was already there (resume).
    path : str
        The result file (absent for a failed flight).
    frames : int
        Frames tracked.
    nis_per_measurement : float
        Mean over frames of the NIS divided by the number of measurements (1 = consistent).
    outliers : int
        Measurements rejected by the outlier gate (``n_rejected`` summed).
    diverged : int
        Frames flagged as diverged.
    seconds : float
        Wall time of the flight's task (of the original run for a skipped flight).
    error : str
        What went wrong (failed flights).
    log : str
        What ``batbench track`` printed.
    """

    name: str
    status: str
    path: str = ""
    frames: int = 0
    nis_per_measurement: float = float("nan")
    outliers: int = 0
    diverged: int = 0
    seconds: float = 0.0
    error: str = ""
    log: str = ""


@dataclass
class BatchResult:
    """What :func:`track_many` did: one :class:`FlightResult` per flight, in manifest order."""

    flights: list[FlightResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def failed(self) -> list[FlightResult]:
        return [f for f in self.flights if f.status == "failed"]

    def __getitem__(self, name: str) -> FlightResult:
        for f in self.flights:
            if f.name == name:
                return f
        raise KeyError(name)

    def table(self) -> str:
        """The summary as a fixed-width text table (one line per flight, then errors)."""
        width = max([6, *(len(f.name) for f in self.flights)])
        head = (f"{'flight':<{width}}  {'status':<7}  {'frames':>6}  {'NIS/meas':>8}  "
                f"{'outliers':>8}  {'diverged':>8}  {'seconds':>8}")
        lines = [head, "-" * len(head)]
        for f in self.flights:
            if f.status == "failed":
                lines.append(f"{f.name:<{width}}  {'FAILED':<7}")
                continue
            lines.append(f"{f.name:<{width}}  {f.status:<7}  {f.frames:>6d}  "
                         f"{f.nis_per_measurement:>8.2f}  {f.outliers:>8d}  {f.diverged:>8d}  "
                         f"{f.seconds:>8.1f}")
        n_ok = sum(f.status != "failed" for f in self.flights)
        lines.append(f"{n_ok} of {len(self.flights)} flights tracked in {self.seconds:.1f} s")
        lines += [f"  {f.name}: {f.error}" for f in self.failed]
        return "\n".join(lines)


# ------------------------------------------------------------------------------ the manifest
def _track_command():
    from batbench.cli import COMMANDS

    return next(c for c in COMMANDS if c.name == "track")


def _track_parser():
    import argparse

    cmd = _track_command()
    parser = argparse.ArgumentParser(prog="batbench track", add_help=False)
    cmd.add_arguments(parser)
    return parser


def _options():
    """``{dest: action}`` of the track command (positional ``sequence`` included)."""
    return {a.dest: a for a in _track_parser()._actions}


def _argv_of(name: str, table: Mapping, base: Path, options) -> FlightSpec:
    argv: list[str] = []
    inputs = []
    positional = None
    for key, value in table.items():
        if key == "name":
            continue
        if key in _FORBIDDEN:
            raise ManifestError(f"flight {name!r}: key {key!r} is not allowed in a batch "
                                f"({_FORBIDDEN[key]})")
        if key not in options:
            known = sorted(k for k in options if k not in _FORBIDDEN and k != "help")
            raise ManifestError(f"flight {name!r}: unknown key {key!r}; keys are the options of "
                                f"`batbench track`: {', '.join(known)}")
        action = options[key]
        if key in PATH_KEYS and isinstance(value, str | list):
            paths = [str((base / v).resolve()) for v in
                     (value if isinstance(value, list) else [value])]
            inputs += [(key, v) for v in paths]
            value = paths if isinstance(value, list) else paths[0]
        if key == "sequence":
            positional = value
            continue
        flag = action.option_strings[-1]
        if action.nargs == 0:
            if not isinstance(value, bool):
                raise ManifestError(f"flight {name!r}: {key} is a switch; give true or false, "
                                    f"not {value!r}")
            if value:
                argv.append(flag)
        elif isinstance(value, list):
            argv += [flag, *map(str, value)]
        elif isinstance(value, bool | dict):
            raise ManifestError(f"flight {name!r}: {key} takes a value, not {value!r}")
        else:
            argv += [flag, str(value)]
    if positional is not None:
        argv.insert(0, positional)
    # parse now, so a bad value (an unknown mode, a non-number fps) fails before any work
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            _track_parser().parse_args([*argv, "--out", "x.nc"])
    except SystemExit:
        msg = err.getvalue().strip().splitlines()[-1] if err.getvalue().strip() else ""
        raise ManifestError(f"flight {name!r}: {msg.replace('batbench track: ', '')}") from None
    return FlightSpec(name=name, argv=tuple(argv), inputs=tuple(inputs))


def _check_name(name, where):
    if not isinstance(name, str) or not name or name != Path(name).name or name.startswith("."):
        raise ManifestError(f"{where}: every flight needs a 'name' that is a plain file name "
                            f"(no folder, not starting with '.'); got {name!r}")


def flights_from_tables(tables: Iterable[Mapping], *, base=".", defaults: Mapping | None = None,
                        where: str = "flights") -> list[FlightSpec]:
    """:class:`FlightSpec` of manifest-style tables (``{"name": ..., "sequence": ...}``).

    Parameters
    ----------
    tables : iterable of mapping
        One per flight, keys as in a manifest's ``[[flight]]`` tables.
    base : path
        Folder that relative paths are relative to.
    defaults : mapping, optional
        Keys applied to every flight (a flight's own keys win).
    where : str
        Name used in error messages (the manifest path).

    Raises
    ------
    ManifestError
        A table without a proper name, two flights of one name, a flight with neither
        ``sequence`` nor ``points``, an unknown key or a bad value.
    """
    base = Path(base)
    options = _options()
    specs, seen = [], set()
    for k, table in enumerate(tables):
        table = {**(defaults or {}), **dict(table)}
        name = table.get("name")
        _check_name(name, f"{where}: flight {k + 1}")
        if name in seen:
            raise ManifestError(f"{where}: two flights are named {name!r}; names must be unique "
                                "(they name the result files)")
        seen.add(name)
        if sum(k in table for k in ("sequence", "points", "dlc")) != 1:
            raise ManifestError(f"{where}: flight {name!r} needs one of 'sequence' (a folder), "
                                "'points' (DLTdv, with 'calibration') or 'dlc' (per-camera "
                                "predictions, with 'calibration')")
        specs.append(_argv_of(name, table, base, options))
    if not specs:
        raise ManifestError(f"{where}: no flights (add [[flight]] tables)")
    return specs


def read_manifest(path) -> list[FlightSpec]:
    """The flights of a manifest TOML file (see the module docstring).

    Raises
    ------
    ManifestError
        If the file is missing or not TOML, or a flight is malformed (see
        :func:`flights_from_tables`). Missing input folders are *not* an error here: they are
        reported per flight by :func:`track_many`, so the other flights still run.
    """
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"{path}: no such manifest file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: not a TOML manifest ({exc})") from None
    unknown = sorted(set(data) - {"flight", "defaults"})
    if unknown:
        raise ManifestError(f"{path}: unknown table(s) {', '.join(unknown)}; a manifest has "
                            "[defaults] and [[flight]] tables")
    flights = data.get("flight", [])
    if not isinstance(flights, list):
        raise ManifestError(f"{path}: 'flight' must be an array of tables ([[flight]])")
    return flights_from_tables(flights, base=path.parent, defaults=data.get("defaults"),
                               where=str(path))


def flights_from_glob(pattern: str, **options) -> list[FlightSpec]:
    """One flight per sequence folder matching ``pattern``, named after the folder.

    ``options`` are manifest keys applied to every flight (``mode="markers"``, ``smooth=True``).

    Raises
    ------
    ManifestError
        If nothing matches, or two matching folders share a name.
    """
    folders = sorted(p for p in map(Path, globmod.glob(pattern)) if p.is_dir())
    if not folders:
        raise ManifestError(f"{pattern}: matches no folder (give a manifest .toml or a glob of "
                            "sequence folders)")
    tables = [{"name": p.name, "sequence": str(p.resolve())} for p in folders]
    return flights_from_tables(tables, defaults=options, where=pattern)


# ------------------------------------------------------------------------------ one flight
def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _summarise(path) -> dict:
    import xarray as xr

    with xr.open_dataset(path) as ds:
        ratio = ds["nis"] / ds["n_measurements"]
        return dict(frames=int(ds["q"].notnull().all("dof").sum()),
                    nis_per_measurement=float(ratio.mean()),
                    outliers=int(ds["n_rejected"].sum()) if "n_rejected" in ds else 0,
                    diverged=int(ds["diverged"].sum()))


def _record_path(out_dir: Path, name: str) -> Path:
    return out_dir / f"{name}.done.json"


def _finished(spec: FlightSpec, out_dir: Path) -> FlightResult | None:
    """The recorded result when ``DIR/<name>.nc`` is complete and of the same arguments."""
    nc, record = out_dir / f"{spec.name}.nc", _record_path(out_dir, spec.name)
    if not (nc.is_file() and record.is_file()):
        return None
    try:
        data = json.loads(record.read_text())
    except (OSError, ValueError):
        return None
    if data.get("argv") != list(spec.argv) or data.get("sha256") != _sha256(nc):
        return None
    row = {k: v for k, v in data.get("summary", {}).items()
           if k in FlightResult.__dataclass_fields__}
    row.update(name=spec.name, status="skipped", path=str(nc))
    return FlightResult(**row)


def track_flight(spec: FlightSpec, out_dir) -> dict:
    """Track one flight with ``batbench track`` and publish its result atomically.

    Runs in a Dask worker (or in this process for ``workers=0``). Returns the
    :class:`FlightResult` fields as a dict. Raises whatever the track command raises.
    """
    out_dir = Path(out_dir)
    stem = f".{spec.name}.{uuid.uuid4().hex[:12]}.partial"
    partial = out_dir / f"{stem}.nc"
    args = _track_parser().parse_args([*spec.argv, "--out", str(partial), "--quiet"])
    log = io.StringIO()
    start = time.perf_counter()
    try:
        with contextlib.redirect_stdout(log):
            _track_command().run(args)
        seconds = time.perf_counter() - start
        summary = _summarise(partial)
        final = out_dir / f"{spec.name}.nc"
        for suffix in (".animal.toml", ".calibration.toml"):     # personalised: what it learnt
            learnt = partial.with_suffix(suffix)
            if learnt.exists():
                os.replace(learnt, out_dir / f"{spec.name}{suffix}")
        os.replace(partial, final)
    finally:
        for leftover in out_dir.glob(f"{stem}*"):
            leftover.unlink(missing_ok=True)
    text = log.getvalue().replace(str(partial), str(final))
    row = dict(name=spec.name, status="done", path=str(final), seconds=seconds, log=text,
               **summary)
    record = {"argv": list(spec.argv), "sha256": _sha256(final), "summary": row}
    tmp = out_dir / f"{stem}.json"
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, _record_path(out_dir, spec.name))
    return row


# ------------------------------------------------------------------------------ many flights
def _client(scheduler, workers, connect_timeout):
    from distributed import Client

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=connect_timeout), None
        except (OSError, TimeoutError) as exc:
            raise SchedulerUnavailableError(
                f"no Dask scheduler answered at {scheduler} within {connect_timeout:g} s "
                f"({type(exc).__name__}); start one (`dask scheduler`, then `dask worker "
                f"{scheduler}`) or leave out --scheduler for a local cluster") from None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def local_cluster(workers: int):
    """The :class:`~dask.distributed.LocalCluster` of :func:`track_many`.

    ``workers`` processes of one thread each, with glibc's own memory allocation: Dask's
    nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` in its workers (to hand freed memory back to
    the system), and setting it at all switches off glibc's adaptive mmap threshold, so each of
    the tracker's large temporary arrays is mapped and unmapped again: a 60-frame flight took
    49.0 CPU-s (10.3 s of it in the kernel, 2.1 million page faults) with it against 40.9 CPU-s
    (3.3 s, 0.47 million) without, at the same peak memory (384 and 386 MB). Without it a
    worker computes like ``batbench track`` run by hand.
    """
    import dask
    from distributed import LocalCluster

    # None removes a variable from the nanny's environment (distributed.nanny docs)
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None)


def _as_specs(flights, defaults) -> list[FlightSpec]:
    if isinstance(flights, str | os.PathLike):
        text = str(flights)
        if text.endswith(".toml") and not any(c in text for c in "*?["):
            specs = read_manifest(flights)
            if defaults:
                raise InputError("options for every flight go in the manifest's [defaults] "
                                 "table when a manifest is given")
            return specs
        return flights_from_glob(text, **(defaults or {}))
    flights = list(flights)
    if flights and all(isinstance(f, FlightSpec) for f in flights):
        return flights
    return flights_from_tables(flights, defaults=defaults)


def track_many(flights, out, *, workers: int = 2, scheduler: str | None = None,
               resume: bool = True, progress: bool = True, connect_timeout: float = 5.0,
               defaults: Mapping | None = None, client=None) -> BatchResult:
    """Track many flights on a Dask cluster; each result is ``out/<name>.nc``.

    Parameters
    ----------
    flights : path, str, or list
        A manifest ``.toml``, a glob of sequence folders (``"flights/*"``), a list of
        manifest-style dicts (paths relative to the working directory) or of
        :class:`FlightSpec`.
    out : path
        Result folder (created).
    workers : int
        Worker processes of the local cluster (one thread each); 0 tracks serially in this
        process without Dask. Ignored with ``scheduler`` or ``client``.
    scheduler : str, optional
        Address of a running scheduler (``"tcp://10.0.0.5:8786"``).
    resume : bool
        Skip flights whose complete result of the same arguments is already in ``out``.
    progress : bool
        A tqdm progress bar over finished flights.
    connect_timeout : float
        Seconds to wait for ``scheduler`` to answer.
    defaults : mapping, optional
        Manifest keys for every flight of a glob or list (``{"mode": "markers"}``).
    client : distributed.Client, optional
        Use this client (its cluster is left running).

    Returns
    -------
    BatchResult
        One row per flight in input order; failed flights carry their error.

    Raises
    ------
    ManifestError
        A malformed manifest (before anything runs). Missing inputs are failed rows instead.
    SchedulerUnavailableError
        ``scheduler`` did not answer within ``connect_timeout``.
    """
    from tqdm.auto import tqdm

    specs = _as_specs(flights, defaults)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows: dict[str, FlightResult] = {}
    todo = []
    for spec in specs:
        problem = spec.missing()
        if problem:
            rows[spec.name] = FlightResult(spec.name, "failed", error=f"ManifestError: {problem}")
            continue
        done = _finished(spec, out) if resume else None
        if done is not None:
            rows[spec.name] = done
        else:
            todo.append(spec)

    def failed(spec, exc):
        return FlightResult(spec.name, "failed", error=f"{type(exc).__name__}: {exc}")

    bar = tqdm(total=len(todo), desc="batch", unit="flight", disable=not progress)
    if todo and workers == 0 and scheduler is None and client is None:
        for spec in todo:
            try:
                rows[spec.name] = FlightResult(**track_flight(spec, out))
            except Exception as exc:  # noqa: BLE001 - one flight's failure is a summary row
                rows[spec.name] = failed(spec, exc)
            bar.update()
    elif todo:
        from distributed import as_completed

        own, cluster = (client, None) if client is not None else _client(scheduler, workers,
                                                                         connect_timeout)
        try:
            futures = {own.submit(track_flight, spec, str(out.resolve()), pure=False,
                                  key=f"track-{spec.name}-{uuid.uuid4().hex[:8]}"): spec
                       for spec in todo}
            for fut in as_completed(futures):
                spec = futures[fut]
                try:
                    rows[spec.name] = FlightResult(**fut.result())
                except Exception as exc:  # noqa: BLE001
                    rows[spec.name] = failed(spec, exc)
                bar.update()
                bar.set_postfix_str(spec.name)
        finally:
            if client is None:
                own.close()
                if cluster is not None:
                    cluster.close()
    bar.close()
    for stale in out.glob(".*.partial*"):   # left by a worker that was killed mid-flight
        stale.unlink(missing_ok=True)
    return BatchResult([rows[s.name] for s in specs], time.perf_counter() - start)


def command_line(args) -> int:
    """``batbench batch`` (called by :mod:`batbench.cli`); 0 when every flight tracked, else 1."""
    defaults = {}
    if args.mode:
        defaults["mode"] = args.mode
    if args.smooth:
        defaults["smooth"] = True
    if args.options:
        try:
            words = shlex.split(args.options)
        except ValueError as exc:
            raise InputError(f"--options: {exc}") from None
        defaults.update(_parse_options(words))
    result = track_many(args.flights, args.out, workers=args.workers, scheduler=args.scheduler,
                        resume=not args.no_resume, progress=not args.quiet,
                        defaults=defaults or None)
    print(result.table())
    with open(Path(args.out) / "summary.json", "w") as f:
        json.dump([{k: v for k, v in asdict(r).items() if k != "log"} for r in result.flights],
                  f, indent=1)
    return 1 if result.failed else 0


def _parse_options(words) -> dict:
    """Manifest keys from ``batbench track`` options (``--smooth --model bat52``)."""
    options = _options()
    by_flag = {s: a for a in options.values() for s in a.option_strings}
    out, k = {}, 0
    while k < len(words):
        action = by_flag.get(words[k])
        if action is None:
            raise InputError(f"--options: {words[k]!r} is not an option of `batbench track`")
        if action.nargs == 0:
            out[action.dest] = True
            k += 1
        else:
            n = action.nargs if isinstance(action.nargs, int) else 1
            values = words[k + 1:k + 1 + n]
            out[action.dest] = values if n > 1 else values[0]
            k += 1 + n
    return out
