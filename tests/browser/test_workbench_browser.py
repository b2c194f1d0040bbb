"""The workbench in a real browser (issue 12, item 7): JupyterLab 4 driven by Playwright.

A JupyterLab server opens ``notebooks/02_initialise_and_correct.ipynb`` with its autopilot off
(``BATBENCH_AUTOPILOT=0``), so nothing is clicked for us. The test runs the notebook from the
menu, then does what a person does: picks markers in the list and clicks the camera canvases at
the true marker positions (plus 1 px of noise), presses Fit, steps frames with the ▶ button,
tracks on with Track, clicks a correction and presses Save. Where to click comes from the
kernel itself: a second client on the same kernel reads each figure's transform (image pixel
-> display pixel) and the device pixel ratio. The assertions are on the kernel's state (the
clicks and the correction in ``wb.tracker.ds``) and on the saved file. Screenshots of each
stage go to ``tests/browser/artifacts/``.

The browser is Debian's ``chromium`` (``.ci/run`` installs it); without it the test fails.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from batbench.io import open_sequence, open_track

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
CHROMIUM = os.environ.get("BATBENCH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
NOTEBOOK = "notebooks/02_initialise_and_correct.ipynb"
TOKEN = "batbench-browser-test"
SIDE = ("shoulder", "elbow", "wrist", "thumb", "d3_tip", "d4_tip", "d5_tip", "knee", "ankle")
MARKERS = ("body_front", "body_rear", *(f"{s}_{p}" for s in ("left", "right") for p in SIDE))
CAMERAS = (0, 1)
LAST = 12            # stepped to frame 5 with the button, then "track to frame" 12

GEOMETRY = """
import json as _json
_out = []
for _c, (_fig, _ax) in enumerate(zip(wb.camera_figures, wb.camera_axes)):
    _pts = {{_m: [list(map(float, _ax.transData.transform(_p))) for _p in _uv]
             for _m, _uv in {points!r}.get(str(_c), {{}}).items()}}
    _out.append(dict(ratio=float(_fig.canvas.device_pixel_ratio),
                     height=float(_fig.bbox.height), points=_pts))
print(_json.dumps(_out))
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A JupyterLab server on the repository, its runtime folder and the notebook's output."""
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"no browser at {CHROMIUM}: install Debian's chromium (apt-get install "
                    "chromium; .ci/run does) or point BATBENCH_CHROMIUM at one")
    base = tmp_path_factory.mktemp("lab")
    runtime, output = base / "runtime", base / "output"
    output.mkdir()
    port = free_port()
    env = {**os.environ, "BATBENCH_AUTOPILOT": "0", "BATBENCH_OUTPUT": str(output),
           "JUPYTER_RUNTIME_DIR": str(runtime), "JUPYTER_CONFIG_DIR": str(base / "config"),
           "JUPYTERLAB_SETTINGS_DIR": str(base / "settings"),
           "JUPYTERLAB_WORKSPACES_DIR": str(base / "workspaces"), "OPENBLAS_NUM_THREADS": "1"}
    # no "news" question and no workspace from an earlier run in the way of the clicks
    (base / "settings" / "@jupyterlab" / "apputils-extension").mkdir(parents=True)
    (base / "settings" / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
     ).write_text(json.dumps({"fetchNews": "false", "checkForUpdates": False}))
    log = open(base / "lab.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root", f"--port={port}",
         "--ServerApp.ip=127.0.0.1", f"--IdentityProvider.token={TOKEN}",
         f"--ServerApp.root_dir={ROOT}", "--ServerApp.open_browser=False"],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(240):
            try:
                urllib.request.urlopen(f"{url}/api/status?token={TOKEN}", timeout=2)
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail("JupyterLab exited: " + (base / "lab.log").read_text()[-2000:])
                time.sleep(0.5)
        else:
            pytest.fail("JupyterLab did not start in 120 s")
        yield dict(url=url, runtime=runtime, output=output, log=base / "lab.log")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


