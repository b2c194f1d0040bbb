"""Latency of the notebook workbench: click to redrawn views, and one frame step.

Headless, on the bundled sample (4 cameras, 1024 x 1024 px PNG frames, image mode): the app's
own handlers (``Workbench.click``, ``goto``, ``next``) followed by what the browser's request
for the new picture costs in the kernel — for every canvas the action marked with
``draw_idle``, ``canvas.draw()``: the Agg rendering of the figure and, for an ipympl canvas,
the PNG of the changed region it sends (as for a canvas displayed in JupyterLab). Network and
browser painting are not included (they are local and a few ms in JupyterLab).

Measured quantities (ms; median and 95th percentile over the repetitions):

* ``click_before_fit``: place a marker (corner snapping, epipolar curves in the other views);
* ``click_correction``: a correction after the fit at the tracked frame (snap, the frame's
  update re-run, every view redrawn);
* ``step_tracked``: show the next, already tracked frame (read four frames, redraw all);
* ``step_tracking``: next frame when it is the next to track (image-mode tracking + redraw).

Target (issue 12): median <= 100 ms for a click and for a frame step.

Usage: ``python benchmarks/workbench_latency.py [--repeat 40] [--json]``; with ``--json`` the
last line is one JSON object ``{name: {"median_ms", "p95_ms", "views_median_ms",
"views_p95_ms", "handler_median_ms", "cpu_median_ms", "cpu_p95_ms", "n"}}``: every canvas
redrawn (wall time); the four camera views redrawn (drawn first); the action alone; the
kernel thread's CPU time for all of it (on a shared machine the wall time includes waiting
for a core; the CPU time is what it would be on an idle one).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from batbench.demo import SAMPLE
from batbench.io import open_sequence
from batbench.tracker import Tracker, TrackerConfig
from batbench.widgets import Workbench

SIDE = ("shoulder", "elbow", "wrist", "thumb", "d3_tip", "d4_tip", "d5_tip", "knee", "ankle")
MARKERS = ("body_front", "body_rear", *(f"{s}_{p}" for s in ("left", "right") for p in SIDE))


class Renderer:
    """Collects the canvases an action marks with draw_idle, then renders them as a browser's
    request would make the kernel do."""

    def __init__(self, figures):
        self.pending = []
        for fig in figures:
            fig.canvas.draw_idle = lambda fig=fig: self.pending.append(fig)
            # Until JupyterLab's side of an ipympl canvas says "initialized", ipympl also keeps
            # a base64 PNG of every frame for the notebook file (a second PNG encoding per
            # draw); a displayed canvas has stopped that. Headless, say so for it.
            if hasattr(fig.canvas, "syncing_data_url"):
                fig.canvas.syncing_data_url = False

    def render(self, first=()):
        """Draw the marked canvases, those in ``first`` first; returns the time (s) at which
        the ``first`` ones were done."""
        pending = list(dict.fromkeys(self.pending))           # each canvas once
        pending.sort(key=lambda fig: fig not in first)
        done_first = time.perf_counter()
        for fig in pending:
            fig.canvas.draw()             # ipympl: renders, encodes and sends the PNG
            if fig in first:
                done_first = time.perf_counter()
        self.pending.clear()
        return done_first


def timed(action, renderer, views):
    """(total, handler, views, cpu) ms: the action, then the rendering of what it marked;
    views: until the camera views were sent (they are drawn first, as the browser asks for
    them first: they are above the traces and the 3D view); cpu: the kernel thread's CPU time
    for the total (what the wall time would be on an idle machine, near enough: the only
    other thread reads the next frames ahead)."""
    c0 = time.thread_time()
    t0 = time.perf_counter()
    action()
    t1 = time.perf_counter()
    t_views = renderer.render(first=views)
    t2 = time.perf_counter()
    c2 = time.thread_time()
    return (1e3 * (t2 - t0), 1e3 * (t1 - t0), 1e3 * (max(t_views, t1) - t0),
            1e3 * (c2 - c0))


def summary(values):
    v = np.asarray(values, float)
    return {"median_ms": round(float(np.median(v[:, 0])), 1),
            "p95_ms": round(float(np.percentile(v[:, 0], 95)), 1),
            "views_median_ms": round(float(np.median(v[:, 2])), 1),
            "views_p95_ms": round(float(np.percentile(v[:, 2], 95)), 1),
            "handler_median_ms": round(float(np.median(v[:, 1])), 1),
            "cpu_median_ms": round(float(np.median(v[:, 3])), 1),
            "cpu_p95_ms": round(float(np.percentile(v[:, 3], 95)), 1), "n": int(len(v))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=40, help="frame steps timed (default 40)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    args = p.parse_args(argv)

    seq = open_sequence(SAMPLE)
    names = list(seq.truth.marker.values)
    rng = np.random.default_rng(0)
    tracker = Tracker(seq, config=TrackerConfig(allow_unobserved=True), mode="images")
    wb = Workbench(seq, tracker=tracker, autosave=False, clicks=False)
    wb.raise_errors = True
    figures = [*wb.camera_figures, wb.traces_figure, wb.figure_3d]
    for fig in figures:                                  # the first draw builds caches
        fig.canvas.draw()
    renderer = Renderer(figures)
    views = wb.camera_figures
    results = {k: [] for k in ("click_before_fit", "click_correction", "step_tracked",
                               "step_tracking")}
    true0 = seq.truth.uv.sel(frame=0).transpose("camera", "marker", "uv_axis").values
    for m in MARKERS:
        wb.select_marker(m)
        renderer.render()
        for c in (0, 1):
            uv = true0[c, names.index(m)] + rng.normal(0, 1, 2)
            results["click_before_fit"].append(timed(lambda c=c, uv=uv: wb.click(c, uv),
                                                     renderer, views))
    wb.fit()
    renderer.render()
    for _ in range(args.repeat):
        results["step_tracking"].append(timed(wb.next, renderer, views))
    for k in range(min(args.repeat, 20)):
        f = wb.frame
        m = MARKERS[k % len(MARKERS)]
        uv = seq.truth.uv.sel(frame=f, camera="cam2", marker=m).values + rng.normal(0, 1, 2)
        wb.select_marker(m)
        renderer.render()
        results["click_correction"].append(timed(lambda uv=uv: wb.click(2, uv), renderer,
                                                     views))
    wb.goto(int(wb.frames[0]))
    renderer.render()
    for _ in range(args.repeat):
        results["step_tracked"].append(timed(wb.next, renderer, views))
    out = {k: summary(v) for k, v in results.items()}
    for k, s in out.items():
        print(f"{k:>18}: median {s['median_ms']:6.1f} ms, 95th percentile {s['p95_ms']:6.1f} "
              f"ms; camera views sent: median {s['views_median_ms']:.1f}, 95th percentile "
              f"{s['views_p95_ms']:.1f} ms (n={s['n']}; handler {s['handler_median_ms']:.1f}; "
              f"kernel CPU median {s['cpu_median_ms']:.1f}, 95th percentile "
              f"{s['cpu_p95_ms']:.1f})")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
