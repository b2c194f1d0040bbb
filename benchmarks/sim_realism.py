"""The simulator against real bats: the same 3D-marker measures on real and simulated flights.

Real flights: ``../shared/realdata/brown_bat_3d/`` (four wind-tunnel flights of *Cynopterus
brachyotis*, right wing and trunk, cm; read with :func:`batbench.io.read_marker_table`; never
copied into the repository). The frame rate of those files is not stated; 1000 frames/s is an
inference (about 100 frames per wingbeat at the species' ~10 Hz), so every time in seconds or
Hz below rests on it, while phases and fractions of a wingbeat do not.

Simulated flights: ``batbench.sim.prepare(SimulationConfig(seed=S, n_frames=N))`` for several
seeds, i.e. the poses and true markers that ``batbench simulate --seed S`` writes to
``truth.nc`` (``marker_xyz``), without rendering. The right wing is measured, as in the real
data.

Every measure is computed from 3D marker positions only, by one function for both, so that it
does not depend on the model (real data has no true joint centres, only skin markers):

* angles (degrees): ``elbow`` = shoulder-elbow-wrist, ``wrist`` = elbow-wrist-d5 mcp (the
  hand's trailing bone, the best-observed hand marker), ``hand`` = elbow-wrist-d3 tip; and
  elevations above the body's horizontal plane (the plane through the body's long axis,
  rear->front marker, and the horizontal perpendicular to it) of the humerus
  (shoulder->elbow), of the wrist (shoulder->wrist) and of the wingtip (shoulder->d3 tip);
* wingbeats: tops of the stroke are the maxima of the elevation of the d5 mcp marker (beside
  the wrist on the hand, and far less often hidden); per wingbeat the range
  (max - min) of every angle, the period, the downstroke fraction (top to bottom over top to
  top), and the lag of each angle behind the humerus elevation (maximum of the circular
  cross-correlation of the wingbeat resampled to 100 points, in fractions of a wingbeat, in
  [-0.5, 0.5), positive = later);
* wingbeat-to-wingbeat variation: coefficient of variation of the period and of the d5 mcp's
  elevation range, within a flight (three to five wingbeats per real flight: rough figures);
* skin motion: standard deviation over a flight of the distance between the two markers of one
  bone (cm);
* proportions: mean marker distances over the forearm's (elbow-wrist), beside bat52's bone
  lengths over its radius;
* legs (:data:`LEG_ANGLES`): the rear-knee-ankle angle and the elevations of rear->knee,
  knee->ankle and rear->ankle, compared on their span over the flight (5th to 95th
  percentile of the frames: the real knee is seldom seen for a whole wingbeat) and their lag
  behind the humerus.

Run ``python benchmarks/sim_realism.py`` (table), ``--json`` (one JSON line), ``--figure PATH``
(default ``docs/sim_vs_real.png``; ``--no-figure`` to skip), ``--seeds 1 2 3 4 5 6``,
``--frames 600``, ``--before`` to measure also the simulator as it was before issue 11
(``FlightConfig.classic()``), ``--fit`` to refit the shoulder, elbow and wrist waves to the
real flights (how ``batbench.sim.kinematics.DEFAULT_JOINT_WAVES`` was chosen; minutes),
``--fit-legs`` to refit the hip and knee waves to the real legs.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata" / "brown_bat_3d"
FIGURE = ROOT / "docs" / "sim_vs_real.png"
REAL_FPS = 1000.0                       # an inference, see the module docstring
#: Why the Brown files' y is taken as up, against their README ("y points DOWN") and
#: ``BROWN_TO_BATBENCH_AXES``. With y down, in all four flights: the shoulder marker sits
#: 1.1-1.2 cm BELOW the sternum marker (the sternum is ventral, the shoulder joint dorsal of
#: it), the ankles 1.8-3.1 cm ABOVE the shoulder, the elbow and wrist are most flexed in mid
#: DOWNstroke and the downstroke takes 0.41-0.46 of the wingbeat. With y up all four turn
#: into what bats are known to do: wings folded in the upstroke, downstroke longer than the
#: upstroke (Riskin et al. 2008; Hubel et al. 2010). With y up and x forward, z points to the
#: bat's right, so the file frame is left-handed (or the wing mirrored);
#: ``BROWN_TO_BATBENCH_AXES`` is the reflection that keeps the right wing at -Y with z up, and
#: ``real_flights(y_up=False)`` shows the README's reading for comparison.
Y_UP_EVIDENCE = "see the comment above"

# Our names for the markers measured -> the Brown files' names (right side) and bat52's.
REAL_NAMES = {"shoulder": "shdR", "elbow": "elbR", "wrist": "wstR", "d3_mcp": "mcp3R",
              "d3_pip": "ip3R", "d3_tip": "t3R", "d5_mcp": "mcp5R", "knee": "kneeR",
              "ankle": "ankR", "front": "str", "rear": "lmb"}
SIM_NAMES = {k: f"right_{k}" for k in REAL_NAMES if k not in ("front", "rear")}
SIM_NAMES.update(front="body_front", rear="body_rear")

ANGLES = ("humerus_elevation", "wrist_elevation", "tip_elevation", "elbow", "wrist", "hand")
# Wingbeats are cut at the maxima of the d5 mcp's elevation: it moves with the wrist (3.8 cm
# away on the hand) but is hidden far less in the real flights (2-13% of frames; the wrist of
# flight 03 is hidden for 18-33 frames once a wingbeat, near the top of the stroke).
SEGMENT_ON = "d5_mcp_elevation"
LAGGED = ("elbow", "wrist", "wrist_elevation", "tip_elevation")     # lag behind the humerus
# The legs, from the markers both have (no hip marker in the real data): ``knee`` is the angle
# rear-knee-ankle (rear: the lumbar marker, bat52's body_rear, both dorsal over the pelvis),
# the elevations are those of rear->knee, knee->ankle (the shank) and rear->ankle. The real
# knee is seen for a whole wingbeat only now and then (1-3 wingbeats in three flights, none in
# flight 02), so the legs are compared on their span over the flight (5th to 95th
# percentile of the frames), which needs no whole wingbeat.
LEG_ANGLES = ("knee", "knee_elevation", "shank_elevation", "ankle_elevation")
LEG_LAGGED = ("knee_elevation", "ankle_elevation")
# bone name -> (marker a, marker b, bat52 segment whose length it spans)
BONES = {"humerus": ("shoulder", "elbow", "humerus"), "forearm": ("elbow", "wrist", "radius"),
         "d3_metacarpal": ("wrist", "d3_mcp", "d3_metacarpal"),
         "d3_phalanx1": ("d3_mcp", "d3_pip", "d3_phalanx1"),
         "d3_phalanx2": ("d3_pip", "d3_tip", "d3_phalanx2"),
         "d5_metacarpal": ("wrist", "d5_mcp", "d5_metacarpal"),
         "tibia": ("knee", "ankle", "tibia")}
MAX_GAP = 15                            # frames: longer gaps stay NaN (a sixth of a wingbeat)
N_RESAMPLE = 100                        # points per wingbeat for the cross-correlation


@dataclass(frozen=True)
class Flight3D:
    """3D trajectories of the measured markers of one flight.

    Attributes
    ----------
    name : str
    fps : float
        Frames per second (assumed for the real flights).
    xyz : dict of str -> (n_frame, 3) ndarray
        Metres, z up; NaN where not reconstructed. Keys are those of :data:`REAL_NAMES`
        (missing markers are absent).
    """

    name: str
    fps: float
    xyz: dict


# ----------------------------------------------------------------------------- reading flights
def real_flights(folder=REAL, *, y_up: bool = True) -> list[Flight3D]:
    """The four real flights (``BatData_Willis_*``: the same frames as ``BatData_Riskin_*``
    with more markers; the knee from the Riskin file where that reads and has it).

    ``y_up=True`` (default) reads them with :data:`batbench.io.BROWN_TO_BATBENCH_AXES` (file
    y taken as UP; see :data:`Y_UP_EVIDENCE`); ``y_up=False`` mirrors world z, as the data's
    README would have it. Distances and the angles between markers do not change; elevations
    change sign.
    """
    from batbench.io import BROWN_TO_BATBENCH_AXES, read_marker_table

    folder = Path(folder)
    flights = []
    for k in range(1, 5):
        table = read_marker_table(folder / f"BatData_Willis_Cynopterus_0{k}.csv", units="cm",
                                  axes=BROWN_TO_BATBENCH_AXES)
        flip = np.ones(3) if y_up else np.array([1.0, 1.0, -1.0])
        xyz = {ours: table[theirs] * flip for ours, theirs in REAL_NAMES.items()
               if theirs in table.names}
        if "knee" not in xyz:
            riskin = read_marker_table(folder / f"BatData_Riskin_Cynopterus_0{k}.csv",
                                       units="cm", axes=BROWN_TO_BATBENCH_AXES)
            if "kneeR" in riskin.names \
                    and riskin.xyz.shape[0] == table.xyz.shape[0]:
                xyz["knee"] = riskin["kneeR"] * flip
        flights.append(Flight3D(f"real {k:02d}", REAL_FPS, xyz))
    return flights


def simulated_flight(seed: int, n_frames: int = 600, *, classic: bool = False) -> Flight3D:
    """The true markers of ``batbench simulate --seed seed --frames n_frames`` (no rendering)."""
    from batbench.sim import FlightConfig, SimulationConfig, prepare

    flight = FlightConfig.classic() if classic else FlightConfig()
    plan = prepare(SimulationConfig(seed=seed, n_frames=n_frames, flight=flight))
    names = list(plan.model.marker_names)
    xyz = plan.model.marker_positions(plan.flight.q, scale=plan.config.animal_scale)
    return Flight3D(f"sim seed {seed}", plan.flight.config.fps,
                    {ours: xyz[:, names.index(theirs)] for ours, theirs in SIM_NAMES.items()})


# ----------------------------------------------------------------------------- signals
def _fill_gaps(x, max_gap=MAX_GAP):
    """Linear interpolation of NaN runs of at most ``max_gap`` frames in ``x (n_frame, ...)``."""
    x = np.array(x, dtype=float)
    flat = x.reshape(x.shape[0], -1)
    t = np.arange(x.shape[0])
    for c in range(flat.shape[1]):
        bad = np.isnan(flat[:, c])
        if not bad.any() or bad.all():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.view(np.int8), [0]])))
        filled = np.interp(t, t[~bad], flat[~bad, c])
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            if stop - start <= max_gap and start > 0 and stop < len(t):
                flat[start:stop, c] = filled[start:stop]
    return flat.reshape(x.shape)


def _angle(a, b, c):
    """Angle at ``b`` between ``a`` and ``c`` (degrees), each ``(n_frame, 3)``."""
    u, v = a - b, c - b
    cos = np.sum(u * v, -1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _elevation(origin, point, rear, front):
    """Elevation (degrees) of ``point - origin`` above the body's horizontal plane.

    The plane holds the body's long axis (``front - rear``) and the horizontal direction
    perpendicular to it; its normal is world up made perpendicular to the long axis. Body roll
    is thereby ignored (straight flights).
    """
    axis = front - rear
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0]) - axis[..., 2:3] * axis
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    v = point - origin
    return np.degrees(np.arcsin(np.clip(np.sum(v * up, -1) / np.linalg.norm(v, axis=-1),
                                        -1.0, 1.0)))


def angle_signals(flight: Flight3D) -> dict:
    """Every angle of :data:`ANGLES` and :data:`LEG_ANGLES` over the frames, degrees,
    ``(n_frame,)`` each (NaN where a marker is missing)."""
    m = {k: _fill_gaps(v) for k, v in flight.xyz.items()}
    nan = np.full(next(iter(m.values())).shape[0], np.nan)
    body = (m["rear"], m["front"])
    out = {"humerus_elevation": _elevation(m["shoulder"], m["elbow"], *body),
           "wrist_elevation": _elevation(m["shoulder"], m["wrist"], *body),
           "tip_elevation": (_elevation(m["shoulder"], m["d3_tip"], *body)
                             if "d3_tip" in m else nan),
           SEGMENT_ON: (_elevation(m["shoulder"], m["d5_mcp"], *body)
                        if "d5_mcp" in m else nan),
           "elbow": _angle(m["shoulder"], m["elbow"], m["wrist"]),
           "wrist": _angle(m["elbow"], m["wrist"], m["d5_mcp"]) if "d5_mcp" in m else nan,
           "hand": _angle(m["elbow"], m["wrist"], m["d3_tip"]) if "d3_tip" in m else nan}
    legs = "knee" in m and "ankle" in m
    out.update({
        "knee": _angle(m["rear"], m["knee"], m["ankle"]) if legs else nan,
        "knee_elevation": _elevation(m["rear"], m["knee"], *body) if legs else nan,
        "shank_elevation": _elevation(m["knee"], m["ankle"], *body) if legs else nan,
        "ankle_elevation": (_elevation(m["rear"], m["ankle"], *body) if "ankle" in m
                            else nan)})
    return out


def stroke_tops(elevation, fps):
    """Frames (sub-frame, parabolic) of the tops of the stroke: maxima of ``elevation``.

    The dominant period comes from the autocorrelation; maxima closer than 0.6 of it, or less
    prominent than a third of the signal's range, are not tops.
    """
    from scipy.signal import find_peaks

    x = np.asarray(elevation, dtype=float)
    good = np.isfinite(x)
    x0 = np.where(good, x - np.nanmean(x), 0.0)
    ac = np.correlate(x0, x0, "full")[x0.size - 1:]
    lo = int(0.03 * fps)                                 # periods above 30 ms (< 33 Hz)
    period = lo + int(np.argmax(ac[lo:x0.size // 2]))
    smooth = np.convolve(np.where(good, x, np.nan), np.ones(5) / 5, "same")
    peaks, _ = find_peaks(np.nan_to_num(smooth, nan=-np.inf), distance=int(0.6 * period),
                          prominence=(np.nanmax(x) - np.nanmin(x)) / 3)
    tops = []
    for p in peaks:
        if 2 <= p < x.size - 2 and np.all(np.isfinite(smooth[p - 1:p + 2])):
            a, b, c = smooth[p - 1:p + 2]
            denom = a - 2 * b + c
            tops.append(p + (0.5 * (a - c) / denom if denom < 0 else 0.0))
    return np.array(tops)


def _cycle(x, start, stop, n=N_RESAMPLE):
    """``x`` between frames ``start`` and ``stop`` resampled to ``n`` points (NaN if gappy)."""
    t = np.arange(x.size)
    grid = np.linspace(start, stop, n, endpoint=False)
    lo, hi = int(np.floor(start)), int(np.ceil(stop))
    if lo < 0 or hi >= x.size or not np.all(np.isfinite(x[lo:hi + 1])):
        return None
    return np.interp(grid, t, x)


def _lag(reference, signal):
    """Lag (fraction of the cycle, [-0.5, 0.5)) of ``signal`` behind ``reference``."""
    a = reference - reference.mean()
    b = signal - signal.mean()
    xc = np.fft.irfft(np.conj(np.fft.rfft(a)) * np.fft.rfft(b), n=a.size)
    k = int(np.argmax(xc))
    # parabolic refinement of the peak on the circle
    y0, y1, y2 = xc[k - 1], xc[k], xc[(k + 1) % a.size]
    denom = y0 - 2 * y1 + y2
    shift = k + (0.5 * (y0 - y2) / denom if denom < 0 else 0.0)
    return float((shift / a.size + 0.5) % 1.0 - 0.5)


def _span(x, min_frames=50):
    """5th to 95th percentile of ``x`` over its finite frames (NaN with fewer than
    ``min_frames``), degrees."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.ptp(np.percentile(x, [5, 95]))) if x.size >= min_frames else float("nan")


