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

* **The lab's own reference** (every run, beside the true 3D): DLTdv's least-squares
  triangulation (:func:`batbench.cameras.dlt_triangulate`) with the coefficients written, of
  every 2D point before any was hidden (after occlusion, noise and mis-clicks). A lab's 3D is
  that, so it shares the calibration's and the clicks' errors; an independent check's
  reference points are most likely it. It exists where two or more cameras saw the marker;
  scores against it (``vs_lab``) use its own hidden points (``hidden_points`` with it).

Lab-like recordings (``--lab``; each part can be set alone, the defaults are today's proxy)
--------------------------------------------------------------------------------------------
* ``--marker-set issue`` (Brown): only :data:`ISSUE_LANDMARKS`, one wing's shoulder, elbow,
  wrist, wingtip and 5th-digit tip, the ankle, the sternum and a lumbar (dorsal midline) point,
  the last two as custom markers: the independent check's kind of marker set (no knee, no
  inner digit joints, no body marker of the model). Not implied by ``--lab``.
* **Occlusion by the wing** (``--occlusion-deg``, :func:`facing_visibility`): every marker is
  on one side of the wing (the plane of shoulder, wrist and wingtip, turning with the
  wingbeat) or of the trunk (:data:`SURFACES`); a camera sees it from that side, or from the
  other side up to ``--occlusion-deg`` past edge-on. So each camera loses markers at some
  phases of every wingbeat, as in a wind tunnel, and a lab has fewer points in three or four
  views. The angle (:data:`LAB_OCCLUSION_DEG`) is tuned only so that per-frame triangulation
  recovers about 80% of the hidden points (the check's 79-81%), against the lab's reference.
  Occluded points are missing before the hiding (as a lab's unclicked frames).
* **Lenses and a wand calibration** (``--distortion K1``, :func:`lab_dlt`): the cameras that
  project have radial (and slight tangential) distortion; the DLT written is each camera's
  11-parameter DLT fitted to a wand waved through the flight volume (400 positions, 0.5 px),
  as easyWand's DLT export: it cannot hold the distortion, so it leaves residuals that grow
  towards the image corners. ``k1`` (:data:`LAB_K1`, each camera 0.8-1.2 times it) is tuned
  only so that those residuals on the wand come out at the check's 1-2 px median and ~5 px
  p95; DLTdv's residuals (``dltres``) of the flight's clicks are reported too. The images stay
  1024 x 1024 px (``--image-size``): what sets the millimetres is the pixel scale, and with
  the check's 2560 x 1600 px framing this flight, per-frame triangulation would agree with
  the lab's to 0.2 mm, where the issue reports about 1 mm (here: 0.3-0.6 mm).
* **A slower camera** (``--frame-step K``, Brown): every K-th frame, tracked at ``--fps``
  divided by K; hidden runs are still 5-30 frames, so they last K times longer. The check's
  700 frames/s give about 70 frames a wingbeat; ``--frame-step 2`` gives about 50.
* **Human digitising** (``--noise-px``, ``--misclick-rate``): 1 px Gaussian noise per axis and
  2% of the clicks moved 3-20 px in a random direction (:func:`misclick`).
* Random streams: the lenses, the wand and the mis-clicks are drawn from two further streams
  spawned after the first four, so today's proxy is drawn exactly as before.

A tracker run that exits non-zero (or times out) gives a failure row with its last error line;
the triangulation rows are scored regardless.

Usage: ``python benchmarks/real_data.py [--flights 1 2 3 4] [--seeds 0] [--frames N] [--fast]
[--frame-step K] [--parts brown starling control] [--no-smooth]
[--track-args "--allow-unobserved"] [--keep DIR]
[--calibration-error PX] [--marker-set issue] [--lab] [--occlusion-deg DEG] [--distortion K1]
[--noise-px PX] [--misclick-rate F] [--json]``
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

import batbench
from batbench.cameras import (
    CameraRig,
    camera_to_dlt,
    dlt_project,
    dlt_triangulate,
    fit_dlt,
    pixels_from_opencv,
    triangulate,
)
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
from batbench.sim import corridor_rig, fit_focal, perturb_rig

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

#: the issue's marker set as far as the Brown files have it: one wing's shoulder, elbow, wrist,
#: wingtip (d3 tip) and 5th-digit tip, the ankle, and the sternum and a dorsal midline (lumbar)
#: point as custom markers; no knee, no inner digit joints, no model body marker
ISSUE_LANDMARKS = ("shdR", "elbR", "wstR", "t3R", "t5R", "ankR", "str", "lmb")

#: the surface each landmark is painted on, for the occlusion rule (:func:`facing_visibility`):
#: ("wing", +1) the wing's dorsal side, ("wing", -1) its ventral side (the leg hangs below the
#: membrane it spans), ("body", +1) the back, ("body", -1) the chest
SURFACES = {
    "shdR": ("wing", 1), "elbR": ("wing", 1), "wstR": ("wing", 1), "t3R": ("wing", 1),
    "t4R": ("wing", 1), "mcp5R": ("wing", 1), "ip5R": ("wing", 1), "t5R": ("wing", 1),
    "kneeR": ("wing", -1), "ankR": ("wing", -1), "str": ("body", -1), "lmb": ("body", 1),
}

#: lab-like conditions (``--lab``): the occlusion angle, tuned only so that per-frame
#: triangulation recovers ~80% of the hidden points (as on the independent check's flights)
LAB_OCCLUSION_DEG = 47.0
#: lab-like conditions: radial distortion k1 of the lenses (each camera 0.8-1.2 times it), tuned
#: only so that the DLT fitted to the wand has 1-2 px median and ~5 px p95 residuals
LAB_K1 = -1.0
LAB_NOISE_PX = 1.0            # human digitising, px (Gaussian, per axis)
LAB_MISCLICK_RATE = 0.02      # fraction of the 2D clicks that are mis-clicks
LAB_MISCLICK_PX = (3.0, 20.0)  # a mis-click's distance from the marker, px (uniform)
LAB_WAND_POINTS = 400         # wand positions of the calibration
LAB_WAND_NOISE_PX = 0.5       # the wand's ends are auto-tracked: finer than the clicks
LAB_IMAGE_SIZE = IMAGE_SIZE    # see the protocol: the pixel scale, not the sensor, matters


@dataclass(frozen=True)
class LabConditions:
    """What makes the proxy like a real lab's recording (``--lab``; the module's protocol).

    Attributes
    ----------
    noise_px : float
        Gaussian digitising noise, px per axis.
    misclick_rate : float
        Fraction of the 2D clicks moved by a mis-click.
    misclick_px : (float, float)
        A mis-click's distance from the marker, px, uniform between the two.
    occlusion_deg : float or None
        The occlusion rule's angle (:func:`facing_visibility`); None: no occlusion.
    distortion_k1 : float
        Radial distortion of the lenses that project (0: none, and the DLT written is the
        rig's own); otherwise the DLT written is the one fitted to a wand (:func:`lab_dlt`).
    wand_points : int
    wand_noise_px : float
    image_size : (int, int)
        The cameras' images, px (each camera framing the whole flight).
    """

    noise_px: float = LAB_NOISE_PX
    misclick_rate: float = LAB_MISCLICK_RATE
    misclick_px: tuple = LAB_MISCLICK_PX
    occlusion_deg: float | None = LAB_OCCLUSION_DEG
    distortion_k1: float = LAB_K1
    wand_points: int = LAB_WAND_POINTS
    wand_noise_px: float = LAB_WAND_NOISE_PX
    image_size: tuple = LAB_IMAGE_SIZE


#: today's proxy: 0.7 px noise, no mis-click, no occlusion, the rig's exact DLT
KIND = LabConditions(noise_px=NOISE_PX, misclick_rate=0.0, occlusion_deg=None, distortion_k1=0.0,
                     image_size=IMAGE_SIZE)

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


def _fill_frames(series):
    """Linear interpolation of a ``(n_frame, k)`` series over its NaN frames (ends held)."""
    out = np.array(series, dtype=float)
    frames = np.arange(len(out))
    ok = np.isfinite(out).all(axis=1)
    if not ok.any():
        return out
    for a in range(out.shape[1]):
        out[:, a] = np.interp(frames, frames[ok], out[ok, a])
    return out


def facing_visibility(xyz, names, centres, *, angle_deg, surfaces=None):
    """Which camera sees which marker at which frame, by the surface the marker is on.

    A marker is painted on one side of a surface (:data:`SURFACES`): of the wing, whose plane
    is spanned by the shoulder, the wrist and the wingtip (``shdR``, ``wstR``, ``t3R``) and
    turns with the wingbeat, or of the trunk, whose dorsal normal is taken as the world's up
    (level flight in a wind tunnel). A camera sees it when it looks at that side, or at the
    other side at most ``angle_deg`` from edge-on (a marker has thickness, sits on a bone that
    stands off the membrane, on an edge): with ``d`` the unit direction from the marker to
    the camera and ``n`` the side's outward normal, visible iff ``d . n > -sin(angle_deg)``.
    So the wing hides its own markers from the cameras on its other side at some phases of
    each wingbeat, camera by camera, as in a wind tunnel.

    Parameters
    ----------
    xyz : (n_frame, n_marker, 3) array_like
        The markers, metres (NaN where missing; the wing plane is interpolated over them).
    names : sequence of str
        Landmark names; those without a surface are always visible.
    centres : (n_camera, 3) array_like
        The cameras' optical centres, metres.
    angle_deg : float
        How far past edge-on a camera still sees a marker, degrees (90: always).
    surfaces : dict, optional
        Landmark -> (surface, side); default :data:`SURFACES`.

    Returns
    -------
    (n_frame, n_camera, n_marker) ndarray of bool

    Examples
    --------
    >>> xyz = np.zeros((1, 4, 3))
    >>> xyz[0, :, :] = [[0, 0, 0], [0.1, -0.1, 0], [0, -0.2, 0], [0, 0, 0]]  # a level wing
    >>> above_below = np.array([[0, 0, 2.0], [0, 0, -2.0]])
    >>> facing_visibility(xyz, ["shdR", "wstR", "t3R", "str"], above_below,
    ...                   angle_deg=10)[0].astype(int).tolist()
    [[1, 1, 1, 0], [0, 0, 0, 1]]
    """
    surfaces = SURFACES if surfaces is None else surfaces
    xyz = np.asarray(xyz, dtype=float)
    centres = np.asarray(centres, dtype=float)
    n_frame, n_marker = xyz.shape[:2]
    visible = np.ones((n_frame, len(centres), n_marker), bool)
    normals = {"body": np.broadcast_to([0.0, 0.0, 1.0], (n_frame, 3))}
    if all(n in names for n in ("shdR", "wstR", "t3R")):
        shd, wst, tip = (xyz[:, names.index(n)] for n in ("shdR", "wstR", "t3R"))
        wing = _fill_frames(np.cross(tip - shd, wst - shd))
        wing /= np.linalg.norm(wing, axis=1, keepdims=True)
        # the dorsal side is the one facing up over the flight (either wing's cross product)
        normals["wing"] = wing if np.nanmean(wing[:, 2]) >= 0 else -wing
    direction = centres[None, :, None, :] - xyz[:, None, :, :]
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    threshold = -np.sin(np.radians(angle_deg))
    for k, name in enumerate(names):
        surface, side = surfaces.get(name, (None, 0))
        if surface not in normals:
            continue
        facing = side * np.einsum("fci,fi->fc", direction[:, :, k], normals[surface])
        visible[:, :, k] = ~(facing <= threshold)       # NaN (no marker): left visible
    return visible


def lab_dlt(rig, flight_xyz, *, distortion_k1, rng, wand_points=LAB_WAND_POINTS,
            wand_noise_px=LAB_WAND_NOISE_PX):
    """A distorting rig and the DLT a wand calibration of it exports, as easyWand does.

    Each camera gets radial distortion ``k1`` (0.8-1.2 times ``distortion_k1``, with ``k2``
    of ``-k1 / 4`` and tangential terms of ``|k1|`` 5e-4), its focal length refitted so the whole
    flight stays in view. A wand is waved through the flight volume (its bounding box grown by
    10% per side): ``wand_points`` positions, projected through the distorting lenses with
    ``wand_noise_px`` of noise, and each camera's 11-parameter DLT fitted to the ones it sees
    (:func:`batbench.cameras.fit_dlt`). The DLT cannot hold the distortion: its residuals on
    the wand are what easyWand reports of such a calibration.

    Parameters
    ----------
    rig : CameraRig
        Undistorted cameras (:func:`batbench.sim.corridor_rig`).
    flight_xyz : (..., 3) array_like
        The flight's markers, metres, to frame.
    distortion_k1 : float
    rng : numpy.random.Generator
    wand_points : int, keyword-only
    wand_noise_px : float, keyword-only

    Returns
    -------
    rig : CameraRig
        The distorting cameras that project the flight.
    coefs : (n_camera, 11) ndarray
        The DLT fitted, DLTdv8's pixels (top-left, first pixel centre 1).
    residual_px : (n,) ndarray
        The DLT's reprojection residuals on the wand, px (every camera's).
    """
    points = np.asarray(flight_xyz, dtype=float).reshape(-1, 3)
    points = points[np.isfinite(points).all(1)]
    cameras = []
    for cam in rig:
        k1 = distortion_k1 * rng.uniform(0.8, 1.2)
        dist = np.array([k1, -0.25 * k1, *(abs(k1) * rng.normal(0.0, 5e-4, size=2))])
        cameras.append(fit_focal(cam.replace(dist=dist), points))
    lens = CameraRig(cameras)
    lo, hi = points.min(axis=0), points.max(axis=0)
    grow = 0.1 * (hi - lo)
    wand = rng.uniform(lo - grow, hi + grow, size=(wand_points, 3))
    coefs, residuals = [], []
    for cam in lens:
        uv = cam.project(wand) + rng.normal(scale=wand_noise_px, size=(wand_points, 2))
        seen = cam.in_image(uv) & cam.in_front(wand)
        uv_file = pixels_from_opencv(uv[seen], origin="top-left", index_base=1)
        L = fit_dlt(wand[seen], uv_file)
        coefs.append(L)
        residuals.append(np.linalg.norm(dlt_project(L, wand[seen]) - uv_file, axis=-1))
    return lens, np.stack(coefs), np.concatenate(residuals)


def misclick(uv, rate, distance_px, rng):
    """Move a fraction ``rate`` of the finite 2D points ``(..., 2)`` by a mis-click.

    Each chosen point moves in a uniformly random direction by a distance uniform in
    ``distance_px`` (px): a click on a neighbouring feature or the marker's edge.

    Returns
    -------
    uv : (..., 2) ndarray
        The clicks.
    moved : (...) ndarray of bool
    """
    uv = np.array(uv, dtype=float)
    finite = np.isfinite(uv).all(-1)
    moved = finite & (rng.random(finite.shape) < rate)
    n = int(moved.sum())
    angle = rng.uniform(0.0, 2 * np.pi, n)
    radius = rng.uniform(*distance_px, n)
    uv[moved] += np.stack([np.cos(angle), np.sin(angle)], axis=-1) * radius[:, None]
    return uv, moved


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


def _scores(xyz, reference, masks, names):
    """Coverage and the score on each mask of one method against one reference."""
    return {"coverage": coverage(xyz, reference),
            **{key: score_points(xyz, reference, mask, names) for key, mask in masks.items()}}


def _tracker_rows(run, markers, reference, masks, n_frame, names, *, vs_lab=None):
    """Score a track run on each mask; a failure row when the run failed.

    ``vs_lab``: ``(reference, masks)`` of a second reference (the lab's own triangulation),
    scored under the key ``vs_lab``.
    """
    row = {"status": run.status, "command": run.command, "seconds": round(run.seconds, 1),
           "message": run.message}
    if run.status != "ok":
        return row, None
    xyz, extras, lengths = track_xyz(run.output, markers, n_frame)
    row.update(extras)
    row.update(_scores(xyz, reference, masks, names))
    if vs_lab is not None:
        row["vs_lab"] = _scores(xyz, *vs_lab, names)
    return row, lengths


# ------------------------------------------------------------------------------ brown bat
def brown_flight(flight, seed, *, realdata=REALDATA, frames=None, smooth=True, track_args=(),
                 workdir, timeout=1800.0, calibration_error=0.0, marker_set="default",
                 lab=KIND, frame_step=1):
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
    marker_set : {"default", "issue"}, keyword-only
        "default": every landmark of :data:`BROWN_MAP` the file has (12); "issue": only
        :data:`ISSUE_LANDMARKS` (8), the independent check's kind of marker set.
    lab : LabConditions, keyword-only
        Noise, mis-clicks, occlusion, lenses (default :data:`KIND`, today's proxy).
    frame_step : int, keyword-only
        Keep every ``frame_step``-th frame, as a camera ``frame_step`` times slower would
        film the flight (``--fps`` divided by it; hidden runs stay 5-30 *frames*): 2 gives
        about 50 frames a wingbeat, fewer than the check's 700 frames/s give (about 70).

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
    if marker_set not in ("default", "issue"):
        raise ValueError(f"marker_set must be 'default' or 'issue'; got {marker_set!r}")
    wanted = ISSUE_LANDMARKS if marker_set == "issue" else tuple(BROWN_MAP)
    names = [n for n in wanted if n in table.names]
    reference = np.stack([table[n] for n in names], axis=1)
    if frame_step < 1:
        raise ValueError(f"frame_step must be a positive integer; got {frame_step}")
    reference = reference[::frame_step]
    if frames is not None:
        reference = reference[:frames]
    result = {"flight": flight, "seed": seed, "marker_set": marker_set,
              "frame_step": frame_step}
    result.update(markers_through_rig(
        reference, {n: BROWN_MAP[n] for n in names}, np.random.default_rng([seed, 0, flight]),
        bones=BROWN_BONES, smooth=smooth, track_args=track_args, workdir=workdir,
        timeout=timeout, calibration_error=calibration_error, lab=lab,
        fps=BROWN_FPS / frame_step))
    return result


def markers_through_rig(reference, mapping, rng, *, bones=None, smooth=True, track_args=(),
                        workdir, timeout=1800.0, calibration_error=0.0, lab=KIND,
                        fps=BROWN_FPS):
    """3D markers through a simulated rig, hidden, written as DLTdv files, tracked and scored.

    Parameters
    ----------
    reference : (n_frame, n_marker, 3) array_like
        The 3D markers, metres, batbench axes; NaN where there is none (missing in every view).
    mapping : dict
        Landmark name -> model marker name or custom-marker table, one per marker, in order.
    rng : numpy.random.Generator
        Spawns the rig's variation, the pixel noise and the hiding (and, after those, the
        lab conditions' lenses and wand, occlusion-free mis-clicks).
    bones : dict, optional
        Segment -> (base landmark, tip landmark) whose distances the track's bone lengths are
        compared with.
    lab : LabConditions, keyword-only
        Noise, mis-clicks, occlusion and lens distortion (default :data:`KIND`, today's proxy).
    fps : float, keyword-only
        The frame rate given to ``batbench track``.

    Other parameters are :func:`brown_flight`'s. Returns the rows of one flight; each method is
    scored against the true 3D and (under ``vs_lab``) against the lab's own triangulation.
    """
    names = list(mapping)
    reference = np.asarray(reference, dtype=float)
    n_frame = len(reference)
    # a fourth stream for the calibration error: the first three are those of spawn(3); the
    # lab conditions' streams come after them, so today's proxy is drawn as it always was
    rng_rig, rng_noise, rng_hide, rng_calibration = rng.spawn(4)
    rng_lens, rng_click = rng.spawn(2)
    rig = corridor_rig(reference, n_camera=4, size=lab.image_size, rng=rng_rig)
    if lab.distortion_k1:
        if calibration_error:
            raise ValueError("--calibration-error perturbs an exact DLT; with lens distortion "
                             "the DLT is the wand's fit already: give one of the two")
        rig, coefs_written, wand_residual = lab_dlt(
            rig, reference, distortion_k1=lab.distortion_k1, rng=rng_lens,
            wand_points=lab.wand_points, wand_noise_px=lab.wand_noise_px)
        calibration_rms = None
    else:
        calibration = perturb_rig(rig, reference, calibration_error, rng=rng_calibration)
        coefs_written = np.stack([camera_to_dlt(c, origin="top-left", index_base=1)
                                  for c in calibration.rig.cameras])
        wand_residual, calibration_rms = None, calibration.rms_px
    uv = rig.project(reference)                                  # (frame, camera, marker, 2)
    if lab.occlusion_deg is not None:
        seen = facing_visibility(reference, names, rig.centers, angle_deg=lab.occlusion_deg)
        uv = np.where(seen[..., None], uv, np.nan)
    uv = uv + rng_noise.normal(scale=lab.noise_px, size=uv.shape)
    moved = np.zeros(uv.shape[:-1], bool)
    if lab.misclick_rate:
        uv, moved = misclick(uv, lab.misclick_rate, lab.misclick_px, rng_click)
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
    write_dlt_coefficients(coefs, coefs_written)
    _write_marker_map(mapfile, mapping)

    # the baseline reads the files back, as the CLI does, and triangulates frame by frame
    rec = load_dltdv_recording(points, coefs, origin="top-left", size=lab.image_size)
    obs = rec.observations["uv"].transpose("frame", "camera", "marker", "uv_axis").values
    tri = triangulate(rec.rig, obs)
    views = np.isfinite(obs).all(-1).sum(axis=1)
    scored = hidden_points(hidden, reference)
    masks = _masks(scored, views, tri)
    # the lab's own reference: its DLT triangulation of every click before any was hidden,
    # which shares the calibration's error and the clicks' (DLTdv's dltres is its residual)
    lab_fit = dlt_triangulate(coefs_written, pixels_from_opencv(uv, origin="top-left",
                                                                index_base=1))
    lab_xyz = lab_fit.xyz
    lab_masks = _masks(hidden_points(hidden, lab_xyz), views, tri)
    n_views_all = available.sum(axis=1)
    result = {
        "frames": n_frame, "markers": names,
        "calibration_error_px": calibration_rms,
        "observations_2d": int(available.sum()), "hidden_2d": int(hidden.sum()),
        "hidden_fraction": float(hidden.sum() / available.sum()),
        "hidden_points": int(scored.sum()), "fully_hidden_points": int(masks["fully_hidden"].sum()),
        "conditions": {
            "noise_px": lab.noise_px, "misclick_rate": lab.misclick_rate,
            "misclicks": int(moved.sum()), "occlusion_deg": lab.occlusion_deg,
            # of the (frame, camera, marker) with a true 3D point, how many the cameras see
            "seen_2d_fraction": float(available.sum() / max(
                np.isfinite(reference).all(-1).sum() * len(rig), 1)),
            "points_with_2_views_fraction": float(
                (n_views_all >= 2).sum() / max(np.isfinite(reference).all(-1).sum(), 1)),
            "distortion_k1": lab.distortion_k1,
            "wand_residual_px": None if wand_residual is None else {
                "median": float(np.median(wand_residual)),
                "p95": float(np.percentile(wand_residual, 95))},
            "dltres_px": {"median": float(np.nanmedian(lab_fit.residual)),
                          "p95": float(np.nanpercentile(lab_fit.residual, 95))},
        },
        "triangulation": {"coverage": coverage(tri, reference),
                          **{k: score_points(tri, reference, m, names) for k, m in masks.items()},
                          "vs_lab": _scores(tri, lab_xyz, lab_masks, names)},
        "lab_reference": {"points": int(np.isfinite(lab_xyz).all(-1).sum()),
                          "hidden_points": int(lab_masks["hidden"].sum()),
                          "fully_hidden_points": int(lab_masks["fully_hidden"].sum()),
                          "error_vs_truth_mm": score_points(
                              lab_xyz, reference, np.isfinite(lab_xyz).all(-1),
                              names)["overall"]},
    }
    markers = [_model_name(mapping[n]) for n in names]
    base = ["--points", points, "--calibration", coefs, "--marker-map", mapfile, "--fps",
            fps, "--origin", "top-left", "--size", *lab.image_size, *track_args]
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
        row, lengths = _tracker_rows(run, markers, reference, masks, n_frame, names,
                                     vs_lab=(lab_xyz, lab_masks))
        if run.status == "ok" and bones:
            row["bone_lengths"] = _bone_rows(lengths, distances, default)
        result[f"tracker_{variant}"] = row
    return result


def control_flight(seed, *, frames=None, smooth=True, track_args=(), workdir, timeout=1800.0,
                   calibration_error=0.0, lab=KIND):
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
        calibration_error=calibration_error, lab=lab))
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
            cond = r.get("conditions")
            if cond:
                wand = cond["wand_residual_px"]
                print(f"  conditions: noise {cond['noise_px']} px, {cond['misclicks']} "
                      f"mis-clicks, occlusion {cond['occlusion_deg']} deg "
                      f"({cond['seen_2d_fraction']:.1%} of 2D seen, "
                      f"{cond['points_with_2_views_fraction']:.1%} of points in >= 2 views), "
                      + (f"DLT on the wand {wand['median']:.2f} / {wand['p95']:.2f} px "
                         "(median / p95), " if wand else "")
                      + f"DLTdv residual {cond['dltres_px']['median']:.2f} / "
                      f"{cond['dltres_px']['p95']:.2f} px")
                lr = r["lab_reference"]
                err = lr["error_vs_truth_mm"]
                print(f"  lab reference: {lr['points']} points ({err['median_mm']:.2f} / "
                      f"{err['p95_mm']:.2f} mm from the truth), {lr['hidden_points']} hidden "
                      f"({lr['fully_hidden_points']} with < 2 views left)")
            methods = [("triangulation", r["triangulation"])] + [
                (k, r[k]) for k in ("tracker_filtered", "tracker_smoothed") if k in r]
            for name, m in methods:
                if m.get("status", "ok") != "ok":
                    print(f"  {name:17s} FAILED ({m['message']})")
                    continue
                for ref, sc in (("truth", m), ("lab", m.get("vs_lab"))):
                    if sc is None:
                        continue
                    print(f"  {name:17s} vs {ref:5s} coverage {sc['coverage']:.1%} | hidden: "
                          f"{_fmt(sc['hidden']['overall'])} | fully hidden: "
                          f"{_fmt(sc['fully_hidden']['overall'])} | hidden where "
                          f"triangulation has them: {_fmt(sc['triangulated']['overall'])}")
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
    parser.add_argument("--frame-step", type=int, default=1, metavar="K",
                        help="Brown: every K-th frame, as a K times slower camera films it")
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
    parser.add_argument("--marker-set", choices=["default", "issue"], default="default",
                        help="brown: issue = only shoulder, elbow, wrist, wingtip, 5th-digit "
                             "tip, ankle, sternum and lumbar (the independent check's kind)")
    parser.add_argument("--lab", action="store_true",
                        help="brown/control: lab-like recording (the protocol): occlusion by "
                             "the wing, lenses with radial distortion and a DLT fitted to a "
                             "wand, 1 px digitising noise, 2%% mis-clicks")
    parser.add_argument("--occlusion-deg", type=float, default=None, metavar="DEG",
                        help=f"the occlusion rule's angle (--lab: {LAB_OCCLUSION_DEG})")
    parser.add_argument("--distortion", type=float, default=None, metavar="K1",
                        help=f"radial distortion k1 of the lenses (--lab: {LAB_K1}; 0: none)")
    parser.add_argument("--noise-px", type=float, default=None, metavar="PX",
                        help=f"digitising noise (default {NOISE_PX}, --lab {LAB_NOISE_PX})")
    parser.add_argument("--misclick-rate", type=float, default=None, metavar="F",
                        help=f"fraction of mis-clicks (--lab: {LAB_MISCLICK_RATE})")
    parser.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("W", "H"),
                        help=f"the cameras' images (default {IMAGE_SIZE[0]} {IMAGE_SIZE[1]}, "
                             f"--lab {LAB_IMAGE_SIZE[0]} {LAB_IMAGE_SIZE[1]})")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    lab = LabConditions() if args.lab else KIND
    overrides = {"occlusion_deg": args.occlusion_deg, "distortion_k1": args.distortion,
                 "noise_px": args.noise_px, "misclick_rate": args.misclick_rate,
                 "image_size": None if args.image_size is None else tuple(args.image_size)}
    lab = replace(lab, **{k: v for k, v in overrides.items() if v is not None})
    if lab.distortion_k1 and args.calibration_error:
        parser.error("--calibration-error perturbs an exact DLT; with --lab or --distortion "
                     "the DLT is fitted to a wand already: give one of the two")
    if args.fast:
        args.flights, args.frames, args.no_smooth = args.flights[:1], args.frames or 150, True
    if not args.realdata.is_dir():
        parser.error(f"{args.realdata} absent: this benchmark needs the shared real data")
    track_args = shlex.split(args.track_args)
    common = {"realdata": args.realdata, "smooth": not args.no_smooth,
              "track_args": track_args, "timeout": args.timeout}
    results = {"protocol": {
        "hide_fraction": HIDE_FRACTION, "run_frames": list(RUN_FRAMES),
        "brown_noise_px": NOISE_PX, "brown_image_size": list(lab.image_size),
        "brown_fps": BROWN_FPS / args.frame_step, "track_args": track_args,
        "brown_calibration_error_px": args.calibration_error,
        "brown_marker_set": args.marker_set, "lab_conditions": asdict(lab),
        "hidden_point": "(frame, marker) with >= 1 hidden view and a finite reference",
        "recovered": "a finite 3D estimate at a hidden point"}}
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        if "brown" in args.parts:
            results["brown_bat_3d"] = [
                brown_flight(f, s, frames=args.frames, workdir=root / f"brown_{f}_{s}",
                             calibration_error=args.calibration_error,
                             marker_set=args.marker_set, lab=lab,
                             frame_step=args.frame_step, **common)
                for s in args.seeds for f in args.flights]
        if "starling" in args.parts:
            results["starling"] = [starling(s, workdir=root / f"starling_{s}", **common)
                                   for s in args.seeds]
        if "control" in args.parts:
            del common["realdata"]
            results["control"] = [control_flight(s, frames=args.frames,
                                                 workdir=root / f"control_{s}",
                                                 calibration_error=args.calibration_error,
                                                 lab=lab, **common)
                                  for s in args.seeds]
    if args.json:
        print(json.dumps(results))
    else:
        _print(results)
    return results


if __name__ == "__main__":
    main()
