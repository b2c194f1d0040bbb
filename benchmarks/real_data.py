"""Real animals through the command line: a real bat's 3D markers and a real starling's clicks.

Two parts, both tracked with ``batbench track --points ...`` in a subprocess, exactly as a user
would run it, and scored against per-frame triangulation of the same data (the peer baseline:
what DLTdv, Argus or Anipose give a lab).

**brown_bat_3d** — real 3D skin-marker trajectories of *Cynopterus brachyotis* (Brown University,
``realdata/brown_bat_3d``, the ``BatData_Riskin_*`` files: the joints; right wing, right leg and
two trunk markers). Each flight's markers are projected through a simulated rig of four
1024 x 1024 px cameras framing the whole flight (:func:`batbench.sim.corridor_rig`, no lens
distortion, since a DLT cannot hold it) with 0.7 px Gaussian noise; the data's own gaps (NaN
3D) are missing in every camera. A quarter of the remaining 2D observations are hidden (the
protocol below). The 2D points are written as a DLTdv8 ``xypts.csv`` (origin top-left, first
pixel centre 1, so the track command gets ``--origin top-left``) with the rig's 11-parameter DLT
coefficients in the same convention, and a marker map (:data:`BROWN_MAP`; the sternum and the
lumbar marker are custom markers on the body). With ``--calibration-error PX`` the coefficients
written are those of a rig ``PX`` px RMS off the one that projected
(:func:`batbench.sim.perturb_rig`), as a real wand calibration is (easyWand: 1-2 px median);
the reference stays the true 3D, so this is harsher than a lab's check against its own
triangulation, which shares its calibration's error. The reference is the lab's 3D itself. Bone
lengths in the track (``segment_length(segment)``, when the tracker writes it) are compared with
the mean distance between the data's markers at either end of a bone.

**starling** — a European starling in a wind tunnel (``realdata/leojw_starling_windtunnel``, run
r07: DLTdv7 clicks of wrist, elbow, shoulder and manus in 4 cameras, easyWand DLT and profile,
250 frames/s). A quarter of the lab's 2D observations are hidden, the rest written back in the
file's own convention (DLTdv7: origin bottom-left, 1-based), and the flight tracked with
``--model bird_wing``. The reference is the lab's own ``r07_xyzpts.csv`` (DLTdv7's
reconstruction from all the clicks); per-frame triangulation of the hidden data is DLTdv's own
least squares (:func:`batbench.cameras.dlt_triangulate`) with the lab's coefficients.

**control** — the bundled simulated sample's true markers (all 32 of ``bat52``) through the
very chain of the Brown part: a positive control of the files, conventions and scoring, and of
what the tracker gives when it can start. The animal is the tracker's own model, so it flatters
the tracker; it is not a result about real animals.

Protocol (fixed; the seed is the only choice)
---------------------------------------------
* **Hiding** (:func:`hide_runs`): independently for every (camera, marker) series, runs of
  consecutive frames are hidden, each run's length drawn uniformly from 5 to 30 frames and its
  start uniformly over the series, never overlapping or touching an earlier run, until at least
  a quarter of that series' available observations are hidden; a run longer than what the
  target still needs is shortened to that (never below 5 frames), so the overshoot is small. A
  run may cover frames that had no observation anyway.
* **Hidden points**: the (frame, marker) pairs with at least one hidden 2D observation and a
  finite reference 3D position. *Fully hidden* ones are those the hiding left with fewer than
  two views (no per-frame triangulation possible).
* **Triangulated**: the hidden points per-frame triangulation recovers (two views or more
  left); every method is scored on them too, so that batbench and triangulation are compared
  on the same points.
* **Recovered**: the method gives a finite 3D position at that frame and marker. Error is the
  Euclidean distance to the reference, in mm; medians and 95th percentiles are over the
  recovered hidden points. *Coverage* is the fraction of all reference points (hidden or not)
  recovered.
* Random streams: ``numpy.random.default_rng([seed, part, flight])`` spawns the rig's small
  variation, the pixel noise and the hiding, so each is reproducible on its own.

A tracker run that exits non-zero (or times out) gives a failure row with its last error line;
the triangulation rows are scored regardless.

Usage: ``python benchmarks/real_data.py [--flights 1 2 3 4] [--seeds 0] [--frames N] [--fast]
[--parts brown starling control] [--no-smooth] [--track-args "--allow-unobserved"] [--keep DIR]
[--calibration-error PX] [--json]``
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import batbench
from batbench.cameras import camera_to_dlt, dlt_triangulate, triangulate
from batbench.io import (
    BROWN_TO_BATBENCH_AXES,
    load_dltdv_recording,
    read_dlt_coefficients,
    read_dltdv_points,
    read_dltdv_xyz,
    read_easywand_profile,
    read_marker_table,
    write_dlt_coefficients,
    write_dltdv_points,
)
from batbench.sim import corridor_rig, perturb_rig

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"

HIDE_FRACTION = 0.25
RUN_FRAMES = (5, 30)          # shortest and longest hidden run, frames (inclusive)
NOISE_PX = 0.7                # Brown: Gaussian pixel noise of the simulated rig
IMAGE_SIZE = (1024, 1024)     # Brown: the simulated cameras' images, px
BROWN_FPS = 1000.0            # not stated in the files; ~100 frames a wingbeat at ~10 Hz (README)
STARLING_FPS = 250.0

#: Brown landmark -> batbench marker (a string) or a custom marker (a table), as a lab writes it
BROWN_MAP = {
    "shdR": "right_shoulder", "elbR": "right_elbow", "wstR": "right_wrist",
    "t3R": "right_d3_tip", "t4R": "right_d4_tip", "mcp5R": "right_d5_mcp",
    "ip5R": "right_d5_pip", "t5R": "right_d5_tip", "kneeR": "right_knee",
    "ankR": "right_ankle",
    "str": {"segment": "body", "name": "sternum"},
    "lmb": {"segment": "body", "name": "lumbar"},
}

#: bat52 bones whose two ends both carry a Brown marker: segment -> (base landmark, tip landmark)
BROWN_BONES = {
    "humerus": ("shdR", "elbR"), "radius": ("elbR", "wstR"),
    "d5_metacarpal": ("wstR", "mcp5R"), "d5_phalanx1": ("mcp5R", "ip5R"),
    "d5_phalanx2": ("ip5R", "t5R"), "tibia": ("kneeR", "ankR"),
}

#: starling landmark -> bird_wing marker. The recorded wing is the RIGHT one if the
#: calibration's z is up (easyWand's axis points): the elbow lies behind the shoulder-wrist line,
#: and (forward x shoulder-to-wrist) points down in 302 of r07's frames on average.
STARLING_MAP = {"pt1": "right_wrist", "pt2": "right_elbow", "pt3": "right_shoulder",
                "pt4": "right_manus_tip"}
STARLING_DIR = Path("leojw_starling_windtunnel") / "original"
STARLING_RUN = STARLING_DIR / "Bird3_25-06-2019"


# ------------------------------------------------------------------------------ protocol
def hide_runs(available, *, fraction=HIDE_FRACTION, run_frames=RUN_FRAMES, rng=None):
    """Hide runs of consecutive frames in every series of 2D observations.

    Parameters
    ----------
    available : (n_frame, ...) array_like of bool
        Where an observation exists; every trailing index (e.g. camera, marker) is one series.
    fraction : float, keyword-only
        Least fraction of each series' available observations to hide.
    run_frames : (int, int), keyword-only
        Shortest and longest run, frames, inclusive; lengths are uniform between them.
    rng : numpy.random.Generator or int, keyword-only

    Returns
    -------
    (n_frame, ...) ndarray of bool
        The hidden observations (a subset of ``available``).

    Notes
    -----
    Runs never overlap or touch (a one-frame gap at least), so each hidden gap is one run of
    the stated length; a run may fall partly on frames without observations. A series stops
    once at least ``fraction`` of its observations are hidden; a run longer than the remaining
    need is shortened to it (not below the shortest run). A series with no free place left
    for a run (a very short one) stops where it is.

    Examples
    --------
    >>> seen = np.ones((400, 2), bool)
    >>> hidden = hide_runs(seen, rng=0)
    >>> bool(np.all(hidden.mean(axis=0) >= 0.25))
    True
    """
    available = np.asarray(available, dtype=bool)
    gen = np.random.default_rng(rng)
    n_frame = available.shape[0]
    flat = available.reshape(n_frame, -1)
    hidden = np.zeros_like(flat)
    lo, hi = run_frames
    for k in range(flat.shape[1]):          # a loop over series (cameras x markers), not frames
        target = int(np.ceil(fraction * flat[:, k].sum()))
        taken = np.zeros(n_frame, bool)     # frames inside a run, observed or not
        attempts = 0
        while (hidden[:, k]).sum() < target and attempts < 10_000:
            attempts += 1
            # the last run is shortened (never below ``lo``) to what the target still needs,
            # so short series do not overshoot by a whole run
            needed = target - int(hidden[:, k].sum())
            length = min(int(gen.integers(lo, hi + 1)), max(lo, needed))
            if length > n_frame:
                break
            start = int(gen.integers(0, n_frame - length + 1))
            if taken[max(start - 1, 0):start + length + 1].any():
                continue                    # would overlap or touch an earlier run
            taken[start:start + length] = True
            hidden[start:start + length, k] = flat[start:start + length, k]
    return hidden.reshape(available.shape)


def hidden_points(hidden, reference_xyz):
    """(frame, marker) pairs scored: at least one view hidden and a finite reference.

    Parameters
    ----------
    hidden : (n_frame, n_camera, n_marker) array_like of bool
    reference_xyz : (n_frame, n_marker, 3) array_like
        Reference positions; NaN where there is none.

    Returns
    -------
    (n_frame, n_marker) ndarray of bool
    """
    hidden = np.asarray(hidden, dtype=bool)
    return hidden.any(axis=1) & np.all(np.isfinite(reference_xyz), axis=-1)


def score_points(estimate, reference, mask, names):
    """Recovery and error (mm) of 3D estimates at the masked (frame, marker) pairs.

    Parameters
    ----------
    estimate, reference : (n_frame, n_marker, 3) array_like
        Metres; NaN where a method has no estimate (the reference is finite wherever ``mask``).
    mask : (n_frame, n_marker) array_like of bool
        The points scored (e.g. :func:`hidden_points`).
    names : sequence of str
        Marker names, for the per-marker rows.

    Returns
    -------
    dict
        ``overall`` and ``per_marker`` (name -> row), each row with ``n`` points, ``recovered``
        (fraction with a finite estimate), ``median_mm`` and ``p95_mm`` of the error of the
        recovered ones (None when none is).

    Examples
    --------
    >>> ref = np.zeros((4, 1, 3))
    >>> est = ref + [[[0.001, 0, 0]], [[0.002, 0, 0]], [[np.nan] * 3], [[0.004, 0, 0]]]
    >>> row = score_points(est, ref, np.ones((4, 1), bool), ["m"])["overall"]
    >>> row["n"], row["recovered"], row["median_mm"]
    (4, 0.75, 2.0)
    """
    estimate = np.asarray(estimate, dtype=float)
    reference = np.asarray(reference, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    error = np.linalg.norm(estimate - reference, axis=-1) * 1000.0     # NaN where no estimate

    def row(sel, column=None):
        e = (error if column is None else error[:, column])[sel]
        ok = np.isfinite(e)
        return {"n": int(sel.sum()), "recovered": float(ok.mean()) if e.size else None,
                "median_mm": float(np.median(e[ok])) if ok.any() else None,
                "p95_mm": float(np.percentile(e[ok], 95)) if ok.any() else None}

    return {"overall": row(mask),
            "per_marker": {n: row(mask[:, k], k) for k, n in enumerate(names)}}


def coverage(estimate, reference):
    """Fraction of the finite reference points with a finite estimate ``(n_frame, n_marker, 3)``."""
    ref = np.all(np.isfinite(reference), axis=-1)
    est = np.all(np.isfinite(estimate), axis=-1)
    return float((est & ref).sum() / max(ref.sum(), 1))


def marker_distances(xyz, names, bones):
    """Mean, sd and count of the distance between each bone's end markers, metres."""
    out = {}
    for segment, (a, b) in bones.items():
        if a not in names or b not in names:
            continue
        d = np.linalg.norm(xyz[:, names.index(a)] - xyz[:, names.index(b)], axis=-1)
        d = d[np.isfinite(d)]
        if len(d):
            out[segment] = {"mean_m": float(d.mean()), "sd_m": float(d.std()), "n": len(d)}
    return out


