"""Nothing entered is lost (issue 12, item 4): a kernel killed between clicks loses no click.

A real IPython kernel (jupyter_client) opens the workbench and clicks; the test kills it with
SIGKILL between two clicks (no atexit, no flush), starts a fresh kernel and opens the workbench
again on the same sidecar: the clicks made before the kill must come back, exactly.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import jupyter_client

SETUP = """
import numpy as np
from batbench.io import open_sequence
from batbench.widgets import Workbench
seq = open_sequence({sample!r})
wb = Workbench(seq, mode="markers", autosave={sidecar!r}, clicks=False)
"""

CLICK = """
wb.select_marker({marker!r})
wb.click({camera}, seq.truth.uv.sel(frame=0, camera={camera_name!r}, marker={marker!r}).values
         + np.array({offset!r}))
"""


def run(client, code):
    """Execute ``code``; return its stdout; fail on an error in the kernel."""
    out, errors = [], []

    def hook(msg):
        if msg["msg_type"] == "stream":
            out.append(msg["content"]["text"])
        elif msg["msg_type"] == "error":
            errors.append("\n".join(msg["content"]["traceback"]))

    reply = client.execute_interactive(code, timeout=120, output_hook=hook)
    assert reply["content"]["status"] == "ok", "\n".join(errors)
    return "".join(out)


def start_kernel():
    km = jupyter_client.KernelManager(kernel_name="python3")
    km.kernel_spec.argv[0] = sys.executable          # this venv's python, not the system's
    km.start_kernel(env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, cwd=os.getcwd())
    client = km.client()
    client.start_channels()
    client.wait_for_ready(timeout=120)
    return km, client


def test_clicks_survive_a_killed_kernel(tmp_path):
    sample = os.path.abspath("data_samples/sample_flight")
    sidecar = str(tmp_path / "flight.workbench.json")
    clicks = [("body_front", 0, "cam0", [0.3, -0.2]), ("body_front", 1, "cam1", [0.1, 0.4]),
              ("left_shoulder", 0, "cam0", [-0.5, 0.2])]
    km, client = start_kernel()
    try:
        run(client, SETUP.format(sample=sample, sidecar=sidecar))
        for marker, camera, name, offset in clicks:
            run(client, CLICK.format(marker=marker, camera=camera, camera_name=name,
                                     offset=offset))
        before = json.loads(run(client, "import json; print(json.dumps({f'{c}/{m}': list(uv) "
                                        "for (c, m), uv in wb.clicks.items()}))"))
    finally:
        client.stop_channels()
        km.signal_kernel(signal.SIGKILL)               # nothing in the kernel gets to clean up
        for _ in range(100):
            if not km.is_alive():
                break
            time.sleep(0.05)
        km.cleanup_resources()
    assert not km.is_alive()
    assert len(before) == 3

    km, client = start_kernel()
    try:
        run(client, SETUP.format(sample=sample, sidecar=sidecar))
        after = json.loads(run(client, "import json; print(json.dumps({f'{c}/{m}': list(uv) "
                                       "for (c, m), uv in wb.clicks.items()}))"))
        status = run(client, "print(wb.status)")
    finally:
        client.stop_channels()
        km.shutdown_kernel(now=True)
    assert after == before                             # bit for bit (JSON keeps all digits)
    assert "restored 3 click(s)" in status
