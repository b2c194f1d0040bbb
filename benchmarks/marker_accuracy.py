"""Marker-mode accuracy, calibration and speed against simulated truth, with the baseline.

For the bundled sample and freshly simulated flights of other seeds (4 cameras, 0.5 px marker
noise, true self-occlusion plus 10% random misses, frame-0 clicks of 1.5 px), track in marker
mode and report, over all wing and leg joints (the 46 joint angles; the first 10 frames after
initialisation are included):

* filtered and smoothed RMS joint-angle error (degrees) and the worst joint's RMS;
* the fraction of (frame, joint) whose truth lies within +-2 sigma;
* the triangulation baseline on the same observations: the fraction of frames where it cannot
  triangulate every marker, and its RMS error;
* frames per second of marker-mode tracking and the share of that time spent in the SR-UKF
  (``predict``, ``update`` and ``iterated_update``, measurement function included; the
  smoother's records are made by ``smooth()``, not timed).

``--variants`` adds the same runs with other motion models: ``paper`` (constant velocity with
independent acceleration noise and a weak neutral-pose prior at initialisation, as in the paper
but with M_a diagonal) and ``pose-prior`` (the shipped pose prior, independent noise); the
default (``shipped``) adds the within-limb correlation of the noise. ``--kinds`` adds flights of
the seeds whose coordination differs from the training flights' (``flight_kinds.py``), to show
what the learned prior costs when a bat moves otherwise.

``--mismatch`` adds flights whose animal is not the model (``MISMATCH``: bone lengths drawn
with 8% sd, skin markers 3 mm off their joints, a calibration 1 px RMS off the rig that
rendered, 1% gross outliers), tracked with personalisation as ``batbench track`` does, once
through all 32 markers and once through 12 (both wings' d3 tip, wrist, d5 tip, elbow and
shoulder, both ankles; no body marker, no clicks). Beside the angles it reports the bone
lengths' median absolute relative error against the true animal's (over all 14 bones, the
issue's figure, and without the five bones that end in a marker and carry nothing else: the
digit tips' phalanges, thumb and tibia, whose length trades exactly with that marker's
along-bone offset), the fraction of true lengths and offsets within +-2 of their reported sd,
the NIS per measurement, and the markers' 3D error against the truth.

Usage: ``python benchmarks/marker_accuracy.py [--seeds 11 12] [--frames 240]
[--variants shipped paper pose-prior] [--kinds "as trained" "legs shifted"] [--mismatch]
[--oracle] [--calibration-error PX] [--refine-calibration] [--no-twelve] [--no-sample]
[--json]``

Each mismatched flight also reports, per tip hinge (knee; the d3-d5 PIP joints), the part of
its angle that no recording shows (:func:`hinge_floor`): a marker's offset in its bone's
bending plane at the end of a bone that carries nothing else is, in every pose, a constant
turn of that hinge, so the error there is what the offset prior leaves (about offset sd / bone
length: 7 degrees at bat52's 24 mm tibia with 3 mm offsets). It bounds the worst joint.

``--calibration-error PX`` sets the mismatched flights' calibration error (default 1 px; 0
writes the rig that rendered), to tell what the calibration costs from what the animal does;
``--refine-calibration`` personalises with the cameras refined from the recording.

``--oracle`` adds each mismatched flight tracked with its true animal given (true bone lengths
and marker offsets, ``--animal`` as a user gives a known animal): the floor that a perfect
personalisation would reach, which tells the error of personalisation from the error of
tracking.
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from flight_kinds import KINDS, flight_of_kind

import batbench.tracker.tracker as tracker_module
from batbench.io import open_sequence
from batbench.model import load
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import PosePrior, ProcessNoise, Tracker, TrackerConfig
from batbench.tracker.baseline import triangulation_baseline
from batbench.tracker.personalise import length_redundant_markers

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"
JOINTS = slice(3, None)


class _Timer:
    """Wraps a function of the tracker module and adds up the time spent in it."""

    def __init__(self, name):
        self.name, self.total = name, 0.0
        self.inner = getattr(tracker_module, name)

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.inner(*args, **kwargs)
        finally:
            self.total += time.perf_counter() - start


def errors(ds, truth):
    err = ds.joint_angle.values[:, JOINTS] - truth.joint_angle.values[:, JOINTS]
    per_joint = np.sqrt(np.nanmean(err**2, axis=0))
    names = ds.angle.values[JOINTS]
    z = np.abs(err / ds.joint_angle_std.values[:, JOINTS])
    return {"rms": float(np.sqrt(np.nanmean(err**2))), "worst": float(per_joint.max()),
            "worst_joint": str(names[np.argmax(per_joint)]),
            "within_2sigma": float(np.nanmean(z < 2)),
            "per_joint": {str(n): float(v) for n, v in zip(names, per_joint, strict=True)}}


@functools.cache
def baseline(path):
    """The triangulation baseline's incomplete-frame fraction and errors on one sequence."""
    seq = open_sequence(path)
    model = load("bat52")
    uv = seq.observations.uv.transpose("frame", "camera", "marker", "uv_axis").values
    base = triangulation_baseline(model, seq.rig, uv, progress=False)
    err = np.degrees(model.joint_angles(base.q))[:, JOINTS] - \
        seq.truth.joint_angle.values[:, JOINTS]
    return {"fraction_frames_incomplete": base.fraction_incomplete,
            "rms": float(np.sqrt(np.nanmean(err**2))),
            "worst": float(np.sqrt(np.nanmean(err**2, axis=0)).max())}