# ------------------------------------------------------------------------------ the CLI
@dataclass(frozen=True)
class TrackRun:
    """One ``batbench track`` run: ``status`` "ok" or "failed", its command and messages."""

    status: str
    command: str
    returncode: int | None
    seconds: float
    message: str
    output: Path


def run_track(args, out, *, timeout=1800.0) -> TrackRun:
    """Run ``batbench track ARGS --out OUT`` as a user would, in a subprocess.

    ``python -m batbench.cli`` with this interpreter (the module has a ``__main__`` guard), so
    the installed package and its console entry point behave alike. A non-zero exit or a
    timeout is a failure row with the last line of the error output, never an exception.
    """
    cmd = [sys.executable, "-m", "batbench.cli", "track", *map(str, args), "--out", str(out),
           "--quiet"]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return TrackRun("failed", shlex.join(cmd), None, time.perf_counter() - start,
                        f"timed out after {timeout:.0f} s", Path(out))
    seconds = time.perf_counter() - start
    text = (proc.stderr if proc.returncode else proc.stdout).strip().splitlines()
    message = next((ln for ln in reversed(text) if ln.strip()), "")
    if proc.returncode == 0 and not Path(out).exists():
        return TrackRun("failed", shlex.join(cmd), 0, seconds, f"no {out} written", Path(out))
    return TrackRun("ok" if proc.returncode == 0 else "failed", shlex.join(cmd),
                    proc.returncode, seconds, message, Path(out))


