"""Overlay layers painted with OpenCV into the pixels of an interactive view.

A camera view of the workbench carries up to nine overlays (skeleton, 2σ ellipses and their
outline, occluded ellipses, epipolar curves, click residuals, measurements, clicks, the
selected marker's ring). Drawn as matplotlib collections, they took 13 ms of each frame step
for the four views of the sample (0.3–0.7 ms a collection, most of it Python around the Agg
call), as long as the rest of the views' redraw. The view's image is already an RGBA patch at
the screen's resolution (:class:`batbench.viz.ScreenImage`); painting the overlays into a copy of
it with OpenCV's anti-aliased primitives costs a fraction of a millisecond a view.

What differs from matplotlib's rendering, decided for speed and kept small: line widths are
whole pixels (at least 1), colours are opaque (no alpha), and dashes restart at every
polyline. Geometry is in data coordinates (image pixels for a camera view); widths, dash
lengths and marker sizes are in points, as in matplotlib, and scale with the figure's dpi.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import numpy as np
from matplotlib.colors import to_rgba

__all__ = ["Layer", "dash_segments"]

_SHIFT = 4                       # OpenCV fixed point: coordinates in 1/16 px
_ONE = 1 << _SHIFT
_FAR = 1e6                       # px; beyond this a point is off any screen (int32 safety)


def _rgba255(color) -> tuple:
    """An opaque colour as OpenCV's 0-255 tuple (RGBA order, as the view's pixels)."""
    try:
        return _rgba255_cached(color)           # names and hex strings: a step's colours
    except TypeError:                           # unhashable (an array)
        return _rgba255_cached(tuple(np.ravel(color)))


@functools.lru_cache(maxsize=256)
def _rgba255_cached(color) -> tuple:
    r, g, b, _ = to_rgba(color)
    return (int(round(255 * r)), int(round(255 * g)), int(round(255 * b)), 255)


def _fixed(points: np.ndarray) -> np.ndarray:
    """Pixel coordinates as OpenCV's fixed-point int32 (``shift=_SHIFT``)."""
    return np.round(np.clip(points, -_FAR, _FAR) * _ONE).astype(np.int32)


def _polylines(canvas, fixed, closed: bool, color, width: int) -> None:
    """``cv2.polylines`` anti-aliased, ``width`` px wide.

    OpenCV's thick anti-aliased lines are drawn as polygons, 1.3 ms for the 26 ellipses of a
    view against 0.08 ms at width 1; a wider line is the 1 px line drawn at a few offsets
    (the centre and four points ``(width - 1) / 2`` px away), 0.4 ms, looking the same at
    these widths (2–3 px).
    """
    import cv2

    if width <= 1:
        cv2.polylines(canvas, fixed, closed, color, 1, cv2.LINE_AA, _SHIFT)
        return
    d = int(round(0.5 * (width - 1) * _ONE))
    for offset in ((0, 0), (d, 0), (-d, 0), (0, d), (0, -d)):
        shifted = fixed + np.array(offset, np.int32) if isinstance(fixed, np.ndarray) else \
            [p + np.array(offset, np.int32) for p in fixed]
        cv2.polylines(canvas, shifted, closed, color, 1, cv2.LINE_AA, _SHIFT)


def dash_segments(polylines: Sequence[np.ndarray], on: float, off: float, *,
                  closed: bool = False) -> np.ndarray:
    """The "on" pieces of a dash pattern along polylines, as straight segments.

    Parameters
    ----------
    polylines : sequence of (n_i, 2) ndarray
        Vertices, px. Each polyline starts the pattern anew.
    on, off : float
        Lengths of a dash and of the gap after it, px (``on + off > 0``).
    closed : bool, keyword-only
        Close each polyline (last vertex back to the first).

    Returns
    -------
    (n_segment, 2, 2) ndarray
        Start and end of each piece of a dash, px. A dash running over a vertex is split
        there (two pieces meeting at the vertex).

    Examples
    --------
    >>> dash_segments([np.array([[0.0, 0.0], [10.0, 0.0]])], 3.0, 2.0).tolist()
    [[[0.0, 0.0], [3.0, 0.0]], [[5.0, 0.0], [8.0, 0.0]]]
    """
    period = float(on) + float(off)
    starts, ends, s0 = [], [], []
    for p in polylines:
        p = np.asarray(p, dtype=float).reshape(-1, 2)
        if len(p) < 2:
            continue
        if closed:
            p = np.concatenate([p, p[:1]])
        length = np.hypot(*(p[1:] - p[:-1]).T)
        starts.append(p[:-1])
        ends.append(p[1:])
        s0.append(np.concatenate([[0.0], np.cumsum(length)[:-1]]))
    if not starts:
        return np.empty((0, 2, 2))
    a, b, s0 = np.concatenate(starts), np.concatenate(ends), np.concatenate(s0)
    length = np.hypot(*(b - a).T)
    s1 = s0 + length
    k0 = np.floor(s0 / period)
    pieces = []
    # each edge meets the dashes k0 .. floor(s1 / period): one to a few of them
    for j in range(int(np.max(np.floor(s1 / period) - k0)) + 1):
        dash = (k0 + j) * period
        lo, hi = np.maximum(s0, dash), np.minimum(s1, dash + on)
        keep = (hi > lo) & (length > 0)
        if not keep.any():
            continue
        d = (b - a)[keep] / length[keep, None]
        base = a[keep] - s0[keep, None] * d
        pieces.append(np.stack([base + lo[keep, None] * d, base + hi[keep, None] * d], 1))
    return np.concatenate(pieces) if pieces else np.empty((0, 2, 2))


