"""3D marker tables (NAME_X, NAME_Y, NAME_Z CSV): round trip, axes, errors, the real Brown files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from batbench.errors import FormatError
from batbench.io import BROWN_TO_BATBENCH_AXES, read_marker_table

BROWN = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "brown_bat_3d"


def test_round_trip_with_units_axes_and_gaps(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.normal(0, 10, (5, 2, 3))
    xyz[2, 1] = np.nan
    path = tmp_path / "t.csv"
    rows = [",".join(f"{m}_{a}" for m in ("a", "b") for a in "XYZ")]
    rows += [",".join(" NaN " if np.isnan(v) else repr(float(v)) for v in r.ravel()) for r in xyz]
    rows[2] = rows[2].rsplit(",", 1)[0] + ","                 # an empty cell is missing too
    xyz[1, 1] = np.nan                  # ... and a point missing a coordinate is missing
    path.write_text("\n".join(rows) + "\n")
    t = read_marker_table(path, units="cm", axes=BROWN_TO_BATBENCH_AXES)
    assert t.names == ("a", "b")
    expected = np.stack([xyz[..., 0], xyz[..., 2], xyz[..., 1]], -1) / 100
    np.testing.assert_allclose(t.xyz, expected)
    np.testing.assert_allclose(t["b"], expected[:, 1])
    assert "cm -> m" in t.convention


@pytest.mark.parametrize("text, message", [
    ("a_X,a_Y\n1,2\n", "triples"),
    ("a_X,a_Y,b_Z\n1,2,3\n", "not one marker's"),
    ("a_X,a_Y,a_Z\n1,x,3\n", "'x', not a number"),
    ("a_X,a_Y,a_Z\n1,2\n", "row 2 has 2 cells"),
    ("a_X,a_Y,a_Z\n", "at least one row"),
])
def test_bad_tables_are_named_errors(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FormatError, match=message):
        read_marker_table(path)
    with pytest.raises(FormatError, match="units"):
        read_marker_table(path, units="inch")


def test_real_brown_flight_forearm_length():
    """README fact: the elbow-wrist distance is 6.23 cm, sd 0.15 cm, over flight 01."""
    path = BROWN / "BatData_Riskin_Cynopterus_01.csv"
    if not path.exists():
        pytest.skip(f"real data not here: {BROWN} is absent (it sits beside the repository)")
    t = read_marker_table(path, units="cm", axes=BROWN_TO_BATBENCH_AXES)
    d = np.linalg.norm(t["elbR"] - t["wstR"], axis=-1)
    assert abs(np.nanmean(d) - 0.0623) < 0.0005 and abs(np.nanstd(d) - 0.0015) < 0.0003
    # right wing towards -Y in batbench's world: the wrist is right of the sternum; the bat is
    # upright: shoulders above the sternum, ankles below the shoulders, head forward
    assert np.nanmean(t["wstR"][:, 1] - t["str"][:, 1]) < -0.02
    assert np.nanmean(t["shdR"][:, 2] - t["str"][:, 2]) > 0.005
    assert np.nanmean(t["ankR"][:, 2] - t["shdR"][:, 2]) < -0.01
    assert np.nanmean(t["str"][:, 0] - t["lmb"][:, 0]) > 0.01