def track_xyz(path, markers, n_frame):
    """``marker_xyz`` of a track file for the given model markers ``(n_frame, n, 3)``, m."""
    ds = batbench.open_track(path)
    xyz = np.full((n_frame, len(markers), 3), np.nan)
    have = [m for m in markers if m in ds["marker"].values]
    sub = ds["marker_xyz"].sel(marker=have).transpose("frame", "marker", "xyz_axis")
    frames = ds["frame"].values.astype(int)
    for k, m in enumerate(markers):
        if m in have:
            xyz[frames, k] = sub.sel(marker=m).values
    extras = {"frames_tracked": int(ds["q"].notnull().all("dof").sum()),
              "diverged": int(ds["diverged"].sum()) if "diverged" in ds else None}
    lengths = None
    if "segment_length" in ds:
        lengths = {str(s): float(v) for s, v in zip(ds["segment"].values,
                                                     np.atleast_1d(ds["segment_length"].values),
                                                     strict=True)}
    return xyz, extras, lengths


def _write_marker_map(path, mapping):
    lines = ["[markers]"]
    for key, value in mapping.items():
        if isinstance(value, str):
            lines.append(f'{key} = "{value}"')
        else:
            fields = ", ".join(f'{k} = "{v}"' for k, v in value.items())
            lines.append(f"{key} = {{ {fields} }}")
    Path(path).write_text("\n".join(lines) + "\n")