def measure(flight: Flight3D) -> dict:
    """Every measure of one flight (see the module docstring): a dict of plain floats.

    Returns
    -------
    dict
        ``n_wingbeats``; ``frequency_hz``; ``period_cv``, ``amplitude_cv`` (of the range of
        the :data:`SEGMENT_ON` elevation); ``downstroke_fraction`` and
        ``d5_downstroke_fraction`` (top to the lowest point of the wrist's and of the d5 mcp's
        elevation, over the wingbeat); ``range_deg`` and ``mean_deg`` per angle
        (median over wingbeats); ``span_deg`` per angle (5th to 95th percentile over the
        frames); ``lag_cycles`` per lagged angle (median over wingbeats);
        ``bone_cm`` and ``bone_sd_cm`` (mean and sd over frames of each bone's marker
        distance); ``proportion`` (each bone's mean over the forearm's).
    """
    signals = angle_signals(flight)
    tops = stroke_tops(signals[SEGMENT_ON], flight.fps)
    periods = np.diff(tops)
    ranges = {k: [] for k in signals}
    means = {k: [] for k in signals}
    lags = {k: [] for k in LAGGED + LEG_LAGGED}
    down, down_d5 = [], []
    for start, stop in zip(tops[:-1], tops[1:], strict=True):
        cyc = {k: _cycle(v, start, stop) for k, v in signals.items()}
        for k, c in cyc.items():
            if c is not None:
                ranges[k].append(np.ptp(c))
                means[k].append(c.mean())
        if cyc["wrist_elevation"] is not None:
            down.append(np.argmin(cyc["wrist_elevation"]) / N_RESAMPLE)
        if cyc[SEGMENT_ON] is not None:
            down_d5.append(np.argmin(cyc[SEGMENT_ON]) / N_RESAMPLE)
        ref = cyc["humerus_elevation"]
        for k in lags:
            if ref is not None and cyc[k] is not None:
                lags[k].append(_lag(ref, cyc[k]))
    amp = np.array(ranges[SEGMENT_ON])

    def cv(x):
        x = np.asarray(x, dtype=float)
        return float(np.std(x, ddof=1) / np.mean(x)) if x.size >= 3 else float("nan")

    def med(x):
        return float(np.median(x)) if len(x) else float("nan")

    bone_cm, bone_sd = {}, {}
    for bone, (a, b, _) in BONES.items():
        if a in flight.xyz and b in flight.xyz:
            d = np.linalg.norm(flight.xyz[a] - flight.xyz[b], axis=-1) * 100
            if np.isfinite(d).sum() > 50:
                bone_cm[bone], bone_sd[bone] = float(np.nanmean(d)), float(np.nanstd(d))
    return {
        "flight": flight.name,
        "n_wingbeats": int(periods.size),
        "frequency_hz": float(flight.fps / periods.mean()) if periods.size else float("nan"),
        "period_cv": cv(periods),
        "amplitude_cv": cv(amp),
        "downstroke_fraction": med(down),
        "d5_downstroke_fraction": med(down_d5),
        "range_deg": {k: med(v) for k, v in ranges.items()},
        "mean_deg": {k: med(v) for k, v in means.items()},
        "span_deg": {k: _span(v) for k, v in signals.items()},
        "lag_cycles": {k: med(v) for k, v in lags.items()},
        "bone_cm": bone_cm,
        "bone_sd_cm": bone_sd,
        "proportion": {k: v / bone_cm["forearm"] for k, v in bone_cm.items()},
    }


