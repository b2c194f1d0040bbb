"""The ``batbench`` command line (DESIGN.md, contract): thin wrappers over the library.

Each subcommand is one :class:`Command` in the :data:`COMMANDS` table: a function that adds its
arguments to an ``argparse`` sub-parser and a function that runs it and returns the exit code.
To add a subcommand (``demo``, ``track``, ``info`` ...) write those two functions and add one
``Command(...)`` line to the table; :func:`main` builds the parser from it. Heavy imports live
inside the run functions so ``batbench --help`` stays instant.

Errors that batbench raises on purpose (:class:`batbench.errors.BatbenchError`, catalogued in
``docs/errors.md``) are printed as ``batbench <command>: error: <message>`` with exit code 2,
without a traceback. Any other exception is a bug: a two-line message says so and where to
report it (exit code 3); ``batbench --debug <command>`` shows the traceback instead. Ctrl-C
exits with 130 and SIGTERM with 143, leaving no half-written file (:mod:`batbench.io.files`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Command", "COMMANDS", "build_parser", "main", "REPORT_URL"]

#: where unexpected errors (bugs) are reported
REPORT_URL = "https://github.com/batbench/batbench/issues"


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, one-line help, argument set-up and runner.

    Attributes
    ----------
    name : str
    help : str
    add_arguments : callable
        ``add_arguments(parser: argparse.ArgumentParser) -> None``.
    run : callable
        ``run(args: argparse.Namespace) -> int`` (the exit code).
    description : str
        Longer text shown by ``batbench <name> --help`` (default: ``help``).
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str = ""


# ------------------------------------------------------------------------------ simulate
def _simulate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="sequence folder to create")
    p.add_argument("--frames", type=int, default=240, metavar="N", help="frames (default 240)")
    p.add_argument("--cameras", type=int, default=4, metavar="K", help="cameras (default 4)")
    p.add_argument("--seed", type=int, default=7, metavar="S", help="random seed (default 7)")
    p.add_argument("--size", type=int, nargs=2, default=(1024, 1024), metavar=("W", "H"),
                   help="image width and height, px (default 1024 1024)")
    p.add_argument("--fps", type=float, default=1000.0, metavar="F",
                   help="frame rate (default 1000)")
    p.add_argument("--frequency", type=float, default=10.0, metavar="HZ",
                   help="wingbeat frequency before variation (default 10 Hz)")
    p.add_argument("--speed", type=float, default=3.0, metavar="M_PER_S",
                   help="flight speed before variation (default 3 m/s)")
    p.add_argument("--manoeuvre", action="append", default=[],
                   choices=("roll", "turn", "pitch_up"),
                   help="add a manoeuvre (repeat for several)")
    p.add_argument("--distortion", action="store_true", help="mild lens distortion")
    p.add_argument("--animal-scale", type=float, default=1.0, metavar="S",
                   help="size of the bat relative to the model's default (default 1)")
    p.add_argument("--video", choices=("png", "mkv"), default="png",
                   help="frames as PNG folders (default: fast random access) or lossless "
                        "FFV1 .mkv videos (smaller)")
    p.add_argument("--no-vary", action="store_true",
                   help="use the flight parameters as given (no seed-driven variation)")
    animal = p.add_argument_group(
        "a true animal and data unlike the model's (all off by default; recorded in truth.nc)")
    animal.add_argument("--bone-length-sd", type=float, default=0.0, metavar="R",
                        help="relative sd of the true bone lengths around the model's, left "
                             "and right equal (e.g. 0.08)")
    animal.add_argument("--marker-offset-sd", type=float, default=0.0, metavar="M",
                        help="sd per axis of each skin marker's offset from its skeleton "
                             "point, metres, fixed for the flight (e.g. 0.003)")
    animal.add_argument("--marker-drift-sd", type=float, default=0.0, metavar="M",
                        help="sd per axis of slow skin sliding within the flight, metres "
                             "(e.g. 0.001)")
    animal.add_argument("--marker-drift-time", type=float, default=0.05, metavar="S",
                        help="correlation time of the skin sliding, s (default 0.05)")
    animal.add_argument("--calibration-error", type=float, default=0.0, metavar="P",
                        help="calibration.toml differs from the rendering rig by P px of "
                             "reprojection RMS over the flight's markers (e.g. 1)")
    animal.add_argument("--outlier-rate", type=float, default=0.0, metavar="F",
                        help="fraction of the 2D observations that are gross errors (e.g. "
                             "0.01)")
    animal.add_argument("--outlier-swap-fraction", type=float, default=0.3, metavar="S",
                        help="of the outliers, the fraction put on a neighbouring marker "
                             "(default 0.3; the rest are displaced 3-30 px)")
    animal.add_argument("--markers", default="", metavar="NAMES",
                        help="comma-separated model markers to observe and paint "
                             "(default all)")
    p.add_argument("--realistic-images", action="store_true",
                   help="images like a high-speed camera's: lit textured background, 12-bit "
                        "shot and read noise, motion blur over a 180-degree shutter, markers "
                        "of varying size and contrast")
    p.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _simulate(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    from batbench.sim import FlightConfig, RenderConfig, SimulationConfig, simulate

    flight = replace(FlightConfig(), fps=args.fps, frequency=args.frequency, speed=args.speed,
                     manoeuvres=tuple(dict.fromkeys(args.manoeuvre)))
    markers = tuple(m.strip() for m in args.markers.split(",") if m.strip())
    render = RenderConfig.realistic() if args.realistic_images else RenderConfig()
    config = SimulationConfig(n_frames=args.frames, n_camera=args.cameras,
                              size=tuple(args.size), seed=args.seed,
                              distortion=args.distortion, flight=flight, video=args.video,
                              vary=not args.no_vary, animal_scale=args.animal_scale,
                              render=render,
                              bone_length_sd=args.bone_length_sd,
                              marker_offset_sd=args.marker_offset_sd,
                              marker_drift_sd=args.marker_drift_sd,
                              marker_drift_time=args.marker_drift_time,
                              calibration_error=args.calibration_error,
                              outlier_rate=args.outlier_rate,
                              outlier_swap_fraction=args.outlier_swap_fraction,
                              markers=markers)
    start = time.perf_counter()
    out = simulate(args.out, config, overwrite=args.overwrite, progress=not args.quiet)
    elapsed = time.perf_counter() - start
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out} ({args.frames} frames x {args.cameras} cameras, "
          f"{size / 1e6:.1f} MB) in {elapsed:.1f} s")
    return 0


# ------------------------------------------------------------------------------ track
def _track_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequence", nargs="?", metavar="SEQUENCE",
                   help="sequence folder (or use --points/--calibration)")
    p.add_argument("--out", required=True, metavar="RESULT.nc", help="track file to write")
    p.add_argument("--mode", choices=("auto", "images", "markers"), default="auto",
                   help="images: track from the frames; markers: from observations.nc; "
                        "auto: images when the sequence has frames (default)")
    p.add_argument("--smooth", action="store_true", help="write the RTS-smoothed track")
    p.add_argument("--cross-cov", action="store_true",
                   help="with --smooth: also store the smoother's lag-one cross-covariance "
                        "(as large again as the covariances; wingbeat frequencies then get "
                        "their sigma from three frames' poses jointly)")
    p.add_argument("--start", type=int, metavar="F", help="first frame (initialised there)")
    p.add_argument("--stop", type=int, metavar="F", help="stop before this frame")
    p.add_argument("--points", metavar="XYPTS.csv", help="DLTdv digitised points")
    p.add_argument("--dlc", nargs="+", metavar="CAM.h5",
                   help="DeepLabCut (.h5/.csv) or SLEAP (.slp/analysis .h5) predictions, one "
                        "file per camera in the calibration's camera order")
    p.add_argument("--likelihood-threshold", type=float, default=0.6, metavar="P",
                   help="with --dlc: points below this likelihood are missing (default 0.6)")
    p.add_argument("--individual", metavar="NAME",
                   help="with --dlc: the animal to track in multi-animal DeepLabCut/SLEAP files "
                        "(its name in the files: DLC individual, SLEAP track)")
    p.add_argument("--calibration", metavar="CALIBRATION",
                   help="the cameras, for --points or --dlc: any calibration, recognised by "
                        "content: calibration.toml (aniposelib/Pose2Sim), OpenCV YAML/XML, "
                        "Argus *-dlt-coefficients.csv or easyWand/DLTdv DLT (+ --profile or "
                        "--size)")
    p.add_argument("--profile", metavar="PROFILE.txt", help="easyWand camera profile")
    p.add_argument("--marker-map", metavar="MAP.toml", help="landmark -> model marker names")
    p.add_argument("--fps", type=float, metavar="F", help="frame rate of the points file")
    p.add_argument("--origin", choices=("bottom-left", "top-left"), default="bottom-left",
                   help="pixel origin of the points and coefficients (DLTdv 5-7: bottom-left, "
                        "DLTdv8: top-left); first pixel centre 1")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"),
                   help="image size when no profile gives it")
    p.add_argument("--xyzpts", metavar="XYZPTS.csv",
                   help="also export the markers' 3D positions as a DLTdv xyzpts.csv")
    p.add_argument("--allow-unobserved", action="store_true",
                   help="initialise even when the clicks leave some joints undetermined "
                        "(they keep the prior)")
    p.add_argument("--model", default="bat52", help="articulated model (default bat52)")
    p.add_argument("--animal", metavar="ANIMAL.toml",
                   help="bone lengths and marker offsets of this bat, from an earlier track "
                        "(RESULT.animal.toml); default: estimate them from this recording")
    p.add_argument("--no-personalise", action="store_true",
                   help="use the model's own bone lengths and marker positions")
    p.add_argument("--refine-calibration", action="store_true",
                   help="refine the cameras from the recording while personalising, track "
                        "through the refined rig and write it as RESULT.calibration.toml "
                        "(truer joint angles under a calibration pixels off; the 3D leaves "
                        "your own triangulation by about the calibration's error)")
    p.add_argument("--prior", metavar="PRIOR.toml",
                   help="motion prior from your own flights (`batbench prior estimate`) "
                        "instead of the model's shipped one")
    p.add_argument("--force", action="store_true",
                   help="replace an --out/--xyzpts file that batbench did not write, and go on "
                        "past an initial fit at its bound or with residuals over 5 sigma (the "
                        "warning is recorded in the track)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _check_track_outputs(args: argparse.Namespace) -> None:
    """Refuse unusable output paths before any tracking (issue 15: no work thrown away)."""
    from pathlib import Path

    from batbench.io.files import check_output_path

    inputs = [args.sequence, args.points, args.calibration, args.profile, args.marker_map,
              args.animal, getattr(args, "prior", None), *(getattr(args, "dlc", None) or [])]
    check_output_path(args.out, inputs=inputs, force=args.force, batbench_suffixes=(".nc",),
                      what="--out")
    if args.xyzpts:
        if Path(args.xyzpts).expanduser().resolve() == Path(args.out).expanduser().resolve():
            from batbench.errors import OutputError

            raise OutputError(f"--xyzpts {args.xyzpts} is the same file as --out")
        check_output_path(args.xyzpts, inputs=inputs, force=args.force,
                          batbench_suffixes=(".csv",), what="--xyzpts")


def _track(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from batbench.errors import InputError
    from batbench.model import load
    from batbench.tracker import Tracker, TrackerConfig

    _check_track_outputs(args)
    if args.cross_cov and not args.smooth:
        raise InputError("--cross-cov is the smoother's: give --smooth as well")
    model = load(args.model)
    config = TrackerConfig(allow_unobserved=args.allow_unobserved, prior=args.prior,
                           refine_calibration=args.refine_calibration)
    if args.individual is not None and not args.dlc:
        raise InputError("--individual picks an animal in --dlc files; there are none")
    if args.dlc:
        tracker = _markerless_tracker(args, model, config)
    elif args.points:
        if args.sequence:
            raise InputError("give either a SEQUENCE folder or --points, not both")
        if not args.calibration:
            raise InputError("--points needs --calibration (DLT coefficients, "
                             "calibration.toml, OpenCV YAML/XML or Argus DLT)")
        if args.fps is None:
            raise InputError("--points needs --fps: a DLTdv points file does not store the "
                             "frame rate, and the motion model needs it (e.g. --fps 500)")
        from batbench.io import load_dltdv_recording

        rec = load_dltdv_recording(args.points, args.calibration, profile=args.profile,
                                   marker_map=args.marker_map, fps=args.fps, origin=args.origin,
                                   size=args.size, valid_markers=model.marker_names,
                                   segments=model.segment_labels)
        attrs = rec.observations.attrs
        print(f"calibration {Path(args.calibration).name}: "
              f"{attrs.get('calibration_format', 'easywand-dlt')}, {len(rec.rig)} cameras; "
              f"points read as {attrs['pixel_convention_of_file']}"
              + (f"; calibration pixels as {attrs['calibration_pixel_convention']}"
                 if "calibration_pixel_convention" in attrs else ""))
        if rec.custom_markers:
            model = model.with_custom_markers(rec.model_custom_markers)
        n_mapped = rec.observations.sizes["marker"]
        config = replace(config, min_markers_init=min(config.min_markers_init, n_mapped))
        tracker = Tracker(model=model, config=config, rig=rec.rig,
                          observations=rec.observations, fps=rec.observations.attrs["fps"],
                          title=f"batbench track of {args.points}", animal=args.animal,
                          personalise=False if args.no_personalise else "auto")
    elif args.sequence:
        from batbench.io import open_sequence

        seq = open_sequence(args.sequence)
        mode = args.mode
        if mode == "auto":
            mode = "images" if seq.has_frames else "markers"
        evidence = None
        if mode == "images":
            from batbench.tracker.images import ImageEvidence

            evidence = ImageEvidence()
        elif seq.observations is None:
            raise InputError(f"{args.sequence}: --mode markers needs observations.nc")
        tracker = Tracker(seq, model=model, config=config, evidence=evidence, animal=args.animal,
                          personalise=False if args.no_personalise or mode == "images"
                          else "auto")
    else:
        raise InputError("give a SEQUENCE folder, --points and --calibration, or --dlc and "
                         "--calibration")
    for message in tracker.messages:
        print(message)
    n_before = len(tracker.messages)
    fit = tracker.initialize(frame=args.start)
    for message in tracker.messages[n_before:]:
        print(message)
    print(f"initialised at frame {tracker.frame}: scale {fit.scale:.3f}, click residual "
          f"{fit.rms_whitened:.2f} sigma (rms)")
    if fit.unobserved:
        print("  left to the prior at the start (the clicks do not determine them): "
              + ", ".join(fit.unobserved))
    if fit.weak:
        print("  loosely determined at the start (std > 10 degrees): " + ", ".join(fit.weak))
    from batbench.tracker import validate

    fit_warnings = validate.initial_fit_warnings(fit)
    if fit_warnings and not args.force:      # fail before the tracking, not after
        validate.raise_or_record(tracker.ds, fit_warnings, force=False)
    n_before = len(tracker.messages)
    tracker.run(stop=args.stop, progress=not args.quiet)
    for message in tracker.messages[n_before:]:
        if "before the start" in message:
            print(message)
    ds = tracker.ds
    if args.smooth:
        ds = tracker.smooth(cross_cov=args.cross_cov)
    quality = fit_warnings + validate.track_warnings(ds, tracker.data_points)
    validate.raise_or_record(ds, quality, force=args.force)
    gaps = validate.record_gaps(ds)
    for warning in quality:
        print(f"warning: {warning}")
    if tracker.personalisation is not None or args.animal:
        # the animal is known; the skin's slow sliding about it is followed in 3D as well
        ds = tracker.follow_skin(ds)
        from batbench.io import save_track

        save_track(ds, args.out)
    else:
        tracker.save(args.out, smoothed=args.smooth)
    if tracker.personalisation is not None:
        from batbench.io import write_animal

        p = tracker.personalisation
        source = args.points or args.sequence or args.dlc[0]
        animal = write_animal(Path(args.out).with_suffix(".animal.toml"), p.model,
                              lengths_std=p.lengths_std, offsets_std=p.offsets_std,
                              note=f"personalised from {source}")
        print(f"wrote {animal} (reuse it for this bat's other flights with --animal)")
        if p.rig is not None:
            from batbench.io.calibration import write_calibration

            refined = Path(args.out).with_suffix(".calibration.toml")
            write_calibration(p.rig, refined, metadata={
                "note": f"refined by batbench track from {source} (the track is through it)"})
            print(f"wrote {refined} (the calibration as this recording refined it)")
    tracked = int(ds["q"].notnull().all("dof").sum())
    print(f"wrote {args.out}: {tracked} frames tracked, {int(ds['diverged'].sum())} flagged, "
          f"mean NIS per measurement {float((ds['nis'] / ds['n_measurements']).mean()):.2f}")
    print(f"  {validate.describe_gaps(gaps)}")
    if args.xyzpts:
        from batbench.io import write_dltdv_xyzpts

        write_dltdv_xyzpts(args.xyzpts, list(ds["marker"].values),
                           ds["marker_xyz"].transpose("frame", "marker", "xyz_axis").values)
        print(f"wrote {args.xyzpts}")
    return 0


def _markerless_tracker(args: argparse.Namespace, model, config):
    """The Tracker of ``batbench track --dlc ...`` (markers mode on DLC/SLEAP predictions)."""
    from dataclasses import replace

    from batbench.errors import InputError
    from batbench.io.calibration_formats import read_any_calibration
    from batbench.io.markerless import load_markerless_recording
    from batbench.tracker import Tracker

    if args.sequence or args.points:
        raise InputError("give either --dlc files, --points or a SEQUENCE folder, not several")
    if not args.calibration:
        raise InputError("--dlc needs --calibration (the cameras, in the files' order)")
    cal = read_any_calibration(args.calibration, profile=args.profile, size=args.size)
    print(f"calibration {cal.path.name}: {cal.format}, {len(cal.rig)} cameras, pixels read as "
          f"{cal.pixel_convention}")
    rec = load_markerless_recording(args.dlc, cal.rig, marker_map=args.marker_map, fps=args.fps,
                                    threshold=args.likelihood_threshold,
                                    individual=args.individual,
                                    valid_markers=model.marker_names,
                                    segments=model.segment_labels)
    sm = rec.sigma_map
    print("likelihood -> sigma from the reprojection residuals: " + ", ".join(
        f"{lk:.2f}: {s:.2f} px" for lk, s in zip(sm.likelihood, sm.sigma, strict=True)))
    if rec.custom_markers:
        model = model.with_custom_markers(rec.model_custom_markers)
    n_mapped = rec.observations.sizes["marker"]
    config = replace(config, min_markers_init=min(config.min_markers_init, n_mapped))
    return Tracker(model=model, config=config, rig=rec.rig, observations=rec.observations,
                   fps=rec.observations.attrs["fps"],
                   title=f"batbench track of {' '.join(args.dlc)}",
                   animal=args.animal, personalise=False if args.no_personalise else "auto")


# ------------------------------------------------------------------------------ info
def _info_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.nc", help="a track, observations or truth file")


def _info(args: argparse.Namespace) -> int:
    from pathlib import Path

    import xarray as xr

    from batbench.errors import FormatError

    path = Path(args.file)
    if not path.exists():
        raise FormatError(f"{path}: no such file")
    try:
        ds = xr.open_dataset(path)
    except (OSError, ValueError, RuntimeError) as exc:    # HDF errors
        raise FormatError(f"{path}: not a readable NetCDF file ({exc})") from None
    with ds:
        a = ds.attrs
        print(f"{path}: {a.get('title', '(no title)')}")
        print(f"  model {a.get('model', '?')}, {a.get('fps', '?')} frames/s, created "
              f"{a.get('created', '?')}, batbench {a.get('batbench_version', '?')}")
        print("  dimensions: " + ", ".join(f"{k}={v}" for k, v in ds.sizes.items()))
        if "camera" in ds.coords:
            print("  cameras: " + ", ".join(map(str, ds["camera"].values)))
        if "q" in ds and "nis" in ds:
            tracked = ds["q"].notnull().all("dof")
            print(f"  tracked frames: {int(tracked.sum())} of {ds.sizes['frame']}"
                  f" ({'smoothed' if a.get('smoothed', 0) else 'filtered'})")
            ratio = ds["nis"] / ds["n_measurements"]
            print(f"  mean NIS per measurement {float(ratio.mean()):.2f} (1 = consistent); "
                  f"frames flagged as diverged: {int(ds['diverged'].sum())}")
            from batbench.tracker.validate import describe_gaps, measurement_gaps

            print(f"  {describe_gaps(measurement_gaps(ds))}")
            if ds.attrs.get("warnings"):
                print("  warnings: " + ds.attrs["warnings"].replace("\n", "; "))
            if "correction" in ds.sizes:
                print(f"  user corrections: {ds.sizes['correction']}")
            if "joint_angle_std" in ds:
                std = ds["joint_angle_std"].where(tracked).median()
                print(f"  median joint-angle standard deviation {float(std):.2f} degree")
        elif "uv" in ds:
            seen = ds["uv"].notnull().all("uv_axis")
            print(f"  2D points: {int(seen.sum())} of {seen.size} marker views present")
        print("  variables: " + ", ".join(ds.data_vars))
    return 0


# ------------------------------------------------------------------------------ export
def _export_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("track", metavar="RESULT.nc", help="a track written by batbench track")
    p.add_argument("--to", required=True,
                   choices=("c3d", "trc", "anipose-csv", "movement", "dltdv"),
                   help="c3d (ezc3d; markers in mm with residuals, joint angles as angle "
                        "points), trc (OpenSim), anipose-csv (points + OUT_angles.csv), "
                        "movement (a movement poses dataset as NetCDF), dltdv (xyzpts.csv)")
    p.add_argument("out", metavar="OUT", help="file to write")


def _export(args: argparse.Namespace) -> int:
    from batbench.io import open_track
    from batbench.io.export import export_track

    for path in export_track(open_track(args.track), args.to, args.out):
        print(f"wrote {path}")
    return 0


# ------------------------------------------------------------------------------ demo
def _demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_output", metavar="DIR",
                   help="output folder (default demo_output)")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="track only the first N frames (a quick look; default all 240)")
    p.add_argument("--sample", default=None, metavar="DIR",
                   help="another simulated sequence folder instead of the bundled sample")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _demo(args: argparse.Namespace) -> int:
    from batbench.demo import run_demo

    run_demo(args.out, sample=args.sample, frames=args.frames, progress=not args.quiet)
    return 0


# ------------------------------------------------------------------------------ prior
def _prior_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="prior_command", metavar="ACTION", required=True)
    e = sub.add_parser("estimate", help="estimate a motion prior from tracked flights",
                       description="Estimate the process noise (with the correlation within "
                                   "each limb) and the pose prior from tracked flights, with "
                                   "the estimators of the shipped prior; use smoothed tracks.")
    e.add_argument("tracks", nargs="+", metavar="TRACK.nc", help="tracks of one model and fps")
    e.add_argument("--out", required=True, metavar="PRIOR.toml", help="prior file to write")
    e.add_argument("--margin", type=float, default=2.0,
                   help="factor on the process noise (default 2)")
    e.add_argument("--shrinkage", type=float, default=0.3,
                   help="shrinkage of the limb correlation towards independence (default 0.3)")
    e.add_argument("--pose-margin", type=float, default=1.5,
                   help="factor on the pose prior's spreads (default 1.5)")


def _prior(args: argparse.Namespace) -> int:
    from batbench.tracker.prior import estimate_prior_from_tracks

    prior = estimate_prior_from_tracks(args.tracks, margin=args.margin,
                                       shrinkage=args.shrinkage, pose_margin=args.pose_margin)
    prior.write(args.out)
    print(f"wrote {args.out}: process noise of {len(prior.process_noise.per_dof)} entries, "
          f"{len(prior.process_noise.correlation)} within-limb correlations, pose prior of "
          f"{len(prior.pose_prior.per_dof)} joints, from {len(args.tracks)} tracks "
          f"(use it with `batbench track --prior {args.out}`)")
    return 0


# ------------------------------------------------------------------------------ batch
def _batch_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("flights", metavar="MANIFEST.toml|GLOB",
                   help="a manifest of [[flight]] tables, or a quoted glob of sequence folders")
    p.add_argument("--out", required=True, metavar="DIR", help="folder of the results")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="worker processes of the local Dask cluster (default 2; 0: serially "
                        "in this process)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="address of a running Dask scheduler instead of a local cluster")
    p.add_argument("--mode", choices=("auto", "images", "markers"),
                   help="with a glob: the track mode of every flight")
    p.add_argument("--smooth", action="store_true", help="with a glob: smooth every flight")
    p.add_argument("--options", metavar="'TRACK OPTIONS'",
                   help="with a glob: more `batbench track` options for every flight, quoted "
                        "(e.g. '--no-personalise --model bat52')")
    p.add_argument("--no-resume", action="store_true",
                   help="track every flight again, even those already finished in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _batch(args: argparse.Namespace) -> int:
    from batbench.batch import command_line

    return command_line(args)


# ------------------------------------------------------------------------------ the table
COMMANDS: tuple[Command, ...] = (
    Command("demo", "track the bundled sample from pixels, write result.nc + plots, print "
            "accuracy", _demo_arguments, _demo,
            description="Track the bundled simulated flight (data_samples/sample_flight) from "
                        "its frames, initialised from its frame-0 clicks: optical flow fused "
                        "with the Kalman prediction, Harris corners, SR-UKF, RTS smoothing. "
                        "Writes result.nc, result_smoothed.nc and PNG pictures (joint angles "
                        "with 2-sigma bands against the truth, an image overlay, the 3D bat, "
                        "accuracy and calibration) and prints an accuracy table."),
    Command("simulate", "simulate a flight and write a sequence folder",
            _simulate_arguments, _simulate,
            description="Simulate a bat flight (bat52, flapping forward flight), render it in "
                        "a camera rig and write a sequence folder: sequence.toml, "
                        "calibration.toml, lossless frames (PNG folders or FFV1 videos), "
                        "truth.nc and observations.nc."),
    Command("track", "track a sequence or a DLTdv recording, write a NetCDF track",
            _track_arguments, _track,
            description="Track the articulated model through a sequence folder (from its "
                        "frames or its observations.nc) or through DLTdv points with DLT "
                        "coefficients (and an easyWand profile and a marker map), and write "
                        "the track as NetCDF (CF attributes; plain xarray opens it)."),
    Command("info", "summarise a batbench NetCDF file", _info_arguments, _info),
    Command("export", "export a track to C3D, TRC, Anipose CSV, movement or DLTdv",
            _export_arguments, _export,
            description="Export a batbench track (RESULT.nc) to the formats other tools read: "
                        "C3D (Visual3D, OpenSim, Mokka), OpenSim TRC, an Anipose-style CSV, a "
                        "movement poses dataset (NetCDF) or a DLTdv xyzpts.csv."),
    Command("prior", "estimate a motion prior from your own tracked flights",
            _prior_arguments, _prior),
    Command("batch", "track many flights on a Dask cluster", _batch_arguments, _batch,
            description="Track every flight of a manifest (TOML [[flight]] tables: a name and "
                        "a sequence folder, or the inputs of `batbench track --points`) or of "
                        "a glob of sequence folders, each as one task on a Dask cluster; "
                        "write DIR/<name>.nc (the file `batbench track` writes) atomically as "
                        "each finishes, skip flights already finished, and print a summary."),
)


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    """The ``batbench`` argument parser with one sub-parser per :class:`Command`."""
    from batbench import __version__

    parser = argparse.ArgumentParser(
        prog="batbench",
        description="3D articulated flight kinematics of bats from synchronised cameras.")
    parser.add_argument("--version", action="version", version=f"batbench {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an unexpected error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in commands:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_command=cmd)
    return parser


def run_command(argv) -> int:
    """Run one ``batbench`` command line in this process, letting every exception through.

    For scripts and tests that want the named error itself rather than :func:`main`'s exit
    code and message; no signal handlers are installed.

    Parameters
    ----------
    argv : list of str
        The arguments after ``batbench``, e.g. ``["prior", "estimate", "a.nc", "--out",
        "p.toml"]``.

    Returns
    -------
    int
        The command's exit code (0 on success).
    """
    args = build_parser().parse_args(argv)
    return int(args._command.run(args) or 0)


def main(argv=None) -> int:
    """Entry point of the ``batbench`` console script; returns the exit code.

    0 success; 2 a user-caused error (a named :class:`~batbench.errors.BatbenchError`, its
    message printed without traceback); 3 an unexpected error (a bug: a short message and where
    to report it; ``--debug`` shows the traceback); 130 Ctrl-C; 143 SIGTERM.
    """
    import signal

    from batbench.errors import BatbenchError

    parser = build_parser()
    args = parser.parse_args(argv)
    cmd: Command = args._command
    previous = None
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        # SIGTERM unwinds like Ctrl-C: ``finally`` blocks remove temporary files
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(cmd.run(args) or 0)
    except BatbenchError as exc:
        print(f"batbench {cmd.name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"batbench {cmd.name}: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        print(f"batbench {cmd.name}: terminated", file=sys.stderr)
        return 143
    except Exception as exc:
        if args.debug:
            raise
        print(f"batbench {cmd.name}: unexpected error: {type(exc).__name__}: {exc}\n"
              f"This is a bug in batbench, not in your data. Please report it at {REPORT_URL} "
              f"with the command line and the output of `batbench --debug {cmd.name} ...`.",
              file=sys.stderr)
        return 3
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that cleanup runs (exit code 143)."""


def _terminate(signum, frame):
    raise _Terminated


if __name__ == "__main__":
    sys.exit(main())