def _model_name(value):
    return value if isinstance(value, str) else value["name"]


def _masks(scored, views, tri):
    """The hidden points scored: all, the fully hidden (< 2 views left), and those per-frame
    triangulation recovers (the like-for-like comparison with it)."""
    return {"hidden": scored, "fully_hidden": scored & (views < 2),
            "triangulated": scored & np.all(np.isfinite(tri), axis=-1)}


def _tracker_rows(run, markers, reference, masks, n_frame, names):
    """Score a track run on each mask; a failure row when the run failed."""
    row = {"status": run.status, "command": run.command, "seconds": round(run.seconds, 1),
           "message": run.message}
    if run.status != "ok":
        return row, None
    xyz, extras, lengths = track_xyz(run.output, markers, n_frame)
    row.update(extras)
    row["coverage"] = coverage(xyz, reference)
    for key, mask in masks.items():
        row[key] = score_points(xyz, reference, mask, names)
    return row, lengths


# ------------------------------------------------------------------------------ brown bat
def brown_flight(flight, seed, *, realdata=REALDATA, frames=None, smooth=True, track_args=(),
                 workdir, timeout=1800.0, calibration_error=0.0):
    """Project one Brown flight through a simulated rig, hide, track and score it.

    Parameters
    ----------
    flight : int
        1-4: ``BatData_Riskin_Cynopterus_0{flight}.csv``.
    seed : int
    realdata : Path, keyword-only
    frames : int, optional, keyword-only
        Keep only the first ``frames`` rows (fast runs).
    smooth : bool, keyword-only
        Also run ``batbench track --smooth``.
    track_args : sequence of str, keyword-only
        Further options to ``batbench track`` (default none: the command as a user types it).
    workdir : Path, keyword-only
        Where the DLTdv files and the tracks are written.
    timeout : float, keyword-only
        Seconds per track run.
    calibration_error : float, keyword-only
        Reprojection RMS (px) by which the DLT coefficients written differ from the rig that
        projected (:func:`batbench.sim.perturb_rig`); 0, the default, writes the rig itself.

    Returns
    -------
    dict
        The flight's rows (see the module docstring).
    """
    path = Path(realdata) / "brown_bat_3d" / f"BatData_Riskin_Cynopterus_{flight:02d}.csv"
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    table = read_marker_table(path, units="cm",
                              axes=BROWN_TO_BATBENCH_AXES)
    names = [n for n in BROWN_MAP if n in table.names]
    reference = np.stack([table[n] for n in names], axis=1)
    if frames is not None:
        reference = reference[:frames]
    result = {"flight": flight, "seed": seed}
    result.update(markers_through_rig(
        reference, {n: BROWN_MAP[n] for n in names}, np.random.default_rng([seed, 0, flight]),
        bones=BROWN_BONES, smooth=smooth, track_args=track_args, workdir=workdir,
        timeout=timeout, calibration_error=calibration_error))
    return result