class Kernel:
    """A second client of the notebook's kernel: reads the app's state, never clicks."""

    def __init__(self, lab):
        from jupyter_client import BlockingKernelClient

        with urllib.request.urlopen(f"{lab['url']}/api/sessions?token={TOKEN}") as r:
            sessions = json.load(r)
        kernel_id = next(s["kernel"]["id"] for s in sessions if s["path"].endswith(
            Path(NOTEBOOK).name))
        self.client = BlockingKernelClient(
            connection_file=str(lab["runtime"] / f"kernel-{kernel_id}.json"))
        self.client.load_connection_file()
        self.client.start_channels()
        self.client.wait_for_ready(timeout=60)

    def value(self, expression: str):
        """``json.dumps(expression)`` evaluated in the kernel, decoded."""
        out = []

        def hook(msg):
            if msg["msg_type"] == "stream":
                out.append(msg["content"]["text"])
            elif msg["msg_type"] == "error":
                out.append("ERROR " + msg["content"]["evalue"])

        self.client.execute_interactive(f"import json as _j; print(_j.dumps({expression}))",
                                        timeout=60, output_hook=hook, store_history=False)
        text = "".join(out)
        assert not text.startswith("ERROR"), text
        return json.loads(text)

    def run(self, code: str) -> str:
        out = []
        self.client.execute_interactive(
            code, timeout=60, store_history=False,
            output_hook=lambda m: out.append(m["content"].get("text", "")) if m["msg_type"]
            == "stream" else None)
        return "".join(out)

    def wait_for(self, expression: str, expected, timeout=60.0):
        t0 = time.time()
        while time.time() - t0 < timeout:
            value = self.value(expression)
            if value == expected:
                return value
            time.sleep(0.2)
        raise AssertionError(f"{expression} is {value!r}, expected {expected!r}")


def shot(page, name):
    ARTIFACTS.mkdir(exist_ok=True)
    # the kernel has redrawn; give the canvases' new images time to reach the page
    page.wait_for_timeout(2500)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def canvas_box(page, camera):
    """Where camera ``camera``'s canvas is on the page (CSS px)."""
    return page.locator(".batbench-workbench .jupyter-matplotlib-figure").nth(camera) \
        .locator("canvas").last.bounding_box()


def canvas_boxes(page, n):
    """Where the first ``n`` views' canvases are on the page (CSS px)."""
    return [canvas_box(page, c) for c in range(n)]


def click_image_pixel(page, kernel, camera, marker, uv, boxes):
    """Click camera ``camera``'s canvas where the kernel's transform puts pixel ``uv``.

    ``boxes`` are the canvases' places when the workbench opened: the click is refused when
    the view has moved since, since a person aiming at a marker would then miss it too (and
    whether the browser has laid out the move before the click lands is a race).
    """
    geo = json.loads(kernel.run(GEOMETRY.format(points={str(camera): {marker: [list(uv)]}})))
    g = geo[camera]
    x, y = g["points"][marker][0]
    css = (x / g["ratio"], (g["height"] - y) / g["ratio"])     # display: origin bottom-left
    box = canvas_box(page, camera)
    moved = max(abs(box[k] - boxes[camera][k]) for k in ("x", "y", "width", "height"))
    assert moved < 0.5, f"camera {camera}'s view moved by {moved:.1f} CSS px: {boxes[camera]} " \
        f"when the workbench opened, {box} now"
    x, y = box["x"] + css[0], box["y"] + css[1]
    # what the pointer is over there: the canvas, not the toolbar that fades in as the
    # pointer enters the figure
    page.mouse.move(x, y)
    hit = page.evaluate(f"document.elementFromPoint({x}, {y}).tagName")
    assert hit == "CANVAS", f"camera {camera}'s pixel {tuple(uv)} is under a {hit}, not the canvas"
    page.mouse.click(x, y)