def model_proportions(model_name="bat52") -> dict:
    """The model's bone lengths over its radius, for the bones of :data:`BONES`."""
    from batbench.model import load

    model = load(model_name)
    length = dict(zip(model.segment_names, model.default_lengths, strict=True))
    return {bone: float(length[seg] / length["radius"]) for bone, (_, _, seg) in BONES.items()}


# ----------------------------------------------------------------------------- summary
def _rows(results):
    """(label, key path) of every scalar compared, in table order."""
    rows = [("wingbeat frequency (Hz; real: at 1000 fps)", ("frequency_hz",)),
            ("period CV (within a flight)", ("period_cv",)),
            ("amplitude CV (d5 mcp elevation range)", ("amplitude_cv",)),
            ("downstroke fraction (wrist lowest)", ("downstroke_fraction",)),
            ("downstroke fraction (d5 mcp lowest)", ("d5_downstroke_fraction",))]
    rows += [(f"range {k} (deg)", ("range_deg", k)) for k in ANGLES]
    rows += [(f"mean {k} (deg)", ("mean_deg", k)) for k in ANGLES]
    rows += [(f"lag {k} behind humerus (cycles)", ("lag_cycles", k)) for k in LAGGED]
    rows += [(f"span {k} over the flight (deg)", ("span_deg", k)) for k in LEG_ANGLES]
    rows += [(f"mean {k} (deg)", ("mean_deg", k)) for k in LEG_ANGLES]
    rows += [(f"lag {k} behind humerus (cycles)", ("lag_cycles", k)) for k in LEG_LAGGED]
    rows += [(f"skin sd {b} (cm)", ("bone_sd_cm", b)) for b in BONES]
    rows += [(f"{b} / forearm", ("proportion", b)) for b in BONES if b != "forearm"]
    return rows


