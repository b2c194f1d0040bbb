"""The demo job (``batbench demo``, ``make demo``): track the bundled sample from its pixels.

:func:`run_demo` opens ``data_samples/sample_flight`` (240 frames, 4 cameras of 1024 x 1024 px,
simulated, with its truth), initialises the tracker from the sample's frame-0 clicks, tracks
every frame in image mode (optical flow fused with the Kalman prediction, Harris corners; see
:mod:`batbench.tracker.images`), smooths, and writes into the output folder:

==========================  ====================================================================
``result.nc``               the filtered track (DESIGN.md's track Dataset)
``result_smoothed.nc``      the RTS-smoothed track
``joint_angles.png``        joint-angle traces with ±2σ bands against the truth (filtered)
``joint_angles_smoothed.png``  the same, smoothed
``overlay.png``             one frame of one camera: predicted 2σ ellipses, measurements, truth
``skeleton_3d.png``         the reconstructed bat (smoothed) beside the true pose, same frame
``accuracy.png``            per-joint RMS error and calibration of σ (smoothed)
``accuracy_filtered.png``   the same, filtered
``accuracy.json``           the numbers of the printed table
==========================  ====================================================================

It prints an accuracy table (filtered and smoothed RMS per joint group, the worst joint, the
fraction of (frame, joint) whose truth lies within ±2σ) and the run time.

Plotting libraries are imported inside the functions that draw: this module sits in the top
layer with :mod:`batbench.cli` (it may import :mod:`batbench.viz`), and importing it stays cheap.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from batbench.errors import SequenceError
from batbench.schema import Source

__all__ = ["DemoResult", "SAMPLE", "accuracy_summary", "corner_errors", "format_table",
           "joint_group", "run_demo"]

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"
"""The bundled sample (in the source tree beside the package)."""

GROUPS = ("shoulder", "elbow", "wrist", "thumb", "digits", "legs")
"""Joint groups of the accuracy table, proximal to distal; "wing + leg" pools them."""


class DemoResult(NamedTuple):
    """What :func:`run_demo` produced.

    Attributes
    ----------
    out : Path
        The output folder.
    files : dict of str to Path
        Every file written, by short name (``"result"``, ``"overlay"`` ...).
    summary : dict
        ``{"filtered": ..., "smoothed": ...}`` from :func:`accuracy_summary`, plus
        ``"corner_error_px"`` (:func:`corner_errors`), ``"frames"`` and ``"seconds"``.
    seconds : float
        Wall time of the whole demo, s.
    """

    out: Path
    files: dict
    summary: dict
    seconds: float


def joint_group(angle: str) -> str:
    """Group of an exported angle: ``"body"`` or one of :data:`GROUPS`.

    >>> [joint_group(a) for a in ("left_d4_pip_flexion", "right_knee_flexion", "body_roll")]
    ['digits', 'legs', 'body']
    """
    from batbench.tracker.config import dof_group

    if angle.startswith("body_"):
        return "body"
    return dof_group(angle)


def accuracy_summary(track, truth, *, frames=None) -> dict:
    """Accuracy of a track's joint angles against the truth.

    Parameters
    ----------
    track : xarray.Dataset
        Track Dataset with ``joint_angle`` and ``joint_angle_std`` (degrees).
    truth : xarray.Dataset
        Truth Dataset with ``joint_angle`` (degrees), matched by frame and angle.
    frames : slice or array_like of int, optional
        Frame numbers to use; default every frame the track has.

    Returns
    -------
    dict
        ``rms`` (degrees, over every wing and leg joint angle and frame: the 46 joint angles of
        bat52, body angles excluded), ``groups`` (RMS per :data:`GROUPS` and ``"body"`` for the
        body's roll, pitch and yaw), ``worst_joint`` and ``worst`` (the joint angle with the
        largest RMS and that RMS), ``within_2sigma`` (fraction of (frame, joint) pairs with
        ``|error| < 2 σ``; 0.95 when σ is calibrated) and ``n_frames``.
    """
    from batbench.viz.diagnostics import angle_errors

    if frames is not None:
        track = track.sel(frame=frames)
    names, error, std = angle_errors(track, truth)
    group = np.array([joint_group(n) for n in names])
    joints = group != "body"
    with np.errstate(invalid="ignore"):
        per_angle = np.sqrt(np.nanmean(error**2, axis=0))
    j = np.flatnonzero(joints)
    worst = j[int(np.nanargmax(per_angle[j]))]
    z = np.abs(error[:, joints]) / std[:, joints]
    return {
        "rms": float(np.sqrt(np.nanmean(error[:, joints] ** 2))),
        "groups": {g: float(np.sqrt(np.nanmean(error[:, group == g] ** 2)))
                   for g in ("body", *GROUPS) if (group == g).any()},
        "worst_joint": names[worst],
        "worst": float(per_angle[worst]),
        "within_2sigma": float(np.mean(z[np.isfinite(z)] < 2)),
        "n_frames": int(np.isfinite(error).any(axis=1).sum()),
    }


def corner_errors(track, truth) -> dict:
    """Distance (px) of the corner measurements of a track from the true marker projections.

    Returns
    -------
    dict
        ``median``, ``p95`` and ``max`` px over every (frame, camera, marker) measured with
        ``Source.CORNER``, and their number ``n``; ``beyond_3px``: how many lie more than
        3 px from the truth (measurements of the wrong dot).
    """
    obs = track["observed_uv"].transpose("frame", "camera", "marker", "uv_axis")
    true = truth["uv"].reindex(frame=obs.frame.values).sel(camera=obs.camera.values,
                                                             marker=obs.marker.values)
    true = true.transpose("frame", "camera", "marker", "uv_axis").values
    corner = track["observed_source"].transpose("frame", "camera", "marker").values
    corner = corner == Source.CORNER
    dist = np.linalg.norm(obs.values - true, axis=-1)[corner]
    if dist.size == 0:
        return {"n": 0, "median": float("nan"), "p95": float("nan"), "max": float("nan"),
                "beyond_3px": 0}
    return {"n": int(dist.size), "median": float(np.median(dist)),
            "p95": float(np.percentile(dist, 95)), "max": float(dist.max()),
            "beyond_3px": int((dist > 3).sum())}


def format_table(summaries: dict) -> str:
    """The accuracy table as text: one column per summary (e.g. filtered, smoothed)."""
    cols = list(summaries)
    rows = [("joint group", *cols)]
    first = summaries[cols[0]]
    for g in first["groups"]:
        label = "body roll/pitch/yaw" if g == "body" else g
        rows.append((f"{label} RMS (deg)", *(f"{summaries[c]['groups'][g]:.2f}" for c in cols)))
    rows.append(("wing + leg RMS (deg)", *(f"{summaries[c]['rms']:.2f}" for c in cols)))
    rows.append(("worst joint (deg)", *(f"{summaries[c]['worst']:.2f} {summaries[c]['worst_joint']}"
                                        for c in cols)))
    rows.append(("truth within 2 sigma", *(f"{summaries[c]['within_2sigma']:.1%}" for c in cols)))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) if k == 0 else cell.rjust(w)
                       for k, (cell, w) in enumerate(zip(row, widths, strict=True)))
             for row in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _figures(tracker, filtered, smoothed, truth, out: Path, frame: int, files: dict):
    """Draw and save the demo's pictures (matplotlib without pyplot)."""
    from matplotlib.figure import Figure

    from batbench.viz import plot_accuracy, plot_frame_overlay, plot_joint_angles, plot_skeleton_3d

    def save(fig, name):
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        files[name] = path

    save(plot_joint_angles(filtered, truth=truth), "joint_angles")
    save(plot_joint_angles(smoothed, truth=truth), "joint_angles_smoothed")

    seq = tracker.sequence
    visible = filtered["visible"].sel(frame=frame).values.sum(axis=1)
    camera = int(np.argmax(visible))
    fig = Figure(figsize=(13.0, 6.0), layout="constrained")
    whole, zoom = fig.subplots(1, 2, width_ratios=[1.6, 1.0])
    image = seq.frames(camera, frame)
    plot_frame_overlay(image, filtered, frame, camera, truth=truth, crop=True, ax=whole)
    whole.set_title(f"frame {frame}, {seq.camera_names[camera]}: predictions (2σ), "
                    "measurements, truth")
    whole.legend(loc="upper right", fontsize=8)
    # zoom onto the visible marker with the widest prediction (the ellipses are a few px)
    at = filtered.sel(frame=frame).isel(camera=camera)
    spread = np.trace(at["predicted_uv_cov"].values, axis1=-2, axis2=-1)
    spread = np.where(at["visible"].values.astype(bool), spread, -np.inf)
    m = int(np.argmax(spread))
    centre = at["predicted_uv"].values[m]
    plot_frame_overlay(image, filtered, frame, camera, truth=truth, labels=True, ax=zoom)
    half = 12.0
    zoom.set_xlim(centre[0] - half, centre[0] + half)
    zoom.set_ylim(centre[1] + half, centre[1] - half)
    zoom.set_title(f"zoom: {at.marker.values[m]} (widest prediction)")
    save(fig, "overlay")

    fig = Figure(figsize=(12.0, 5.5), layout="constrained")
    at = smoothed.sel(frame=frame)
    scale = (float(at["state_mean"].sel(state="scale")) if "scale" in smoothed["state"].values
             else None)
    for k, (q, s, title) in enumerate([
            (at["q"].values, scale, f"reconstructed (smoothed), frame {frame}"),
            (truth["q"].sel(frame=frame).values, None, "truth")]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        plot_skeleton_3d(tracker.model, q, ax=ax, scale=s)
        ax.set_title(title)
    save(fig, "skeleton_3d")

    save(plot_accuracy(smoothed, truth), "accuracy")
    save(plot_accuracy(filtered, truth), "accuracy_filtered")


def run_demo(out="demo_output", *, sample=None, frames: int | None = None,
             progress: bool = True, stream=None) -> DemoResult:
    """Track the bundled sample from pixels; write tracks, pictures and the accuracy table.

    Parameters
    ----------
    out : str or Path
        Output folder (created; files in it are replaced).
    sample : str or Path, keyword-only, optional
        A sequence folder with ``truth.nc`` and frame-0 clicks instead of the bundled sample.
    frames : int, keyword-only, optional
        Track only the first ``frames`` frames (a quick look; default all).
    progress : bool, keyword-only
        tqdm progress bars.
    stream : file-like, keyword-only, optional
        Where the table goes (default ``sys.stdout``).

    Returns
    -------
    DemoResult

    Raises
    ------
    SequenceError
        When the sample folder is missing or has no truth to compare with.
    """
    from tqdm.auto import tqdm

    from batbench.io import open_sequence
    from batbench.tracker import Tracker

    stream = sys.stdout if stream is None else stream
    start = time.perf_counter()
    path = Path(SAMPLE if sample is None else sample)
    if not (path / "sequence.toml").is_file():
        raise SequenceError(f"{path}: the demo's sample sequence is missing (it ships in the "
                            "source tree as data_samples/sample_flight; regenerate it with "
                            "`make sample`, or pass --sample DIR)")
    seq = open_sequence(path)
    truth = seq.truth
    if truth is None:
        raise SequenceError(f"{path}: no truth.nc, nothing to measure the accuracy against")
    n = seq.n_frames if frames is None else int(frames)
    if not 2 <= n <= seq.n_frames:
        raise SequenceError(f"--frames must lie in 2..{seq.n_frames}, got {n}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    tracker = Tracker(seq, mode="images", title=f"batbench demo: {seq.name} from pixels")
    tracker.initialize()                       # the sample's frame-0 clicks
    frame_numbers = tracker.ds.frame.values
    tracker.run(stop=None if n == seq.n_frames else int(frame_numbers[n]), progress=progress)
    smoothed = tracker.smooth()
    files = {"result": tracker.save(out / "result.nc"),
             "result_smoothed": tracker.save(out / "result_smoothed.nc", smoothed=True)}
    tracked = frame_numbers[:n]
    filtered = tracker.ds.sel(frame=tracked)
    smoothed_part = smoothed.sel(frame=tracked)

    steps = tqdm(total=1, desc="pictures", unit="set", disable=not progress)
    _figures(tracker, filtered, smoothed_part, truth, out, int(tracked[n // 2]), files)
    steps.update()
    steps.close()
    tracker.evidence.close()

    summary = {"filtered": accuracy_summary(filtered, truth),
               "smoothed": accuracy_summary(smoothed_part, truth),
               "corner_error_px": corner_errors(filtered, truth),
               "frames": n, "sequence": str(seq.name)}
    seconds = time.perf_counter() - start
    summary["seconds"] = seconds
    files["accuracy_json"] = out / "accuracy.json"
    files["accuracy_json"].write_text(json.dumps(summary, indent=2) + "\n")

    corner = summary["corner_error_px"]
    print(f"\nbatbench demo: {seq.name}, {n} frames x {len(seq.rig)} cameras, tracked from "
          f"pixels (optical flow + Kalman prediction, Harris corners), no corrections\n",
          file=stream)
    print(format_table({"filtered": summary["filtered"], "smoothed": summary["smoothed"]}),
          file=stream)
    print(f"\ncorner measurements vs true projections: median {corner['median']:.3f} px, "
          f"95% {corner['p95']:.3f} px, {corner['beyond_3px']} of {corner['n']} beyond 3 px",
          file=stream)
    print(f"wrote {len(files)} files to {out}/ in {seconds:.1f} s", file=stream)
    return DemoResult(out=out, files=files, summary=summary, seconds=seconds)
