"""Round trip through aniposelib itself (issue 13): aniposelib loads the ``calibration.toml`` we
write and projects and triangulates like us, and we read the file aniposelib dumps.

aniposelib needs ``opencv-contrib-python`` (it would replace the headless OpenCV batbench
uses), numba and jax, so it lives in a venv of its own (``make test`` builds
``.venv-aniposelib``) and runs here as a subprocess; ``BATBENCH_ANIPOSELIB_PYTHON`` names its
interpreter. Without that interpreter the test fails rather than skips: the round trip is what
the issue asks for. ``tests/aniposelib_reference.py`` restates the same model for the faster
unit tests of ``test_calibration_formats.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from calibration_rigs import make_rig

from batbench.cameras import triangulate
from batbench.io import read_calibration, write_calibration

REPO = Path(__file__).resolve().parents[1]

# Run inside the aniposelib venv: load a calibration, project points, triangulate pixels,
# and dump the group again (aniposelib's own writer).
SCRIPT = r"""
import json, sys
import numpy as np
import aniposelib
from aniposelib.cameras import CameraGroup
calib, xyz_path, uv_path, out, dumped = sys.argv[1:6]
cg = CameraGroup.load(calib)
xyz = np.load(xyz_path)
uv = np.load(uv_path)
np.save(out + "_proj.npy", cg.project(xyz))
np.save(out + "_tri.npy", cg.triangulate(uv, undistort=True))
cg.dump(dumped)
print(json.dumps({"names": cg.get_names(), "version": aniposelib.__version__}))
"""


def aniposelib_python() -> Path:
    exe = Path(os.environ.get("BATBENCH_ANIPOSELIB_PYTHON",
                              REPO / ".venv-aniposelib" / "bin" / "python"))
    if not exe.is_file():
        pytest.fail(f"aniposelib's interpreter {exe} is missing: run `make test` (it builds "
                    ".venv-aniposelib) or set BATBENCH_ANIPOSELIB_PYTHON to a Python with "
                    "aniposelib installed")
    return exe


@pytest.mark.parametrize("n_cameras", [4, 12])
def test_aniposelib_loads_projects_and_triangulates_like_us(tmp_path, n_cameras):
    rig = make_rig(n_cameras, dist=[-0.05, 0.01, 0.0008, -0.0005, 0.002])
    calib = tmp_path / "calibration.toml"
    write_calibration(rig, calib)
    rng = np.random.default_rng(n_cameras)
    xyz = rng.uniform(-0.4, 0.4, (150, 3)) + [0, 0, 0.1]
    ours = rig.project(xyz)                                        # (C, N, 2) px
    uv = ours.copy()
    hidden = rng.random(uv.shape[:2]) < 0.3
    hidden[:2] = False                                             # two views of every point
    uv[hidden] = np.nan
    np.save(tmp_path / "xyz.npy", xyz)
    np.save(tmp_path / "uv.npy", uv)
    (tmp_path / "run.py").write_text(SCRIPT)
    dumped = tmp_path / "dumped.toml"
    done = subprocess.run(
        [str(aniposelib_python()), str(tmp_path / "run.py"), str(calib),
         str(tmp_path / "xyz.npy"), str(tmp_path / "uv.npy"), str(tmp_path / "out"),
         str(dumped)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    info = json.loads(done.stdout.strip().splitlines()[-1])
    # camera order survives aniposelib's sorted() load of the section names (cam_10 < cam_2)
    assert info["names"] == list(rig.names)
    np.testing.assert_allclose(np.load(tmp_path / "out_proj.npy"), ours, atol=1e-6)
    theirs = np.load(tmp_path / "out_tri.npy")                     # (N, 3) m
    np.testing.assert_allclose(theirs, xyz, atol=1e-5)
    np.testing.assert_allclose(triangulate(rig, uv), theirs, atol=1e-5)
    # and back: the file aniposelib writes reads as the same rig (compared camera by camera
    # by name, since aniposelib's own dump of 11+ cameras is not in rig order when sorted)
    back = read_calibration(dumped)
    assert sorted(back.names) == sorted(rig.names)
    by_name = dict(zip(back.names, back.project(xyz), strict=True))
    for name, proj in zip(rig.names, ours, strict=True):
        np.testing.assert_allclose(by_name[name], proj, atol=1e-6)