MISMATCH = {"bone_length_sd": 0.08, "marker_offset_sd": 0.003, "calibration_error": 1.0,
            "outlier_rate": 0.01}
TWELVE = tuple(f"{s}_{m}" for s in ("left", "right")
               for m in ("d3_tip", "wrist", "d5_tip", "elbow", "shoulder", "ankle"))


def true_animal(truth, model_name="bat52"):
    """The simulated animal itself as a model: its bone lengths and marker offsets (the
    oracle of personalisation; the tracker still estimates the overall size)."""
    model = load(model_name)
    lengths = truth.segment_length.sel(segment=list(model.segment_names)).values
    offsets = truth.marker_offset.sel(marker=list(model.marker_names)).values
    return model.personalised(lengths=lengths, marker_offsets=offsets / model.scale)


def hinge_floor(truth, model_name="bat52"):
    """The part of each tip hinge's angle that no recording shows (degrees, per angle).

    A bone that ends in a marker and turns on one hinge (tibia: knee; the d3-d5 distal
    phalanges: PIP): that marker's offset in the bone's bending plane is the same, in every
    pose, as a constant turn of the hinge (``tests/test_personalise.py``). An estimator that
    keeps the offset's bending component at its prior's centre (zero) reads the hinge off by
    the angle of the true marker about the bone's axis: returned for each such angle, from
    the truth's lengths and offsets."""
    model = load(model_name)
    out = {}
    for seg, markers in length_redundant_markers(model).items():
        segment = model.segments[seg]
        if len(segment.dof_names) != 1:
            continue                        # the thumb: two angles share one marker
        hinge = segment.axes[0]
        length = float(truth.segment_length.sel(segment=segment.name))
        for m in markers:
            name = model.marker_names[m]
            v = np.array([length, 0.0, 0.0]) + truth.marker_offset.sel(marker=name).values
            side = name.split("_")[0]
            out[f"{side}_{segment.dof_names[0]}"] = float(np.degrees(np.arctan2(
                np.cross([1.0, 0.0, 0.0], v) @ hinge, v[0])))
    return out