def _get(result, path):
    value = result
    for key in path:
        value = value.get(key, float("nan")) if isinstance(value, dict) else float("nan")
    return float(value)


def summarise(groups: dict) -> list[dict]:
    """Per row: mean and range over the flights of each group (``{"real": [...], ...}``)."""
    first = next(iter(groups.values()))
    out = []
    for label, path in _rows(first):
        row = {"measure": label, "key": ".".join(path)}
        for group, results in groups.items():
            values = np.array([_get(r, path) for r in results])
            values = values[np.isfinite(values)]
            row[group] = ({"mean": float(values.mean()), "min": float(values.min()),
                           "max": float(values.max())} if values.size else None)
        out.append(row)
    return out


def print_table(rows, groups, model_prop) -> None:
    head = f"{'measure':46s}" + "".join(f"{g:>22s}" for g in groups) + f"{'bat52':>8s}"
    print(head)
    for row in rows:
        cells = []
        for g in groups:
            v = row[g]
            cells.append(f"{'-':>22s}" if v is None else
                         f"{v['mean']:9.3f} [{v['min']:5.2f},{v['max']:5.2f}]".rjust(22))
        bone = row["key"].split(".")[-1]
        extra = f"{model_prop[bone]:8.3f}" if row["key"].startswith("proportion") else ""
        print(f"{row['measure']:46s}" + "".join(cells) + extra)


