"""Shared pytest fixtures."""

import importlib
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session")
def realdata_dir() -> Path:
    """The shared real-data folder ``../shared/realdata`` beside the repository, or skip."""
    path = Path(__file__).resolve().parents[2] / "shared" / "realdata"
    if not path.is_dir():
        pytest.skip(f"{path} absent: real-data oracles need ../shared/realdata beside the "
                    "repository")
    return path


@pytest.fixture(scope="session")
def benchmarks():
    """Import a script of ``benchmarks/`` as a module: ``benchmarks("real_data")``.

    The folder stays on ``sys.path`` for the session, as when the script runs (the scripts
    import their siblings by name, e.g. ``from flight_kinds import KINDS``).
    """
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
        yield importlib.import_module


@pytest.fixture(scope="module")
def dltdv_files(sequence, tmp_path_factory):
    """A sequence's observations as another lab would hand them over: DLTdv 5-7 files.

    Uses the requesting module's own ``sequence`` fixture (an opened simulated sequence).
    The folder holds ``dltCoefs.csv`` (11 x C, bottom-left, 1-based), ``xypts.csv`` (the
    observations in that convention), ``map.toml`` (``pt<k>`` -> the model's markers) and
    ``profile.txt`` (an easyWand profile without distortion, for the image sizes).
    """
    from batbench.cameras import camera_to_dlt
    from batbench.io import write_dlt_coefficients, write_dltdv_points

    d = tmp_path_factory.mktemp("dltdv")
    rig = sequence.rig
    heights = np.array([c.size[1] for c in rig], dtype=float)
    coefs = np.stack([camera_to_dlt(c, origin="bottom-left", index_base=1) for c in rig])
    write_dlt_coefficients(d / "dltCoefs.csv", coefs)
    obs = sequence.observations
    uv = obs.uv.transpose("frame", "camera", "marker", "uv_axis").values
    names = [f"pt{k + 1}" for k in range(uv.shape[2])]
    write_dltdv_points(d / "xypts.csv", names, uv, origin="bottom-left", index_base=1,
                       image_height=heights, axis_labels="XY")
    lines = ["[markers]"] + [f'{n} = "{m}"' for n, m in zip(names, obs.marker.values,
                                                            strict=True)]
    (d / "map.toml").write_text("\n".join(lines) + "\n")
    w, h = rig[0].size
    (d / "profile.txt").write_text("".join(
        f"{k + 1} {c.K[0, 0]:.6f} {w} {h} {c.K[0, 2] + 1:.6f} {h - c.K[1, 2]:.6f} 1 0 0 0 0 0\n"
        for k, c in enumerate(rig)))
    return d