def markers_through_rig(reference, mapping, rng, *, bones=None, smooth=True, track_args=(),
                        workdir, timeout=1800.0, calibration_error=0.0):
    """3D markers through a simulated rig, hidden, written as DLTdv files, tracked and scored.

    Parameters
    ----------
    reference : (n_frame, n_marker, 3) array_like
        The 3D markers, metres, batbench axes; NaN where there is none (missing in every view).
    mapping : dict
        Landmark name -> model marker name or custom-marker table, one per marker, in order.
    rng : numpy.random.Generator
        Spawns the rig's variation, the pixel noise and the hiding.
    bones : dict, optional
        Segment -> (base landmark, tip landmark) whose distances the track's bone lengths are
        compared with.

    Other parameters are :func:`brown_flight`'s. Returns the rows of one flight.
    """
    names = list(mapping)
    reference = np.asarray(reference, dtype=float)
    n_frame = len(reference)
    # a fourth stream for the calibration error: the first three are those of spawn(3)
    rng_rig, rng_noise, rng_hide, rng_calibration = rng.spawn(4)
    rig = corridor_rig(reference, n_camera=4, size=IMAGE_SIZE, rng=rng_rig)
    uv = rig.project(reference)                                  # (frame, camera, marker, 2)
    calibration = perturb_rig(rig, reference, calibration_error, rng=rng_calibration)
    uv = uv + rng_noise.normal(scale=NOISE_PX, size=uv.shape)
    available = np.all(np.isfinite(uv), axis=-1)
    hidden = hide_runs(available, rng=rng_hide)
    uv_kept = np.where(hidden[..., None], np.nan, uv)

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    points, coefs, mapfile = (workdir / "xypts.csv", workdir / "dltCoefs.csv",
                              workdir / "map.toml")
    # DLTdv8's convention (origin top-left, first pixel centre 1) for points and coefficients
    # alike, hence --origin top-left below (the command's default is DLTdv 5-7's bottom-left)
    write_dltdv_points(points, names, uv_kept, origin="top-left", index_base=1)
    write_dlt_coefficients(coefs, np.stack([camera_to_dlt(c, origin="top-left", index_base=1)
                                            for c in calibration.rig.cameras]))
    _write_marker_map(mapfile, mapping)

    # the baseline reads the files back, as the CLI does, and triangulates frame by frame
    rec = load_dltdv_recording(points, coefs, origin="top-left", size=IMAGE_SIZE)
    obs = rec.observations["uv"].transpose("frame", "camera", "marker", "uv_axis").values
    tri = triangulate(rec.rig, obs)
    views = np.isfinite(obs).all(-1).sum(axis=1)
    scored = hidden_points(hidden, reference)
    masks = _masks(scored, views, tri)
    result = {
        "frames": n_frame, "markers": names,
        "calibration_error_px": calibration.rms_px,
        "observations_2d": int(available.sum()), "hidden_2d": int(hidden.sum()),
        "hidden_fraction": float(hidden.sum() / available.sum()),
        "hidden_points": int(scored.sum()), "fully_hidden_points": int(masks["fully_hidden"].sum()),
        "triangulation": {"coverage": coverage(tri, reference),
                          **{k: score_points(tri, reference, m, names) for k, m in masks.items()}},
    }
    markers = [_model_name(mapping[n]) for n in names]
    base = ["--points", points, "--calibration", coefs, "--marker-map", mapfile, "--fps",
            BROWN_FPS, "--origin", "top-left", "--size", *IMAGE_SIZE, *track_args]
    distances = marker_distances(reference, names, bones or {})
    default = batbench.model.load("bat52")
    if bones:
        # the data's side of the comparison, reported whether or not the tracker runs
        result["bone_lengths_data"] = {
            seg: {**d, "model_default_m": float(
                default.default_lengths[default.segment_names.index(seg)])}
            for seg, d in distances.items()}
    for variant in ("filtered", "smoothed") if smooth else ("filtered",):
        extra = ["--smooth"] if variant == "smoothed" else []
        run = run_track([*base, *extra], workdir / f"{variant}.nc", timeout=timeout)
        row, lengths = _tracker_rows(run, markers, reference, masks, n_frame, names)
        if run.status == "ok" and bones:
            row["bone_lengths"] = _bone_rows(lengths, distances, default)
        result[f"tracker_{variant}"] = row
    return result