def evaluate_mismatch(path, *, markers=None, oracle=False, refine_calibration=False):
    """A mismatched flight tracked with personalisation (all markers, or a subset, no clicks);
    ``oracle``: given the true animal instead (what personalisation could at best reach)."""
    seq = open_sequence(path)
    obs = seq.observations
    if markers is not None:
        obs = obs.sel(marker=list(markers)).drop_vars(
            [v for v in obs.data_vars if v.startswith("click")])
    start = time.perf_counter()
    if oracle:
        tracker = Tracker(rig=seq.rig, observations=obs, fps=seq.fps,
                          animal=true_animal(seq.truth))
    else:
        tracker = Tracker(rig=seq.rig, observations=obs, fps=seq.fps, personalise=True,
                          config=TrackerConfig(refine_calibration=refine_calibration))
    tracker.initialize()
    tracker.run(progress=False)
    elapsed = time.perf_counter() - start
    ds, smoothed, truth = tracker.ds, tracker.smooth(), seq.truth
    rel = ds.segment_length.values / truth.segment_length.values - 1
    z_len = (ds.segment_length - truth.segment_length).values / ds.segment_length_std.values
    names_seg = list(ds.segment.values)
    z_off = ((ds.marker_offset - truth.marker_offset.sel(marker=ds.marker)).values
             / ds.marker_offset_std.values)
    # the bones whose length the recording can tell from their end marker's along-bone offset
    # (not the digit tips, thumb and tibia: see personalise.length_redundant_markers)
    model = tracker.model
    tips = {model.segment_names[i] for i in length_redundant_markers(model)}
    inner = np.array([n not in tips for n in names_seg])
    determined = np.isin(names_seg, list(getattr(tracker.personalisation, "determined", ())))
    names = list(markers) if markers is not None else list(truth.marker.values)
    err3d = np.linalg.norm(ds.marker_xyz.sel(marker=names).values
                           - truth.marker_xyz.sel(marker=names).values, axis=-1)
    return {
        "sequence": f"{Path(path).name}" + ("" if markers is None else f" ({len(names)} markers)")
        + (" oracle" if oracle else "") + (" refined" if refine_calibration else ""),
        "frames": tracker.n_frames,
        "filtered": errors(ds, truth),
        "smoothed": errors(smoothed, truth),
        "bone_length_median_abs_rel_error": float(np.median(np.abs(rel))),
        "bone_length_median_abs_rel_error_inner": float(np.median(np.abs(rel[inner]))),
        "bone_length_median_abs_rel_error_determined": float(np.median(np.abs(rel[determined])))
        if determined.any() else None,
        "bone_length_within_2sigma": float(np.mean(np.abs(z_len) < 2))
        if np.isfinite(z_len).all() else None,
        "marker_offset_within_2sigma": float(np.nanmean(np.abs(z_off) < 2))
        if np.isfinite(z_off).any() else None,
        "bone_length_rel_error": dict(zip(names_seg, rel.tolist(), strict=True)),
        "nis_per_measurement": float(np.nanmean(ds.nis / ds.n_measurements)),
        "calibration_rms_px": float(truth.attrs.get("calibration_rms_px", 0.0)),
        "marker_error_median_m": float(np.nanmedian(err3d)),
        "marker_error_p95_m": float(np.nanpercentile(err3d, 95)),
        "diverged_frames": int(ds.diverged.sum()),
        "restarts": int(ds.restarted.sum()),
        "tracked_every_frame": bool(ds.q.notnull().all()),
        "seconds": elapsed,
        "unidentifiable_hinge_deg": hinge_floor(truth),
    }


def _pct(value):
    """A fraction as a percentage, or n/a (an animal given, not estimated, has no sd)."""
    return "n/a" if value is None else f"{value:.0%}"


def variant_config(name: str) -> TrackerConfig:
    """The tracker configuration of a ``--variants`` name."""
    independent = replace(ProcessNoise.for_model("bat52"), correlation=())
    return {"shipped": TrackerConfig(),
            "pose-prior": TrackerConfig(process_noise=independent),
            "paper": TrackerConfig(pose_prior=PosePrior(), process_noise=independent)}[name]