def test_initialise_step_correct_save_in_jupyterlab(lab):
    from playwright.sync_api import sync_playwright

    seq = open_sequence(ROOT / "data_samples" / "sample_flight")
    names = list(seq.truth.marker.values)
    rng = np.random.default_rng(2)
    if ARTIFACTS.exists():
        shutil.rmtree(ARTIFACTS)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1300})
            page.set_default_timeout(90_000)
            page.goto(f"{lab['url']}/lab/tree/{NOTEBOOK}?token={TOKEN}")
            page.locator(".jp-Notebook").first.wait_for()
            page.locator("#jp-main-statusbar").get_by_text("Idle").first.wait_for()
            page.get_by_role("menuitem", name="Run", exact=True).click()
            page.get_by_text("Run All Cells", exact=True).click()
            page.locator(".batbench-workbench .jupyter-matplotlib-figure canvas").first \
                .wait_for()
            kernel = Kernel(lab)
            kernel.wait_for("wb.fitted", False)
            page.locator(".batbench-workbench").scroll_into_view_if_needed()
            shot(page, "01_opened")
            boxes = canvas_boxes(page, 4)

            picker = page.locator(".batbench-workbench select:not([multiple])").first
            n = 0
            intended = np.full((4, 32, 2), np.nan)
            for m in MARKERS:
                picker.select_option(index=names.index(m))
                kernel.wait_for("wb.marker", m)
                for c in CAMERAS:
                    uv = seq.truth.uv.sel(frame=0).values[c, names.index(m)] + \
                        rng.normal(0.0, 1.0, 2)
                    intended[c, names.index(m)] = uv
                    click_image_pixel(page, kernel, c, m, uv, boxes)
                    n += 1
                    kernel.wait_for("len(wb.clicks)", n, timeout=30)
            shot(page, "02_clicked")

            page.locator(".batbench-workbench button", has_text="Fit").click()
            kernel.wait_for("wb.fitted", True)
            shot(page, "03_fitted")
            for k in range(1, 6):
                page.locator(".batbench-workbench button", has_text="▶").first.click()
                kernel.wait_for("[wb.frame, wb.tracker.frame]", [k, k], timeout=60)
            # "track to frame" runs in the kernel's event loop, frame after frame
            target = page.locator(".batbench-workbench input[type=number]").first
            target.fill(str(LAST))
            target.press("Enter")
            app = page.locator(".batbench-workbench")
            app.get_by_role("button", name="Track", exact=True).click()
            kernel.wait_for("[wb.frame, wb.tracker.frame]", [LAST, LAST], timeout=120)
            shot(page, "04_tracked")

            marker = "left_d3_tip"
            picker.select_option(index=names.index(marker))
            kernel.wait_for("wb.marker", marker)
            fix = seq.truth.uv.sel(frame=LAST, camera="cam1", marker=marker).values + [1.0, -1.0]
            click_image_pixel(page, kernel, 1, marker, fix, boxes)
            kernel.wait_for("len(wb.tracker.corrections)", 1, timeout=30)
            shot(page, "05_corrected")
            page.locator(".batbench-workbench button", has_text="Save").click()
            saved = kernel.wait_for("str(wb.output) if wb.output.is_file() else None",
                                    str(lab["output"] / "result.nc"), timeout=60)
            shot(page, "06_saved")
            assert canvas_boxes(page, 4) == boxes, "the views moved while the session went on"
            state = kernel.value(
                "dict(clicked=[[float(x) for x in wb.tracker.ds.observed_uv.sel(frame=0)"
                ".values[c, m]] for c in range(4) for m in range(32)], "
                "source=wb.tracker.ds.observed_source.sel(frame=0).values.tolist(), "
                "correction=[str(wb.tracker.ds.correction_marker.values[0]), "
                "int(wb.tracker.ds.correction_frame.values[0]), "
                "str(wb.tracker.ds.correction_camera.values[0])], status=wb.status)")
        finally:
            browser.close()

    true0 = seq.truth.uv.sel(frame=0).transpose("camera", "marker", "uv_axis").values
    used = np.array(state["clicked"]).reshape(4, 32, 2)
    source = np.array(state["source"])
    clicked = np.zeros((4, 32), bool)
    for m in MARKERS:
        clicked[list(CAMERAS), names.index(m)] = True
    # the 40 clicks are the fit's user measurements: each where it was clicked, give or take
    # the browser's whole CSS pixels (a quarter of the image's here) and the snap to a corner
    # (6 px at most); snapping puts most of them on the rendered marker, nearer than the noise
    assert (source[clicked] == 3).all() and (source[~clicked] == 0).all()
    moved = np.linalg.norm(used - intended, axis=-1)[clicked]
    assert moved.max() < 6.0 + 3.0, moved
    err = np.linalg.norm(used - true0, axis=-1)[clicked]
    assert np.median(err) < 0.5, err
    assert state["correction"] == [marker, LAST, "cam1"], state
    back = open_track(saved)
    assert list(back.correction_marker.values) == [marker]
    assert int(back.q.notnull().all("dof").sum()) == LAST + 1    # frames 0..LAST tracked
    np.testing.assert_allclose(back.click_uv.values[clicked], used[clicked])