def control_flight(seed, *, frames=None, smooth=True, track_args=(), workdir, timeout=1800.0,
                   calibration_error=0.0):
    """The bundled simulated sample's true markers through the same chain: a positive control.

    All 32 ``bat52`` markers of ``data_samples/sample_flight/truth.nc``, mapped one to one
    (no custom markers), go through :func:`markers_through_rig` exactly as a Brown flight. The
    animal is the tracker's own model, so the figures flatter it; they show that the files,
    conventions and scoring of this benchmark work when the tracker can start, and what it
    gives there. Not a result about real animals.
    """
    import xarray as xr

    with xr.open_dataset(SAMPLE / "truth.nc") as truth:
        names = [str(m) for m in truth["marker"].values]
        reference = truth["marker_xyz"].transpose("frame", "marker", "xyz_axis").values
    if frames is not None:
        reference = reference[:frames]
    result = {"flight": "sample (simulated, bat52)", "seed": seed}
    result.update(markers_through_rig(
        reference, {n: n for n in names}, np.random.default_rng([seed, 2, 0]),
        smooth=smooth, track_args=track_args, workdir=workdir, timeout=timeout,
        calibration_error=calibration_error))
    return result


def _bone_rows(lengths, distances, model):
    """Track bone lengths against the data's marker distances (m); a note when absent."""
    if lengths is None:
        return {"note": "the track has no segment_length(segment) variable (personalisation "
                        "not in this build); bone lengths not scored"}
    rows = {}
    for segment, d in distances.items():
        est = next((lengths[k] for k in (f"right_{segment}", segment) if k in lengths), None)
        default = float(model.default_lengths[model.segment_names.index(segment)])
        rows[segment] = {"data_mean_m": d["mean_m"], "data_sd_m": d["sd_m"],
                         "track_m": est, "model_default_m": default,
                         "relative_error": None if est is None else est / d["mean_m"] - 1}
    return rows