def evaluate(path, config=None):
    seq = open_sequence(path)
    timers = {n: _Timer(n) for n in ("ukf_predict", "update", "iterated_update")}
    for n, t in timers.items():
        setattr(tracker_module, n, t)
    try:
        tracker = Tracker(seq, config=config)
        tracker.initialize()
        start = time.perf_counter()
        tracker.run(progress=False)
        elapsed = time.perf_counter() - start
    finally:
        for n, t in timers.items():
            setattr(tracker_module, n, t.inner)
    smoothed = tracker.smooth()
    n_steps = tracker.n_frames - 1
    return {
        "sequence": str(path.name if hasattr(path, "name") else path),
        "frames": tracker.n_frames,
        "filtered": errors(tracker.ds, seq.truth),
        "smoothed": errors(smoothed, seq.truth),
        "baseline": baseline(path),
        "frames_per_second": n_steps / elapsed,
        "filter_share": sum(t.total for t in timers.values()) / elapsed,
        "diverged_frames": int(tracker.ds.diverged.sum()),
        "tracked_every_frame": bool(tracker.ds.q.notnull().all()),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[11, 12])
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--no-sample", action="store_true")
    parser.add_argument("--variants", nargs="*", default=["shipped"],
                        choices=["shipped", "pose-prior", "paper"])
    parser.add_argument("--kinds", nargs="*", default=["as trained"], choices=list(KINDS),
                        help="kinds of flight simulated for the seeds (the sample is as trained)")
    parser.add_argument("--mismatch", action="store_true",
                        help="also flights of an animal that is not the model (see MISMATCH)")
    parser.add_argument("--oracle", action="store_true",
                        help="with --mismatch: also track each flight given its true animal")
    parser.add_argument("--calibration-error", type=float,
                        default=MISMATCH["calibration_error"], metavar="PX",
                        help="with --mismatch: the written calibration's error, px RMS (0: the "
                             "rig that rendered, which shows what a calibration's error costs)")
    parser.add_argument("--refine-calibration", action="store_true",
                        help="with --mismatch: personalise with the cameras refined "
                             "(TrackerConfig.refine_calibration)")
    parser.add_argument("--no-twelve", action="store_true",
                        help="with --mismatch: skip the 12-marker runs")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    results, mismatched = [], []
    with tempfile.TemporaryDirectory() as tmp:
        paths = [] if args.no_sample else [(SAMPLE, "as trained")]
        for kind in args.kinds:
            for seed in args.seeds:
                out = Path(tmp) / f"seed{seed}" if kind == "as trained" else \
                    Path(tmp) / f"seed{seed}_{kind.replace(' ', '_')}"
                simulate(out, SimulationConfig(seed=seed, n_frames=args.frames,
                                               flight=flight_of_kind(kind)), progress=False)
                paths.append((out, kind))
        for variant in args.variants:
            for p, kind in paths:
                r = evaluate(p, variant_config(variant))
                r["variant"], r["kind"] = variant, kind
                results.append(r)
                f, s, b = r["filtered"], r["smoothed"], r["baseline"]
                print(f"{variant:>10} {r['sequence']:>24}: filtered {f['rms']:.2f} deg "
                      f"(worst {f['worst']:.2f} {f['worst_joint']}), smoothed {s['rms']:.2f} "
                      f"(worst {s['worst']:.2f}), "
                      f"within 2 sigma {f['within_2sigma']:.1%} / {s['within_2sigma']:.1%}; "
                      f"baseline {b['rms']:.2f} deg, incomplete frames "
                      f"{b['fraction_frames_incomplete']:.0%}; {r['frames_per_second']:.0f} "
                      f"frames/s, filter {r['filter_share']:.0%} of it")
        if args.mismatch:
            for seed in args.seeds:
                animal = {**MISMATCH, "calibration_error": args.calibration_error}
                out = Path(tmp) / (f"seed{seed}_mismatch" + (
                    "" if animal == MISMATCH else f"_calibration{args.calibration_error:g}px"))
                simulate(out, SimulationConfig(seed=seed, n_frames=args.frames, **animal),
                         progress=False)
                runs = [(None, False)] + ([(None, True)] if args.oracle else []) + (
                    [] if args.no_twelve else [(TWELVE, False)])
                for markers, oracle in runs:
                    r = evaluate_mismatch(out, markers=markers, oracle=oracle,
                                          refine_calibration=args.refine_calibration)
                    mismatched.append(r)
                    f, s = r["filtered"], r["smoothed"]
                    print(f"mismatched {r['sequence']:>24}: filtered {f['rms']:.2f} deg (worst "
                          f"{f['worst']:.2f} {f['worst_joint']}), smoothed {s['rms']:.2f} "
                          f"(worst {s['worst']:.2f}), within 2 sigma {f['within_2sigma']:.1%} / "
                          f"{s['within_2sigma']:.1%}; bones "
                          f"{r['bone_length_median_abs_rel_error']:.1%} (without the tip bones "
                          f"{r['bone_length_median_abs_rel_error_inner']:.1%}; within 2 sigma "
                          f"{_pct(r['bone_length_within_2sigma'])}, offsets "
                          f"{_pct(r['marker_offset_within_2sigma'])}); "
                          f"NIS/measurement "
                          f"{r['nis_per_measurement']:.2f}; markers "
                          f"{1e3 * r['marker_error_median_m']:.2f} mm median, "
                          f"{1e3 * r['marker_error_p95_m']:.2f} p95; diverged "
                          f"{r['diverged_frames']}, restarts {r['restarts']}")
                    print("    per joint, filtered RMS > 3 deg: " + ", ".join(
                        f"{k} {v:.1f}" for k, v in r["filtered"]["per_joint"].items() if v > 3))
                    print("    tip hinges' part no recording shows (deg): " + ", ".join(
                        f"{k} {v:+.1f}" for k, v in r["unidentifiable_hinge_deg"].items()))
    summary = {
        "mismatched": mismatched,
        "median_frames_per_second": float(np.median([r["frames_per_second"] for r in results]))
        if results else None,
        "median_filter_share": float(np.median([r["filter_share"] for r in results]))
        if results else None,
        "results": results,
    }
    if args.json:
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
