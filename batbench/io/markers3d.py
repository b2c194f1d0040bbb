"""3D marker trajectories as labs export them: CSV, one row per frame, ``NAME_X, NAME_Y, NAME_Z``.

The Brown University bat-flight group's ``BatData_*.csv`` files (and many motion-capture
exports) have this layout. The reader converts units and axes once, at the edge, into
batbench's world convention (metres, right-handed, z up) and says what it assumed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from batbench.errors import FormatError

__all__ = ["MarkerTable", "read_marker_table", "BROWN_TO_BATBENCH_AXES"]

_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_COLUMN = re.compile(r"^(?P<name>.+)_(?P<axis>[XYZxyz])$")

#: The Brown bat-flight files' frame to batbench's z-up world: X = x (forward), Y = z (the
#: right wing extends towards -z), Z = y (up). The data's README takes y as down, which would
#: make the frame right-handed, but then in all four flights the shoulder marker sits 11 mm
#: BELOW the sternum and the ankles 20-30 mm ABOVE the shoulder: the bat would fly on its back.
#: With y up it is a bat, and the file's frame is left-handed; this matrix is then a
#: reflection (determinant -1), which keeps the right wing a right wing.
BROWN_TO_BATBENCH_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class MarkerTable:
    """3D marker trajectories.

    Attributes
    ----------
    names : tuple of str
        Marker names as the file spells them (the ``_X/_Y/_Z`` suffix removed).
    xyz : (n_frame, n_marker, 3) ndarray
        Positions, metres, batbench world axes; NaN where not reconstructed.
    convention : str
        The units and axis change applied.
    """

    names: tuple[str, ...]
    xyz: np.ndarray
    convention: str

    def __getitem__(self, name: str) -> np.ndarray:
        """Trajectory ``(n_frame, 3)`` of one marker, metres."""
        try:
            return self.xyz[:, self.names.index(name)]
        except ValueError:
            raise FormatError(f"no marker {name!r}; the table has {', '.join(self.names)}") \
                from None


def read_marker_table(path, *, units: str = "m", axes=None) -> MarkerTable:
    """Read a CSV of 3D marker trajectories with ``NAME_X, NAME_Y, NAME_Z`` columns.

    Parameters
    ----------
    path : str or Path
    units : {"m", "cm", "mm"}
        Units of the file's numbers.
    axes : (3, 3) array_like, optional
        Orthonormal matrix from the file's axes to batbench's right-handed world axes
        (``world = axes @ file``), e.g. :data:`BROWN_TO_BATBENCH_AXES`; default the identity.
        A reflection (determinant -1) is allowed: it is what a file written in a left-handed
        frame needs.

    Returns
    -------
    MarkerTable

    Raises
    ------
    FormatError
        Unknown units, a header that is not NAME_X/NAME_Y/NAME_Z triples, a cell that is not a
        number (``NaN`` is a number), rows of the wrong length, or a file with no rows.
    """
    path = Path(path)
    if units not in _UNITS:
        raise FormatError(f"units must be one of {sorted(_UNITS)}, got {units!r}")
    R = np.eye(3) if axes is None else np.asarray(axes, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3)):
        raise FormatError("axes must be an orthonormal 3x3 matrix (a rotation, or a reflection "
                          "for a file in a left-handed frame)")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not UTF-8 text; save the table as UTF-8 CSV") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot read the marker table ({exc.strerror})") from None
    lines = [ln for ln in lines if ln.strip()]
    if len(lines) < 2:
        raise FormatError(f"{path}: a header and at least one row of numbers are needed")
    header = [h.strip() for h in lines[0].split(",")]
    if len(header) % 3:
        raise FormatError(f"{path}: {len(header)} columns; expected NAME_X, NAME_Y, NAME_Z "
                          "triples")
    names = []
    for k in range(0, len(header), 3):
        parts = [_COLUMN.match(h) for h in header[k:k + 3]]
        if not all(parts) or len({p["name"] for p in parts}) != 1 or \
                [p["axis"].upper() for p in parts] != ["X", "Y", "Z"]:
            raise FormatError(f"{path}: columns {header[k:k + 3]} are not one marker's "
                              "NAME_X, NAME_Y, NAME_Z")
        names.append(parts[0]["name"])
    rows = []
    for r, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if len(cells) != len(header):
            raise FormatError(f"{path}: row {r} has {len(cells)} cells, the header "
                              f"{len(header)}")
        try:   # an empty cell is a marker not reconstructed, as NaN is (the Brown files end so)
            rows.append([float(c) if c.strip() else np.nan for c in cells])
        except ValueError:
            bad = next(c for c in cells if c.strip() and not _is_number(c))
            raise FormatError(f"{path}: row {r} has {bad.strip()!r}, not a number") from None
    xyz = np.array(rows).reshape(len(rows), len(names), 3) * _UNITS[units]
    xyz[~np.isfinite(xyz).all(-1)] = np.nan          # a point missing a coordinate is missing
    xyz = xyz @ R.T
    convention = f"file units {units} -> m" + ("" if axes is None else
                                               f"; world = {R.tolist()} @ file axes")
    return MarkerTable(names=tuple(names), xyz=xyz, convention=convention)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