# ------------------------------------------------------------------------------ starling
def starling(seed, *, realdata=REALDATA, smooth=True, track_args=(), workdir, timeout=1800.0):
    """Hide a quarter of the starling's clicks, track with ``--model bird_wing`` and score.

    Parameters are those of :func:`brown_flight` (there is one run, r07).
    """
    run_dir = Path(realdata) / STARLING_RUN
    profile = Path(realdata) / STARLING_DIR / "camProfiles_profile.txt"
    coefs_file = run_dir / "calib_02_dltCoefs.csv"
    coefs = read_dlt_coefficients(coefs_file)
    heights = [p.height for p in read_easywand_profile(profile)]
    pts = read_dltdv_points(run_dir / "r07_xypts.csv", n_cameras=len(coefs),
                            origin="bottom-left", index_base=1, image_height=heights)
    ref = read_dltdv_xyz(run_dir / "r07_xyzpts.csv")
    assert ref.names == pts.names, (ref.names, pts.names)
    names = list(pts.names)
    reference = ref.xyz
    n_frame = len(reference)
    available = np.all(np.isfinite(pts.uv), axis=-1)
    hidden = hide_runs(available, rng=np.random.default_rng([seed, 1, 0]))
    uv_kept = np.where(hidden[..., None], np.nan, pts.uv)

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    points, mapfile = workdir / "r07_hidden_xypts.csv", workdir / "map.toml"
    # back in the lab's own convention (DLTdv7: bottom-left, 1-based, _X/_Y headers)
    write_dltdv_points(points, names, uv_kept, origin="bottom-left", index_base=1,
                       image_height=heights, axis_labels="XY")
    _write_marker_map(mapfile, STARLING_MAP)

    kept = read_dltdv_points(points, n_cameras=len(coefs), origin="bottom-left",
                             index_base=1, image_height=heights)
    tri = dlt_triangulate(coefs, kept.file_uv()).xyz
    views = np.isfinite(kept.uv).all(-1).sum(axis=1)
    scored = hidden_points(hidden, reference)
    masks = _masks(scored, views, tri)
    result = {
        "run": "r07", "seed": seed, "frames": n_frame, "markers": names,
        "reference_points": int(np.isfinite(reference).all(-1).sum()),
        "observations_2d": int(available.sum()), "hidden_2d": int(hidden.sum()),
        "hidden_fraction": float(hidden.sum() / available.sum()),
        "hidden_points": int(scored.sum()), "fully_hidden_points": int(masks["fully_hidden"].sum()),
        "triangulation": {"coverage": coverage(tri, reference),
                          **{k: score_points(tri, reference, m, names) for k, m in masks.items()}},
    }
    markers = [STARLING_MAP[n] for n in names]
    base = ["--points", points, "--calibration", coefs_file, "--profile", profile,
            "--marker-map", mapfile, "--fps", STARLING_FPS, "--model", "bird_wing", *track_args]
    for variant in ("filtered", "smoothed") if smooth else ("filtered",):
        extra = ["--smooth"] if variant == "smoothed" else []
        run = run_track([*base, *extra], workdir / f"{variant}.nc", timeout=timeout)
        result[f"tracker_{variant}"], _ = _tracker_rows(run, markers, reference, masks,
                                                        n_frame, names)
    return result


# ------------------------------------------------------------------------------ report
def _fmt(row):
    if row is None or row.get("n", 0) == 0:
        return "-"
    if row["median_mm"] is None:
        return f"{row['recovered']:.0%} recovered"
    return (f"{row['recovered']:6.1%} rec, median {row['median_mm']:5.2f} mm, "
            f"p95 {row['p95_mm']:6.2f} mm")