# ----------------------------------------------------------------------------- figure
def figure(groups: dict, model_prop: dict, path) -> None:
    """Panels: angle ranges, phase lags, wingbeat variation, the legs' spans, skin motion,
    proportions, the d5 mcp elevation over each wingbeat and the knee angle over a flight,
    real flights against simulated seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"real": "k", "simulated": "tab:blue", "before": "tab:orange"}
    labels = {"real": "real C. brachyotis (4 flights)", "simulated": "simulator (seeds)",
              "before": "simulator before issue 11"}
    fig, axes = plt.subplots(2, 4, figsize=(19, 8.5))
    offsets = np.linspace(-0.25, 0.25, len(groups))

    def strip(ax, keys, getter, title, ylabel):
        for (g, results), dx in zip(groups.items(), offsets, strict=True):
            for i, k in enumerate(keys):
                v = np.array([getter(r, k) for r in results], dtype=float)
                ax.plot(np.full(v.size, i + dx), v, "o", ms=4, color=colours.get(g, "grey"),
                        alpha=0.7, label=labels.get(g, g) if i == 0 else None)
        ax.set_xticks(range(len(keys)), [k.replace("_", "\n") for k in keys], fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylabel)

    strip(axes[0, 0], ANGLES, lambda r, k: r["range_deg"][k],
          "range per wingbeat (median)", "degrees")
    strip(axes[0, 1], LAGGED + LEG_LAGGED, lambda r, k: r["lag_cycles"].get(k, np.nan),
          "lag behind humerus elevation", "fraction of a wingbeat")
    axes[0, 1].axhline(0, color="0.8", lw=0.8)
    strip(axes[0, 2], ("period_cv", "amplitude_cv", "downstroke_fraction",
                       "d5_downstroke_fraction"),
          lambda r, k: r[k], "wingbeat-to-wingbeat variation", "CV / fraction")
    skin = [b for b in BONES]
    strip(axes[1, 0], skin, lambda r, k: r["bone_sd_cm"].get(k, np.nan),
          "skin motion: sd of one bone's marker distance", "cm")
    prop = [b for b in BONES if b != "forearm"]
    strip(axes[1, 1], prop, lambda r, k: r["proportion"].get(k, np.nan),
          "bone / forearm (marker distances)", "ratio")
    axes[1, 1].plot(range(len(prop)), [model_prop[b] for b in prop], "_", ms=18, mew=2,
                    color="tab:red", label="bat52 bone lengths")
    axes[1, 1].set_ylim(0.35, 1.2)               # room for the legend above the points
    axes[1, 1].legend(fontsize=7, loc="upper right")
    ax = axes[1, 2]
    for g, flights in _example_cycles.items():
        for k, (cycle, _) in enumerate(flights):
            x = np.linspace(0, 1, cycle.size, endpoint=False)
            ax.plot(x, cycle, color=colours.get(g, "grey"), lw=1, alpha=0.6,
                    label=labels.get(g, g) if k == 0 else None)
    ax.set_title("d5 mcp elevation over each wingbeat (one flight each)", fontsize=10)
    ax.set_xlabel("fraction of the wingbeat from the top")
    ax.set_ylabel("degrees")
    strip(axes[0, 3], LEG_ANGLES, lambda r, k: r["span_deg"].get(k, np.nan),
          "legs: span over the flight (5th-95th pct)", "degrees")
    ax = axes[1, 3]
    for g, knee in _example_knees.items():
        t = np.arange(knee.size)
        ax.plot(t, knee - np.nanmedian(knee), color=colours.get(g, "grey"), lw=1,
                label=labels.get(g, g))
    ax.set_title("rear-knee-ankle angle about its median (one flight each)", fontsize=10)
    ax.set_xlabel("frame")
    ax.set_ylabel("degrees")
    ax.legend(fontsize=7, loc="upper right")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Simulated flights against real Cynopterus brachyotis (brown_bat_3d), "
                 "from 3D markers only; real frame rate assumed 1000 fps", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


_example_cycles: dict = {}
_example_knees: dict = {}           # group -> the knee angle over the first 400 frames


def _collect_cycles(group, flight):
    signals = angle_signals(flight)
    tops = stroke_tops(signals[SEGMENT_ON], flight.fps)
    cycles = []
    for start, stop in zip(tops[:-1], tops[1:], strict=True):
        c = _cycle(signals[SEGMENT_ON], start, stop)
        if c is not None:
            cycles.append((c, None))
    _example_cycles.setdefault(group, []).extend(cycles)
    _example_knees.setdefault(group, signals["knee"][:400])


# ----------------------------------------------------------------------------- fit
FIT_TARGETS = ([(("downstroke_fraction",), 0.02)]
               + [(("range_deg", k), 4.0) for k in ANGLES]
               + [(("mean_deg", k), 6.0) for k in ANGLES]
               + [(("lag_cycles", k), 0.03) for k in LAGGED])
FIT_JOINTS = ("shoulder_elevation", "shoulder_protraction", "shoulder_pronation",
              "elbow_flexion", "wrist_flexion")


def _fit_waves(x):
    """Joint table from the fit's parameters: (mean, amplitude, peak) of each joint of
    :data:`FIT_JOINTS` (the elevation peaks at the top, with a tenth second harmonic; the
    wrist keeps its 4-degree second harmonic) and the downstroke fraction, last."""
    from batbench.sim.kinematics import CLASSIC_JOINT_WAVES, JointWave

    x = np.asarray(x, dtype=float)
    me, ae = x[0], x[1]
    new = {"shoulder_elevation": JointWave(me, (ae, 0.1 * ae), (0.0, 0.0))}
    for k, name in enumerate(FIT_JOINTS[1:]):
        m, a, p = x[2 + 3 * k: 5 + 3 * k]
        new[name] = (JointWave(m, (a, 4.0), (p, p / 2)) if name == "wrist_flexion"
                     else JointWave(m, (a,), (p,)))
    return tuple((n, new.get(n, w)) for n, w in CLASSIC_JOINT_WAVES), float(x[-1])


def fit_joint_waves(real_results, *, start="default", n_frames=450, rounds=2):
    """Least squares of :data:`FIT_TARGETS` (each over its scale) between a flight without
    variation at 9 Hz and the mean of the real flights, from the shipped table (``start=
    "default"``) or the classic one (``"classic"``); alternating trust-region least squares and
    Nelder-Mead (the lags make the cost piecewise smooth).

    The optimum is not unique: the shoulder's three angles trade against each other along a
    flat valley. The shipped table is one fit (from the classic table, the d3 joints' means
    free at first, then fixed at their classic values; rounded; cost about 12). Run again, the
    fit goes elsewhere in the valley: from the classic table to 51 degrees of protraction
    amplitude, from the shipped one to 63 degrees of pronation amplitude (cost about 8, the
    wingtip's lag nearer the real one), which the per-wingbeat gain would push past the
    joint's 80-degree limit. The fit knows nothing of that margin, so read its output as a
    direction, not a table to paste.

    Returns
    -------
    joint_waves, downstroke_fraction, residuals : tuple, float, dict
    """
    from batbench.sim import FlightConfig

    if start == "classic":
        x = np.array([8.0, 50.0, 5.0, 18.0, np.pi, 5.0, 18.0, 0.5 * np.pi, 22.0, 22.0,
                      1.5 * np.pi, 28.0, 28.0, 1.6 * np.pi, 0.55])
    else:                                               # the shipped table
        from batbench.sim.kinematics import DEFAULT_JOINT_WAVES

        w = dict(DEFAULT_JOINT_WAVES)
        x = [w["shoulder_elevation"].mean, w["shoulder_elevation"].amplitude[0]]
        for name in FIT_JOINTS[1:]:
            x += [w[name].mean, w[name].amplitude[0], w[name].peak[0]]
        x = np.array(x + [FlightConfig().downstroke_fraction])
    return _fit(real_results, FIT_TARGETS, x, _fit_waves, n_frames=n_frames, rounds=rounds)


# The legs' fit: amplitude and peak phase of hip flexion, hip abduction and knee flexion (their
# means stay: the real data has no hip marker, and where its lumbar marker sits over the
# pelvis is not known, so the legs' mean elevations and knee angle are not comparable between
# the two; their spans and timing are).
LEG_FIT_TARGETS = ([(("span_deg", k), 4.0) for k in LEG_ANGLES]
                   + [(("lag_cycles", k), 0.05) for k in LEG_LAGGED])
LEG_FIT_JOINTS = ("hip_flexion", "hip_abduction", "knee_flexion")


LEG_MAX_AMPLITUDE = 35.0    # deg: hip swings within their limits under a 1.3 stroke gain


def _leg_waves(x):
    """The shipped joint table with (amplitude, peak) of :data:`LEG_FIT_JOINTS` from ``x``;
    amplitudes clipped to :data:`LEG_MAX_AMPLITUDE`, and the knee's mean at least 1.5 times
    its amplitude (the knee does not hyperextend: its limit is 0)."""
    from batbench.sim import FlightConfig
    from batbench.sim.kinematics import DEFAULT_JOINT_WAVES, JointWave

    waves = dict(DEFAULT_JOINT_WAVES)
    for k, name in enumerate(LEG_FIT_JOINTS):
        amplitude = float(np.clip(x[2 * k], 0.0, LEG_MAX_AMPLITUDE))
        mean = waves[name].mean
        if name == "knee_flexion":
            mean = max(mean, 1.5 * amplitude)
        waves[name] = JointWave(mean, (amplitude,), (float(x[2 * k + 1]),))
    return tuple(waves.items()), FlightConfig().downstroke_fraction


def fit_leg_waves(real_results, *, n_frames=450, rounds=2):
    """Least squares of :data:`LEG_FIT_TARGETS` (spans and lags of the legs) between a flight
    without variation at 9 Hz and the mean of the real flights, from the shipped table: how
    the legs of :data:`batbench.sim.kinematics.DEFAULT_JOINT_WAVES` were chosen.

    Six parameters against six targets, and the hip and the knee trade against each other:
    exact fits lie along a valley. The shipped legs are one point of it, rounded (from hip
    flexion and abduction 20 degrees, knee 30, one round; residuals 1.5-2.9 degrees on the
    spans); from the shipped table the fit goes to hip flexion 25, abduction 28 and knee 15
    degrees with every residual near 0. The real data, without a hip marker, cannot choose
    between them: read the output as one plausible leg, not the animal's.

    Returns
    -------
    joint_waves, downstroke_fraction, residuals : tuple, float, dict
    """
    from batbench.sim.kinematics import DEFAULT_JOINT_WAVES

    w = dict(DEFAULT_JOINT_WAVES)
    x = np.array([v for name in LEG_FIT_JOINTS
                  for v in (w[name].amplitude[0], w[name].peak[0])])
    return _fit(real_results, LEG_FIT_TARGETS, x, _leg_waves, n_frames=n_frames,
                rounds=rounds)


def _fit(real_results, targets, x, waves_of, *, n_frames, rounds):
    """Minimise the scaled differences of ``targets`` (``[(key path, scale)]``) between a
    flight of the joint table ``waves_of(x)`` and the mean of the real flights."""
    from dataclasses import replace

    from scipy.optimize import least_squares, minimize

    from batbench.errors import InputError
    from batbench.model import load
    from batbench.sim import FlightConfig, wingbeat

    model = load("bat52")
    names = list(model.marker_names)
    target = np.array([np.nanmean([_get(r, p) for r in real_results]) for p, _ in targets])
    scale = np.array([w for _, w in targets])
    base = FlightConfig(frequency=9.0, period_cv=0.0, amplitude_cv=0.0)

    def residuals(x):
        waves, down = waves_of(x)
        try:
            config = replace(base, joint_waves=waves,
                             downstroke_fraction=float(np.clip(down, 0.35, 0.65)))
            flight = wingbeat(model, n_frames, config=config)
        except InputError:                              # a joint limit: far off
            return np.full(target.size, 50.0)
        xyz = model.marker_positions(flight.q)
        m = measure(Flight3D("fit", config.fps, {k: xyz[:, names.index(v)]
                                                 for k, v in SIM_NAMES.items()}))
        return np.nan_to_num((np.array([_get(m, p) for p, _ in targets]) - target)
                             / scale, nan=50.0)

    x = least_squares(residuals, x, diff_step=1e-2, max_nfev=300).x
    for _ in range(rounds):
        x = minimize(lambda v: 0.5 * np.sum(residuals(v) ** 2), x, method="Nelder-Mead",
                     options=dict(maxfev=2500, xatol=1e-3, fatol=1e-4, adaptive=True)).x
        x = least_squares(residuals, x, diff_step=1e-3, x_scale="jac", max_nfev=300).x
    waves, down = waves_of(x)
    r = residuals(x) * scale
    return waves, down, {".".join(p): float(v) for (p, _), v in zip(targets, r, strict=True)}


def _print_fit(waves, joints, residual) -> dict:
    """Print a fitted table's ``joints`` and the residuals; return them for the JSON."""
    for name, w in waves:
        if name in joints:
            print(f"  {name}: mean {w.mean:.1f}, amplitude {np.round(w.amplitude, 1)}, "
                  f"peak {np.round(w.peak, 2)} rad")
    print("fit residuals (simulated - real):",
          ", ".join(f"{k} {v:+.3f}" for k, v in residual.items()))
    return {"residuals": residual,
            "joint_waves": {n: {"mean": w.mean, "amplitude": list(w.amplitude),
                                "peak": list(w.peak)} for n, w in waves if n in joints}}


# ----------------------------------------------------------------------------- main
def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    parser.add_argument("--frames", type=int, default=600,
                        help="frames per simulated flight (the real ones have 443-611)")
    parser.add_argument("--real", default=str(REAL), help="folder of the brown_bat_3d files")
    parser.add_argument("--before", action="store_true",
                        help="also measure FlightConfig.classic(), the simulator before issue 11")
    parser.add_argument("--y-down", action="store_true",
                        help="read the real files with y down (their README) instead of up")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    parser.add_argument("--figure", default=str(FIGURE))
    parser.add_argument("--no-figure", action="store_true")
    parser.add_argument("--fit", choices=("default", "classic"), nargs="?", const="default",
                        help="fit the shoulder, elbow and wrist waves to the real flights, "
                             "starting from the shipped (default) or the classic table, and "
                             "print them (minutes; how kinematics.DEFAULT_JOINT_WAVES was "
                             "chosen)")
    parser.add_argument("--fit-legs", action="store_true",
                        help="fit the hip and knee waves to the real legs' spans and timing "
                             "and print them (a minute; how the legs of "
                             "kinematics.DEFAULT_JOINT_WAVES were chosen)")
    args = parser.parse_args(argv)
    if not Path(args.real).is_dir():
        print(f"real data not found: {args.real} is absent (it sits beside the repository)",
              file=sys.stderr)
        raise SystemExit(2)
    _example_cycles.clear()
    _example_knees.clear()
    flights = {"real": real_flights(args.real, y_up=not args.y_down),
               "simulated": [simulated_flight(s, args.frames) for s in args.seeds]}
    if args.before:
        flights["before"] = [simulated_flight(s, args.frames, classic=True) for s in args.seeds]
    groups = {g: [measure(f) for f in fl] for g, fl in flights.items()}
    for g, fl in flights.items():
        _collect_cycles(g, fl[0])
    model_prop = model_proportions()
    rows = summarise(groups)
    print_table(rows, groups, model_prop)
    report = {"real_fps_assumed": REAL_FPS, "seeds": args.seeds, "frames": args.frames,
              "rows": rows, "flights": groups, "bat52_proportion": model_prop}
    if not args.no_figure:
        figure(groups, model_prop, args.figure)
        print(f"figure: {args.figure}")
    if args.fit:
        waves, down, residual = fit_joint_waves(groups["real"], start=args.fit)
        print(f"fitted downstroke_fraction {down:.3f}")
        report["fit"] = dict(_print_fit(waves, FIT_JOINTS, residual), downstroke_fraction=down)
    if args.fit_legs:
        waves, _, residual = fit_leg_waves(groups["real"])
        report["fit_legs"] = _print_fit(waves, LEG_FIT_JOINTS, residual)
    if args.json:
        print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
