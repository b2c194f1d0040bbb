"""Helpers shared by the plotting modules: figures, names for people, colours, checks.

Nothing here changes matplotlib's global state: figures are :class:`matplotlib.figure.Figure`
objects made without pyplot, so they never enter pyplot's figure registry.
"""

from __future__ import annotations

import re

import numpy as np
from matplotlib.figure import Figure

from batbench import schema
from batbench.errors import InputError

__all__ = ["new_figure", "pretty_angle", "pretty_marker", "time_ms", "require", "SOURCE_STYLE",
           "SIDE_COLORS", "wrap_degrees"]

# Okabe–Ito palette: distinguishable with the common colour-vision deficiencies.
OKABE_ITO = {
    "black": "#000000", "orange": "#E69F00", "sky": "#56B4E9", "green": "#009E73",
    "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00", "purple": "#CC79A7",
}

#: colour and legend label of each measurement source (``schema.Source``)
SOURCE_STYLE = {
    schema.Source.CORNER: (OKABE_ITO["sky"], "corner (Harris)"),
    schema.Source.FLOW: (OKABE_ITO["orange"], "optical flow"),
    schema.Source.USER: (OKABE_ITO["purple"], "user click"),
    schema.Source.IMPORTED: (OKABE_ITO["green"], "imported"),
    schema.Source.SIMULATED: (OKABE_ITO["yellow"], "simulated"),
}

#: colours of the left side, the right side and the body (markers, traces)
SIDE_COLORS = {"left": OKABE_ITO["blue"], "right": OKABE_ITO["vermillion"], None: "0.15"}

DIVERGED_COLOR = "#C0392B"

_DIGITS = {"d1": "digit I", "d2": "digit II", "d3": "digit III", "d4": "digit IV",
           "d5": "digit V"}
_UPPER = {"mcp": "MCP", "pip": "PIP", "cmc": "CMC", "dip": "DIP"}


def new_figure(figsize, *, fig: Figure | None = None, layout: str = "constrained") -> Figure:
    """``fig`` itself if given (the caller's axes are added to it), else a new Figure.

    The new Figure is not registered with pyplot; it renders inline in Jupyter and saves with
    ``fig.savefig``. Pass ``fig=plt.figure()`` to draw into an interactive (ipympl) figure.
    """
    if fig is not None:
        return fig
    return Figure(figsize=figsize, layout=layout)


def pretty_angle(name: str) -> str:
    """A reader's label for an angle name: ``left_d3_mcp_flexion`` -> ``L digit III MCP flexion``.

    Examples
    --------
    >>> pretty_angle("left_d3_mcp_flexion"), pretty_angle("body_roll")
    ('L digit III MCP flexion', 'body roll')
    """
    words = str(name).split("_")
    out = []
    for i, w in enumerate(words):
        if i == 0 and w in ("left", "right"):
            out.append(w[0].upper())
        elif w in _DIGITS:
            out.append(_DIGITS[w])
        else:
            out.append(_UPPER.get(w, w))
    return " ".join(out)


def pretty_marker(name: str) -> str:
    """Short marker label: ``left_d3_tip`` -> ``L d3 tip``, ``body_front`` -> ``body front``."""
    return re.sub(r"^(left|right) ", lambda m: m.group(1)[0].upper() + " ",
                  str(name).replace("_", " "))


def side_of(name: str) -> str | None:
    """``"left"``, ``"right"`` or None (body) from a marker or angle name."""
    head = str(name).split("_", 1)[0]
    return head if head in ("left", "right") else None


def time_ms(ds) -> np.ndarray:
    """Times of the frames of ``ds`` in milliseconds ``(n_frame,)`` (``time`` coordinate, s)."""
    if schema.TIME in ds.coords:
        return np.asarray(ds[schema.TIME].values, dtype=float) * 1e3
    fps = ds.attrs.get("fps")
    if not fps:
        raise InputError("the Dataset has neither a 'time' coordinate nor an 'fps' attribute; "
                         "build it with batbench.schema so frames have times")
    return np.asarray(ds[schema.FRAME].values, dtype=float) / float(fps) * 1e3


def require(ds, names, what: str) -> None:
    """Raise InputError naming the variables of ``names`` missing from ``ds``."""
    missing = [n for n in names if n not in ds.variables]
    if missing:
        raise InputError(f"{what} needs the variables {missing} (Track Dataset contract, "
                         f"DESIGN.md); the Dataset has {sorted(map(str, ds.data_vars))}")


def wrap_degrees(x):
    """Angles (degrees) wrapped into [-180, 180): differences across the ±180° seam stay small."""
    return (np.asarray(x, dtype=float) + 180.0) % 360.0 - 180.0