class Layer:
    """One overlay of a view: geometry in data coordinates and a matplotlib-like style.

    Parameters
    ----------
    kind : {"lines", "markers"}
        Polylines, or one marker per point.
    color : color
        Line colour, or the markers' default face/line colour.
    linewidth : float
        Points.
    closed : bool
        Polylines closed (polygons).
    dashes : (float, float), optional
        Dash and gap lengths, points; default solid.
    marker : {"o", "+", "ring"}
        For markers: a disc with a dark edge, a plus, or an open circle.
    size : float
        Marker size as matplotlib's scatter ``s``: its area, points².
    edgecolor : color
        The disc's edge.
    label : str
        What the layer shows, for people and tests.

    Attributes
    ----------
    data : list of (n_i, 2) ndarray or (n, V, 2) ndarray or (n, 2) ndarray
        Polylines (lines), or points (markers); data coordinates.
    colors : list of color, optional
        Per-point face colours of a marker layer (default ``color``).
    visible : bool
    """

    def __init__(self, kind: str, *, color, linewidth: float = 1.0, closed: bool = False,
                 dashes: tuple[float, float] | None = None, marker: str = "o",
                 size: float = 16.0, edgecolor="black", label: str = ""):
        if kind not in ("lines", "markers"):
            raise ValueError(f"kind must be 'lines' or 'markers', not {kind!r}")
        self.kind, self.label = kind, label
        self.color, self.edgecolor = _rgba255(color), _rgba255(edgecolor)
        self.linewidth, self.closed, self.dashes = float(linewidth), bool(closed), dashes
        self.marker, self.size = marker, float(size)
        self.data: list | np.ndarray = np.empty((0, 2))
        self.colors = None
        self.visible = False

    def set_data(self, data, colors=None) -> None:
        """New geometry (and per-point colours of markers); hidden while it is empty."""
        self.data = data
        self.colors = None if colors is None else [_rgba255(c) for c in colors]
        self.visible = len(data) > 0

    def paint(self, canvas: np.ndarray, to_px: Callable[[np.ndarray], np.ndarray],
              px_per_pt: float) -> None:
        """Paint into ``canvas`` ((H, W, 4) uint8 RGBA, rows top first).

        ``to_px`` maps ``(n, 2)`` data coordinates to the canvas's pixel coordinates (column,
        row; pixel centres at integers); ``px_per_pt`` is the figure's dpi / 72.
        """
        import cv2

        if not self.visible:
            return
        width = max(1, int(round(self.linewidth * px_per_pt)))
        if self.kind == "lines":
            if isinstance(self.data, np.ndarray) and self.data.ndim == 3:     # (n, V, 2)
                n, v = self.data.shape[:2]
                polys = to_px(self.data.reshape(-1, 2)).reshape(n, v, 2)
            else:
                polys = [to_px(np.asarray(p, float)) for p in self.data]
            if self.dashes is not None:
                on, off = (px_per_pt * d for d in self.dashes)
                segments = dash_segments(polys, on, off, closed=self.closed)
                if len(segments):
                    _polylines(canvas, _fixed(segments), False, self.color, width)
                return
            fixed = _fixed(polys) if isinstance(polys, np.ndarray) else \
                [_fixed(p) for p in polys]
            _polylines(canvas, fixed, self.closed, self.color, width)
            return
        centres = to_px(np.asarray(self.data, float).reshape(-1, 2))
        radius = 0.5 * np.sqrt(self.size) * px_per_pt                 # s is an area, pt²
        fixed = _fixed(centres)
        if self.marker == "+":
            arm = np.array([[radius, 0.0], [0.0, radius]])
            segments = np.concatenate([np.stack([centres - a, centres + a], 1) for a in arm])
            _polylines(canvas, _fixed(segments), False, self.color, width)
            return
        r = int(round(radius * _ONE))
        edge = int(round((radius + 0.5) * _ONE))      # a 1 px edge just outside the face
        colors = self.colors or [self.color] * len(fixed)
        for (x, y), face in zip(fixed.tolist(), colors, strict=True):
            if self.marker == "ring":
                cv2.circle(canvas, (x, y), r, self.color, width, cv2.LINE_AA, _SHIFT)
            else:
                cv2.circle(canvas, (x, y), edge, self.edgecolor, 1, cv2.LINE_AA, _SHIFT)
                cv2.circle(canvas, (x, y), r, face, -1, cv2.LINE_AA, _SHIFT)
