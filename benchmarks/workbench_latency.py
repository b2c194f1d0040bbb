"""Latency of the notebook workbench: click to redrawn views, and one frame step.

Headless, on the bundled sample (4 cameras, 1024 x 1024 px PNG frames, image mode): the app's
own handlers (``Workbench.click``, ``goto``, ``next``) followed by what the browser's request
for the new picture costs in the kernel — for every canvas the action marked with
``draw_idle``, ``canvas.draw()`` (Agg rendering of the figure) and, for ipympl canvases, the
PNG of the changed region that is sent (``get_diff_image``). Network and browser painting are
not included (they are local and a few ms in JupyterLab).

Measured quantities (ms; median and 95th percentile over the repetitions):

* ``click_before_fit``: place a marker (corner snapping, epipolar curves in the other views);
* ``click_correction``: a correction after the fit at the tracked frame (snap, the frame's
  update re-run, every view redrawn);
* ``step_tracked``: show the next, already tracked frame (read four frames, redraw all);
* ``step_tracking``: next frame when it is the next to track (image-mode tracking + redraw).

Target (issue 12): median <= 100 ms for a click and for a frame step.

Usage: ``python benchmarks/workbench_latency.py [--repeat 40] [--json]``; with ``--json`` the
last line is one JSON object ``{name: {"median_ms", "p95_ms", "n"}}``.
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

    def render(self):
        for fig in dict.fromkeys(self.pending):         # each canvas once
            fig.canvas.draw()
            diff = getattr(fig.canvas, "get_diff_image", None)
            if diff is not None:
                diff()
        n = len(set(map(id, self.pending)))
        self.pending.clear()
        return n


def timed(action, renderer):
    t0 = time.perf_counter()
    action()
    renderer.render()
    return 1e3 * (time.perf_counter() - t0)


def summary(values):
    v = np.asarray(values, float)
    return {"median_ms": round(float(np.median(v)), 1),
            "p95_ms": round(float(np.percentile(v, 95)), 1), "n": int(v.size)}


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
    figures = [*wb._figs, wb._traces_fig, wb._fig3d]
    for fig in figures:                                  # the first draw builds caches
        fig.canvas.draw()
    renderer = Renderer(figures)
    results = {k: [] for k in ("click_before_fit", "click_correction", "step_tracked",
                               "step_tracking")}
    true0 = seq.truth.uv.sel(frame=0).transpose("camera", "marker", "uv_axis").values
    for m in MARKERS:
        wb.select_marker(m)
        renderer.render()
        for c in (0, 1):
            uv = true0[c, names.index(m)] + rng.normal(0, 1, 2)
            results["click_before_fit"].append(timed(lambda c=c, uv=uv: wb.click(c, uv),
                                                     renderer))
    wb.fit()
    renderer.render()
    for _ in range(args.repeat):
        results["step_tracking"].append(timed(wb.next, renderer))
    for k in range(min(args.repeat, 20)):
        f = wb.frame
        m = MARKERS[k % len(MARKERS)]
        uv = seq.truth.uv.sel(frame=f, camera="cam2", marker=m).values + rng.normal(0, 1, 2)
        wb.select_marker(m)
        renderer.render()
        results["click_correction"].append(timed(lambda uv=uv: wb.click(2, uv), renderer))
    wb.goto(int(wb.frames[0]))
    renderer.render()
    for _ in range(args.repeat):
        results["step_tracked"].append(timed(wb.next, renderer))
    out = {k: summary(v) for k, v in results.items()}
    for k, s in out.items():
        print(f"{k:>18}: median {s['median_ms']:6.1f} ms, 95th percentile {s['p95_ms']:6.1f} "
              f"ms (n={s['n']})")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