def _print(results):
    for part, rows in results.items():
        if part == "protocol":
            continue
        for r in rows:
            label = f"flight {r['flight']}" if "flight" in r else r["run"]
            print(f"\n{part} {label} seed {r['seed']}: {r['frames']} frames, "
                  f"{r['hidden_2d']}/{r['observations_2d']} 2D hidden "
                  f"({r['hidden_fraction']:.1%}), {r['hidden_points']} hidden points "
                  f"({r['fully_hidden_points']} with < 2 views left)")
            methods = [("triangulation", r["triangulation"])] + [
                (k, r[k]) for k in ("tracker_filtered", "tracker_smoothed") if k in r]
            for name, m in methods:
                if m.get("status", "ok") != "ok":
                    print(f"  {name:17s} FAILED ({m['message']})")
                    continue
                print(f"  {name:17s} coverage {m['coverage']:.1%} | hidden: "
                      f"{_fmt(m['hidden']['overall'])} | fully hidden: "
                      f"{_fmt(m['fully_hidden']['overall'])} | hidden where triangulation "
                      f"has them: {_fmt(m['triangulated']['overall'])}")
            for seg, b in r.get("bone_lengths_data", {}).items():
                print(f"  data {seg:14s} {b['mean_m'] * 1000:5.1f} +- {b['sd_m'] * 1000:4.1f} mm "
                      f"(bat52 default {b['model_default_m'] * 1000:.1f} mm)")
            for name in ("tracker_filtered", "tracker_smoothed"):
                bones = r.get(name, {}).get("bone_lengths")
                if isinstance(bones, dict) and "note" in bones:
                    print(f"  bone lengths: {bones['note']}")
                    break
                if bones:
                    for seg, b in bones.items():
                        est = "-" if b["track_m"] is None else f"{b['track_m'] * 1000:.1f}"
                        print(f"  {name} {seg}: track {est} mm, data "
                              f"{b['data_mean_m'] * 1000:.1f} +- {b['data_sd_m'] * 1000:.1f} mm")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", nargs="*", default=["brown", "starling", "control"],
                        choices=["brown", "starling", "control"],
                        help="control: the bundled simulated sample through the Brown chain")
    parser.add_argument("--flights", type=int, nargs="*", default=[1, 2, 3, 4],
                        help="Brown flights (BatData_Riskin_Cynopterus_0N.csv)")
    parser.add_argument("--seeds", type=int, nargs="*", default=[0])
    parser.add_argument("--frames", type=int, default=None,
                        help="Brown: only the first N frames of each flight")
    parser.add_argument("--fast", action="store_true",
                        help="flight 1, 150 frames, filtered only (a check, not a result)")
    parser.add_argument("--no-smooth", action="store_true", help="skip the --smooth runs")
    parser.add_argument("--track-args", default="",
                        help='further batbench track options, e.g. "--allow-unobserved"')
    parser.add_argument("--realdata", type=Path, default=REALDATA)
    parser.add_argument("--keep", type=Path, default=None,
                        help="write the DLTdv files and tracks here (default: a temporary dir)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="per track run, s")
    parser.add_argument("--calibration-error", type=float, default=0.0, metavar="PX",
                        help="brown/control: the DLT written is this many px RMS off the rig "
                             "that projected (real easyWand calibrations: 1-2 px median)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.fast:
        args.flights, args.frames, args.no_smooth = args.flights[:1], args.frames or 150, True
    if not args.realdata.is_dir():
        parser.error(f"{args.realdata} absent: this benchmark needs the shared real data")
    track_args = shlex.split(args.track_args)
    common = {"realdata": args.realdata, "smooth": not args.no_smooth,
              "track_args": track_args, "timeout": args.timeout}
    results = {"protocol": {
        "hide_fraction": HIDE_FRACTION, "run_frames": list(RUN_FRAMES),
        "brown_noise_px": NOISE_PX, "brown_image_size": list(IMAGE_SIZE),
        "brown_fps": BROWN_FPS, "track_args": track_args,
        "brown_calibration_error_px": args.calibration_error,
        "hidden_point": "(frame, marker) with >= 1 hidden view and a finite reference",
        "recovered": "a finite 3D estimate at a hidden point"}}
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        if "brown" in args.parts:
            results["brown_bat_3d"] = [
                brown_flight(f, s, frames=args.frames, workdir=root / f"brown_{f}_{s}",
                             calibration_error=args.calibration_error, **common)
                for s in args.seeds for f in args.flights]
        if "starling" in args.parts:
            results["starling"] = [starling(s, workdir=root / f"starling_{s}", **common)
                                   for s in args.seeds]
        if "control" in args.parts:
            del common["realdata"]
            results["control"] = [control_flight(s, frames=args.frames,
                                                 workdir=root / f"control_{s}",
                                                 calibration_error=args.calibration_error,
                                                 **common)
                                  for s in args.seeds]
    if args.json:
        print(json.dumps(results))
    else:
        _print(results)
    return results


if __name__ == "__main__":
    main()
