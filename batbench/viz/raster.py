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
from matplotlib.artist import Artist
from matplotlib.colors import to_rgba

__all__ = ["Layer", "PaintedLayers", "dash_segments", "paint_layers", "paste", "pixel_box",
           "screen_to_patch"]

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


def _polygons_px(data: np.ndarray, to_px) -> np.ndarray:
    """``(n, V, D)`` polygons in data coordinates to ``(n, V, 2)`` canvas pixels."""
    n, v, dim = data.shape
    return to_px(data.reshape(-1, dim)).reshape(n, v, 2)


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
    kind : {"lines", "markers", "polygons"}
        Polylines, one marker per point, or filled polygons (``(n, V, D)`` data).
    color : color
        Line colour, the markers' default face/line colour, or the polygons' fill.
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
    edgecolor : color or None
        The disc's edge (None: none).
    alpha : float
        Opacity of filled polygons (composited over what is painted below them); lines and
        markers are opaque.
    label : str
        What the layer shows, for people and tests.

    Attributes
    ----------
    data : list of (n_i, D) ndarray or (n, V, D) ndarray or (n, D) ndarray
        Polylines (lines, polygons), or points (markers); data coordinates (D = 2, or 3 for
        a 3D axes' :class:`PaintedLayers`).
    colors : list of color, optional
        Per-point face colours of a marker layer (default ``color``).
    visible : bool
    """

    def __init__(self, kind: str, *, color, linewidth: float = 1.0, closed: bool = False,
                 dashes: tuple[float, float] | None = None, marker: str = "o",
                 size: float = 16.0, edgecolor="black", alpha: float = 1.0,
                 label: str = ""):
        if kind not in ("lines", "markers", "polygons"):
            raise ValueError(f"kind must be 'lines', 'markers' or 'polygons', not {kind!r}")
        self.kind, self.label = kind, label
        self.color = _rgba255(color)
        self.edgecolor = None if edgecolor is None else _rgba255(edgecolor)
        self.linewidth, self.closed, self.dashes = float(linewidth), bool(closed), dashes
        self.marker, self.size, self.alpha = marker, float(size), float(alpha)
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
        if self.kind == "polygons":
            self._fill(canvas, to_px)
            return
        if self.kind == "lines":
            if isinstance(self.data, np.ndarray) and self.data.ndim == 3:     # (n, V, D)
                polys = _polygons_px(self.data, to_px)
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
        data = np.asarray(self.data, float)
        centres = to_px(data.reshape(-1, data.shape[-1]))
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
                if self.edgecolor is not None:
                    cv2.circle(canvas, (x, y), edge, self.edgecolor, 1, cv2.LINE_AA, _SHIFT)
                cv2.circle(canvas, (x, y), r, face, -1, cv2.LINE_AA, _SHIFT)

    def _fill(self, canvas, to_px) -> None:
        """Polygons filled anti-aliased, composited at ``alpha`` over the canvas ("over")."""
        import cv2

        polys = _polygons_px(np.asarray(self.data, float), to_px)
        # only the polygons' bounding box is composited (the animal, not the whole view)
        lo = np.clip(np.floor(polys.reshape(-1, 2).min(0)).astype(int) - 1, 0, None)
        hi = np.minimum(np.ceil(polys.reshape(-1, 2).max(0)).astype(int) + 2,
                        (canvas.shape[1], canvas.shape[0]))
        if np.any(hi <= lo):
            return
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillPoly(mask, _fixed(polys - lo), 255, cv2.LINE_AA, _SHIFT)
        region = canvas[lo[1]:hi[1], lo[0]:hi[0]]
        if not region[..., 3].any():             # nothing below: no compositing needed
            cover = mask > 0
            region[cover, :3] = self.color[:3]
            region[..., 3] = cv2.multiply(mask, self.alpha, dtype=cv2.CV_8U)
            return
        a = (mask.astype(np.float32) * (self.alpha / 255.0))[..., None]
        dst_a = region[..., 3:].astype(np.float32) / 255.0
        out_a = a + dst_a * (1.0 - a)
        rgb = np.asarray(self.color[:3], np.float32)
        with np.errstate(invalid="ignore", divide="ignore"):
            out_rgb = (rgb * a + region[..., :3] * (dst_a * (1.0 - a))) / out_a
        region[..., :3] = np.where(out_a > 0, np.rint(out_rgb), region[..., :3]).astype(np.uint8)
        region[..., 3:] = np.rint(255.0 * out_a).astype(np.uint8)


class PaintedLayers(Artist):
    """Layers painted with OpenCV into one transparent RGBA image over the axes' box.

    For axes that show no image of their own: a 3D axes' skeleton (:class:`Skeleton3D`),
    where bones, membranes and markers as mplot3d collections took 5 ms of a frame step.
    Layers hold data coordinates: ``(..., 2)`` for 2D axes, ``(..., 3)`` for 3D axes, which
    are projected with the axes' current projection (``axes.M``, set by each 3D draw), so
    rotating the view by mouse works as with mplot3d's own artists. There is no depth
    sorting: layers are painted in order (first is lowest).

    Parameters
    ----------
    layers : sequence of Layer
    """

    def __init__(self, layers=()):
        super().__init__()
        self.layers = list(layers)

    def draw(self, renderer):
        if not self.get_visible() or self.axes is None:
            return
        x0, y0, w, h = pixel_box(self.axes)
        if not any(layer.visible for layer in self.layers) or w < 1 or h < 1:
            return
        canvas = np.zeros((h, w, 4), np.uint8)
        paint_layers(self.layers, canvas, self.axes, (x0, y0, w, h), renderer)
        paste(renderer, self.axes, (x0, y0), canvas)
        self.stale = False


def pixel_box(axes) -> tuple[int, int, int, int]:
    """``(x0, y0, w, h)``: the whole display pixels covering ``axes`` (y up)."""
    box = axes.bbox
    x0, y0 = int(np.floor(box.x0)), int(np.floor(box.y0))
    return x0, y0, int(np.ceil(box.x1)) - x0, int(np.ceil(box.y1)) - y0


def paint_layers(layers, canvas, axes, box, renderer) -> None:
    """Paint the visible ``layers`` into ``canvas`` (the RGBA pixels of ``box`` =
    :func:`pixel_box` of ``axes``, rows top first), data mapped by the axes' transform (3D
    data projected first with the 3D axes' current ``M``)."""
    x0, y0, _, h = box
    trans = axes.transData

    def to_px(xy):
        if xy.shape[-1] == 3:                       # 3D axes: project first
            from mpl_toolkits.mplot3d import proj3d

            px, py, _ = proj3d.proj_transform(xy[:, 0], xy[:, 1], xy[:, 2], axes.M)
            xy = np.column_stack([px, py])
        return screen_to_patch(trans.transform(xy), x0, y0, h)

    px_per_pt = renderer.points_to_pixels(1.0)
    for layer in layers:
        if layer.visible:
            layer.paint(canvas, to_px, px_per_pt)


def paste(renderer, axes, origin, pixels, alpha=None) -> None:
    """Draw RGBA ``pixels`` (rows top first) with their bottom-left at display ``origin``,
    clipped to ``axes``."""
    gc = renderer.new_gc()
    gc.set_clip_rectangle(axes.bbox)
    gc.set_alpha(alpha)
    renderer.draw_image(gc, origin[0], origin[1], pixels[::-1])    # the renderer: bottom-up
    gc.restore()


def screen_to_patch(display: np.ndarray, x0: int, y0: int, h: int) -> np.ndarray:
    """Display coordinates ``(n, 2)`` (x right, y up) to the column and row of a patch
    whose bottom-left display pixel is ``(x0, y0)`` and whose height is ``h`` (row 0 the
    top row; pixel centres at integers)."""
    return np.stack([display[:, 0] - x0 - 0.5, y0 + h - 0.5 - display[:, 1]], axis=-1)
