"""One camera image with the tracker's predictions, measurements and the truth on top."""

from __future__ import annotations

import numpy as np
from matplotlib import patheffects
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection

from batbench import schema
from batbench.errors import InputError
from batbench.viz._common import SOURCE_STYLE, new_figure, pretty_marker, require, time_ms
from batbench.viz.raster import Layer, paint_layers, paste, pixel_box

__all__ = ["plot_frame_overlay", "ellipse_polygons", "ScreenImage"]

PREDICTION_COLOR = "#F0E442"   # Okabe–Ito yellow: visible on dark and mid-gray images
_N_ELLIPSE_VERTICES = 48


def ellipse_polygons(center, cov, *, n_sigma: float = 2.0,
                     n_vertices: int = _N_ELLIPSE_VERTICES) -> np.ndarray:
    """Vertices of the n_sigma ellipses of 2D Gaussians, vectorised over markers.

    A point ``x`` is on the ellipse when ``(x - center)ᵀ cov⁻¹ (x - center) = n_sigma²``.

    Parameters
    ----------
    center : (..., 2) array_like
        Means, px.
    cov : (..., 2, 2) array_like
        Symmetric positive semi-definite covariances, px².
    n_sigma : float, keyword-only
        Mahalanobis radius (2: the 2σ ellipse; it holds 86 % of a 2D Gaussian).
    n_vertices : int, keyword-only
        Vertices per polygon.

    Returns
    -------
    (..., n_vertices, 2) ndarray
        Polygon vertices, px.

    Examples
    --------
    >>> v = ellipse_polygons([10.0, 20.0], [[4.0, 0.0], [0.0, 1.0]], n_sigma=1, n_vertices=4)
    >>> np.round(v, 6).tolist()
    [[12.0, 20.0], [10.0, 21.0], [8.0, 20.0], [10.0, 19.0]]
    """
    center = np.asarray(center, dtype=float)
    cov = np.asarray(cov, dtype=float)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    eigval, eigvec = np.linalg.eigh(cov)
    root = eigvec * np.sqrt(np.clip(eigval, 0.0, None))[..., None, :]     # cov = root rootᵀ
    phi = np.linspace(0.0, 2 * np.pi, n_vertices, endpoint=False)
    circle = np.stack([np.cos(phi), np.sin(phi)], axis=-1)                 # (n_vertices, 2)
    # root maps the unit circle onto the 1σ ellipse; align its first axis with the circle's
    # start so that vertex 0 lies on the largest axis (as in the example)
    return center[..., None, :] + n_sigma * np.einsum("...ij,vj->...vi", root[..., ::-1], circle)


def _camera_index(track, camera) -> int:
    names = [str(c) for c in track[schema.CAMERA].values]
    if isinstance(camera, str):
        if camera not in names:
            raise InputError(f"no camera {camera!r} in the track; cameras are {names}")
        return names.index(camera)
    index = int(camera)
    if not -len(names) <= index < len(names):
        raise InputError(f"camera index {camera} out of range for cameras {names}")
    return index % len(names)


def _frame_view(ds, frame, what: str):
    frames = np.asarray(ds[schema.FRAME].values)
    if frame not in frames:
        raise InputError(f"frame {frame} is not in the {what} (frames {frames.min()}–"
                         f"{frames.max()}); frame is the 'frame' coordinate, not a position")
    return ds.sel({schema.FRAME: frame})


def plot_frame_overlay(image, track, frame, camera, *, truth=None, n_sigma: float = 2.0,
                       show_occluded: bool = True, labels: bool = False, crop: bool = False,
                       ax: Axes | None = None) -> Axes:
    """A camera image with predicted 2σ ellipses, measurements by source and the truth.

    Parameters
    ----------
    image : (H, W) uint8 array_like or (H, W, 3) uint8 array_like
        The camera's frame; grayscale is drawn in gray, 0–255. Pixel centres at integer
        coordinates, origin top-left (OpenCV convention), so the overlay aligns exactly.
    track : xarray.Dataset
        Track Dataset with ``predicted_uv``, ``predicted_uv_cov`` (px²) and ``visible``;
        ``observed_uv`` and ``observed_source`` are drawn when present.
    frame : int
        Frame number (value of the ``frame`` coordinate).
    camera : str or int
        Camera name, or its position in ``track.camera``.
    truth : xarray.Dataset, optional
        Truth Dataset with ``uv (frame, camera, marker, uv_axis)``; drawn as small white crosses
        (camera and markers matched by name).
    n_sigma : float, keyword-only
        Mahalanobis radius of the prediction ellipses.
    show_occluded : bool, keyword-only
        Draw the predictions of markers not visible in this camera as dashed ellipses
        (else omit them).
    labels : bool, keyword-only
        Write the marker names next to the predictions.
    crop : bool, keyword-only
        Zoom onto the predictions and measurements (with a margin) instead of the whole image.
    ax : matplotlib.axes.Axes, optional
        Axes to draw into; default a new Figure's.

    Returns
    -------
    matplotlib.axes.Axes
        Its artists carry labels: ``"prediction ±2σ"`` (PolyCollection of the ellipses of the
        visible markers, one polygon each), ``"prediction (occluded)"``, one PathCollection per
        measurement source present (``"corner (Harris)"``, ``"optical flow"``, ``"user click"``,
        ``"imported"``) and ``"truth"``.
    """
    require(track, ["predicted_uv", "predicted_uv_cov", "visible"], "plot_frame_overlay")
    image = np.asarray(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise InputError(f"image must be (H, W) gray or (H, W, 3) colour; got {image.shape}")
    ci = _camera_index(track, camera)
    cam_name = str(track[schema.CAMERA].values[ci])
    at = _frame_view(track, frame, "track").isel({schema.CAMERA: ci})
    markers = [str(m) for m in at[schema.MARKER].values]

    uv = at["predicted_uv"].transpose(schema.MARKER, schema.UV_AXIS).values
    cov = at["predicted_uv_cov"].transpose(schema.MARKER, schema.UV_AXIS, ...).values
    visible = np.nan_to_num(at["visible"].values.astype(float), nan=0.0) > 0.5
    usable = np.all(np.isfinite(uv), axis=-1) & np.all(np.isfinite(cov), axis=(-1, -2))
    if "observed_uv" in at:
        obs = at["observed_uv"].transpose(schema.MARKER, schema.UV_AXIS).values
        source = (at["observed_source"].values.astype(int) if "observed_source" in at
                  else np.full(len(markers), int(schema.Source.NONE)))
    else:
        obs = np.full((len(markers), 2), np.nan)
        source = np.zeros(len(markers), int)
    seen = np.all(np.isfinite(obs), axis=-1)

    h, w = image.shape[:2]
    xlim, ylim = (-0.5, w - 0.5), (h - 0.5, -0.5)
    pts = np.concatenate([uv[usable], obs[seen]])
    if crop and pts.size:
        pad = max(40.0, 0.15 * float(np.max(pts.max(0) - pts.min(0))))
        lo = np.maximum(pts.min(0) - pad, -0.5)
        hi = np.minimum(pts.max(0) + pad, [w - 0.5, h - 0.5])
        xlim, ylim = (lo[0], hi[0]), (hi[1], lo[1])
    if ax is None:
        aspect = (ylim[0] - ylim[1]) / (xlim[1] - xlim[0])
        ax = new_figure((8.0, 8.0 * aspect + 0.8)).add_subplot()
    gray = dict(cmap="gray", vmin=0, vmax=255) if image.ndim == 2 else {}
    ax.imshow(image, interpolation="nearest", **gray)

    polys = ellipse_polygons(np.where(usable[:, None], uv, 0.0),
                             np.where(usable[:, None, None], cov, np.eye(2)), n_sigma=n_sigma)
    outline = [patheffects.withStroke(linewidth=2.2, foreground="black")]
    ax.add_collection(PolyCollection(polys[usable & visible], closed=True, facecolors="none",
                                     edgecolors=PREDICTION_COLOR, linewidths=1.1,
                                     label=f"prediction ±{n_sigma:g}σ", path_effects=outline))
    if show_occluded:
        ax.add_collection(PolyCollection(polys[usable & ~visible], closed=True, facecolors="none",
                                         edgecolors=PREDICTION_COLOR, linewidths=0.9,
                                         linestyles=(0, (3, 3)), alpha=0.8,
                                         label="prediction (occluded)"))

    for value in np.unique(source[seen]):
        color, label = SOURCE_STYLE.get(value, ("white", f"source {value}"))
        pick = seen & (source == value)
        ax.scatter(obs[pick, 0], obs[pick, 1], s=16, marker="o", facecolors=color,
                   edgecolors="black", linewidths=0.6, label=label, zorder=4)

    if truth is not None:
        require(truth, ["uv"], "plot_frame_overlay(truth=...)")
        tv = _frame_view(truth, frame, "truth")
        if cam_name not in [str(c) for c in tv[schema.CAMERA].values]:
            raise InputError(f"camera {cam_name!r} is not in the truth Dataset")
        tuv = (tv["uv"].sel({schema.CAMERA: cam_name})
               .reindex({schema.MARKER: markers})
               .transpose(schema.MARKER, schema.UV_AXIS).values)
        ok = np.all(np.isfinite(tuv), axis=-1)
        ax.scatter(tuv[ok, 0], tuv[ok, 1], s=60, marker="x", color="white", linewidths=1.0,
                   label="truth", zorder=3,
                   path_effects=[patheffects.withStroke(linewidth=2.0, foreground="black")])

    if labels:
        for m in np.flatnonzero(usable):
            ax.annotate(pretty_marker(markers[m]), uv[m], xytext=(6, -6),
                        textcoords="offset points", fontsize=7, color="white",
                        path_effects=outline, annotation_clip=True)

    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    t = time_ms(track.sel({schema.FRAME: [frame]}))[0]
    tracked = bool(np.any(usable))
    ax.set_title(f"camera {cam_name} · frame {frame} · t = {t:.1f} ms"
                 + ("" if tracked else " · not tracked"), fontsize=10)
    handles, names = ax.get_legend_handles_labels()
    if handles:
        legend = ax.legend(handles, names, loc="upper right", fontsize=8, framealpha=0.85,
                           facecolor="0.25", labelcolor="white", edgecolor="none")
        legend.set_zorder(10)
    return ax


def marker_links(model) -> np.ndarray:
    """Pairs of markers joined by the skeleton drawn in image views ``(n_link, 2)`` int.

    Each segment's tip marker is joined to the marker at its base, or to the nearest marker up
    its chain; a chain that reaches the body without a marker joins the body marker nearest to
    it in the neutral pose. Another animal's model file gives its own drawing, no code needed.
    """
    spec = {s: i for i, s in enumerate(model.marker_spec)}        # (side, point) -> marker
    neutral = model.marker_positions(model.neutral())
    body = [i for (side, _), i in spec.items() if side is None]

    def nearest_body(m):
        return body[int(np.argmin(np.linalg.norm(neutral[body] - neutral[m], axis=1)))]

    links = []
    for side in model.sides:
        for seg in model.segments:
            tip = spec.get((side, seg.tip_point))
            if tip is None:
                continue
            base = spec.get((side, seg.base_point)) if seg.base_point else None
            if base is not None and seg.parent < 0 and body:
                links.append((nearest_body(base), base))      # a shoulder to the body
            k = seg
            while base is None and k.parent >= 0:
                k = model.segments[k.parent]
                base = spec.get((side, k.tip_point))
            if base is None and body:
                base = nearest_body(tip)
            if base is not None and base != tip:
                links.append((base, tip))
    if len(body) > 1:
        links.extend((body[i], body[i + 1]) for i in range(len(body) - 1))
    return np.array(sorted(set(links)), dtype=int).reshape(-1, 2)


class ScreenImage(Artist):
    """An image drawn at the screen's own resolution, resampled once per change of view.

    :class:`matplotlib.image.AxesImage` colour-maps and resamples the whole array on every
    draw of its figure (7 ms for a 1024² frame reduced to 256² in a 272 px view, more than the
    rest of the view). This artist keeps the frame and, when the frame, the axes' limits or
    their place on the canvas change, makes the RGBA patch covering the axes with OpenCV (an
    area-mean reduction by a power of two, then one affine warp to the screen pixels); a
    redraw pastes that patch (0.3 ms). Zoomed in past one image pixel per screen pixel, the
    pixels are shown as squares (nearest neighbour), as a user placing clicks wants to see
    them; otherwise they are interpolated linearly from the reduction nearest the screen's
    scale (at most 1.4x coarser or finer).

    Data coordinates are OpenCV image pixels (centres at integers, origin top-left): an
    ``(H, W)`` image covers ``-0.5 .. W - 0.5`` by ``-0.5 .. H - 0.5`` in its axes, as
    ``imshow(..., extent=(-0.5, W - 0.5, H - 0.5, -0.5))`` would place it. Outside the image
    (panned beyond an edge) the patch is transparent.

    Overlays: the :class:`batbench.viz.raster.Layer` objects in :attr:`layers` are painted,
    in order, into a copy of the patch on every draw (with OpenCV: far cheaper than as
    matplotlib collections, see :mod:`batbench.viz.raster`); they stay in place under zoom
    and pan because they are kept in data coordinates.

    Parameters
    ----------
    image : (H, W) uint8 or (H, W, 3) uint8 array_like
        Gray levels (0 black, 255 white) or RGB.

    Attributes
    ----------
    layers : list of batbench.viz.raster.Layer
        Overlays painted above the image (first is lowest).
    """

    def __init__(self, image):
        super().__init__()
        self.set_zorder(0)
        self.layers: list = []
        self._levels: list = []
        self._patch = None
        self._key = None
        self.set_data(image)

    def set_data(self, image) -> None:
        """Show ``image`` ((H, W) gray or (H, W, 3) RGB uint8)."""
        image = np.asarray(image)
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise InputError(f"image must be (H, W) gray or (H, W, 3) RGB; got {image.shape}")
        self._array = image
        # reduced and warped as they are (gray: a quarter of RGBA's bytes); RGBA at the end
        self._levels = [np.ascontiguousarray(image, dtype=np.uint8)]
        self._key = None
        self.stale = True

    def get_array(self) -> np.ndarray:
        """The image as given to :meth:`set_data`."""
        return self._array

    def _level(self, k: int) -> np.ndarray:
        """The image reduced ``2**k`` times by area means (made when first needed)."""
        import cv2

        while len(self._levels) <= k:
            top = self._levels[-1]
            h, w = top.shape[0] // 2, top.shape[1] // 2
            if h < 1 or w < 1:
                return top
            self._levels.append(cv2.resize(top[:2 * h, :2 * w], (w, h),
                                           interpolation=cv2.INTER_AREA))
        return self._levels[k]

    def _make_patch(self, x0, y0, w, h):
        """The RGBA pixels of the display box ``(x0, y0, w, h)`` (rows top first)."""
        import cv2

        inv = self.axes.transData.inverted()
        # image pixel (u, v) under the centres of output pixels (0, 0), (1, 0) and (0, 1);
        # output row 0 is the box's top row (display y grows upwards)
        top = y0 + h - 0.5
        p = inv.transform([(x0 + 0.5, top), (x0 + 1.5, top), (x0 + 0.5, top - 1.0)])
        col, row = p[1] - p[0], p[2] - p[0]
        per_screen = max(float(np.hypot(*col)), float(np.hypot(*row)), 1e-12)
        k = int(np.clip(np.round(np.log2(per_screen)), 0, 8)) if per_screen > 1 else 0
        src = self._level(k)
        f = self._array.shape[1] / src.shape[1]              # the reduction actually used
        # pixel centres of the reduced image: u_k = (u + 0.5) / f - 0.5
        m = np.array([[col[0] / f, row[0] / f, (p[0][0] + 0.5) / f - 0.5],
                      [col[1] / f, row[1] / f, (p[0][1] + 0.5) / f - 0.5]])
        flags = (cv2.INTER_NEAREST if per_screen < 1 else cv2.INTER_LINEAR) | \
            cv2.WARP_INVERSE_MAP
        warped = cv2.warpAffine(src, m, (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)
        rgba = cv2.cvtColor(warped, cv2.COLOR_GRAY2RGBA if warped.ndim == 2 else
                            cv2.COLOR_RGB2RGBA)
        # transparent where the view is beyond the image (panned past an edge)
        hh, ww = self._array.shape[:2]
        j, i = np.arange(w, dtype=float), np.arange(h, dtype=float)[:, None]
        if col[1] == 0 and row[0] == 0:           # axes-aligned (always, for 2D axes)
            u, v = p[0][0] + col[0] * j, p[0][1] + row[1] * i
        else:
            u = p[0][0] + col[0] * j + row[0] * i
            v = p[0][1] + col[1] * j + row[1] * i
        inside = (u >= -0.5) & (u < ww - 0.5) & (v >= -0.5) & (v < hh - 0.5)
        if not inside.all():
            rgba[..., 3] = np.where(inside, 255, 0)
        return rgba

    def draw(self, renderer):
        if not self.get_visible() or self.axes is None:
            return
        x0, y0, w, h = box = pixel_box(self.axes)
        if w < 1 or h < 1:
            return
        key = (id(self._array), x0, y0, w, h, tuple(self.axes.get_xlim()),
               tuple(self.axes.get_ylim()))
        if key != self._key:
            self._patch, self._key = self._make_patch(x0, y0, w, h), key
        patch = self._patch
        if any(layer.visible for layer in self.layers):
            patch = patch.copy()
            paint_layers(self.layers, patch, self.axes, box, renderer)
        paste(renderer, self.axes, (x0, y0), patch, self.get_alpha())
        self.stale = False


class CameraOverlay:
    """The layers of one camera view, updated in place frame after frame.

    :func:`plot_frame_overlay` draws a finished picture; this keeps one layer per kind of
    overlay and changes its data, so an interactive view redraws without rebuilding its
    figure. The layers are painted with OpenCV into the view's image
    (:class:`ScreenImage`, :mod:`batbench.viz.raster`): the axes hold a single artist. Each
    ``set_*`` method returns True when it changed something (a caller redraws only then).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    size : (int, int)
        Image width and height, px. Axes limits are the image's (OpenCV pixel centres at
        integers, origin top-left), so data coordinates are image pixels.
    links : (n_link, 2) int array_like
        Marker pairs of the skeleton (:func:`marker_links`).
    n_sigma : float
        Mahalanobis radius of the prediction ellipses.
    title : bool
        Write :meth:`set_title`'s text on the figure. An app that shows it outside the canvas
        (the workbench's label above each view) passes False: matplotlib 3.11 renders text
        glyph by glyph, 5 ms for a camera/frame/time line, half a view's redraw.

    Attributes
    ----------
    title_text : str
        The text of the last :meth:`set_title`.
    artists : dict
        ``image``: the :class:`ScreenImage` (the view's only artist).
    layers : dict of batbench.viz.raster.Layer
        ``skeleton``, ``ellipses_outline``, ``ellipses``, ``ellipses_occluded``,
        ``epipolar``, ``residuals``, ``measurements``, ``clicks``, ``selected`` (painted in
        that order); each layer's ``data`` is in image pixels.
    """

    def __init__(self, ax: Axes, size, links, *, n_sigma: float = 2.0, title: bool = True):
        self.ax, self.size, self.n_sigma = ax, (int(size[0]), int(size[1])), float(n_sigma)
        self.links = np.asarray(links, dtype=int).reshape(-1, 2)
        w, h = self.size
        self._blank = np.full((h, w), 96, np.uint8)
        image = ax.add_artist(ScreenImage(self._blank))
        self.artists = {"image": image}
        ax.set_aspect("equal")
        click = SOURCE_STYLE[schema.Source.USER][0]
        self.layers = {
            "skeleton": Layer("lines", color="#56B4E9", linewidth=1.0, label="model"),
            # a dark outline keeps the ellipses visible on bright image regions
            "ellipses_outline": Layer("lines", color="black", linewidth=2.0, closed=True,
                                      label="prediction outline"),
            "ellipses": Layer("lines", color=PREDICTION_COLOR, linewidth=1.0, closed=True,
                              label=f"prediction ±{n_sigma:g}σ"),
            "ellipses_occluded": Layer("lines", color=PREDICTION_COLOR, linewidth=0.9,
                                       closed=True, dashes=(3, 3),
                                       label="prediction (occluded)"),
            "epipolar": Layer("lines", color=PREDICTION_COLOR, linewidth=0.9, dashes=(6, 3),
                              label="epipolar"),
            "residuals": Layer("lines", color="#D55E00", linewidth=1.2,
                               label="click residual"),
            "measurements": Layer("markers", color="white", marker="o", size=16,
                                  label="measurements"),
            "clicks": Layer("markers", color=click, marker="+", size=70, linewidth=1.6,
                            label="clicks"),
            "selected": Layer("markers", color="white", marker="ring", size=220,
                              linewidth=1.4, label="selected"),
        }
        image.layers = list(self.layers.values())
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_autoscale_on(False)
        self._last: dict = {}
        self.title_text = ""
        # a figure-level text: an axes title re-measures the tick labels on every draw
        self.title = (ax.figure.text(0.01, 0.99, "", ha="left", va="top", fontsize=8)
                      if title else None)

    def _changed(self, key, *values) -> bool:
        """Whether ``values`` differ from those of the last call for ``key`` (then remember)."""
        old = self._last.get(key)
        if old is not None and len(old) == len(values) and all(
                (a is None and b is None) or (a is not None and b is not None and
                                              np.shape(a) == np.shape(b) and
                                              np.array_equal(a, b, equal_nan=True))
                for a, b in zip(old, values, strict=True)):
            return False
        self._last[key] = tuple(None if v is None else np.array(v, copy=True) for v in values)
        return True

    def _show(self, name, data, colors=None) -> None:
        """``layers[name]`` gets ``data``; the image artist is marked for a redraw."""
        self.layers[name].set_data(data, colors)
        self.artists["image"].stale = True

    def set_image(self, image) -> bool:
        """The camera frame ``(H, W)`` uint8 (or None: a blank gray image).

        Drawn by a :class:`ScreenImage` at the screen's resolution, so a zoom or pan needs no
        call here: the next draw resamples the frame for the new view.
        """
        if image is None:
            image = self._blank
        if self._last.get("image_id") is image:
            return False
        self._last["image_id"] = image
        self.artists["image"].set_data(image)
        return True

    def set_model(self, uv) -> bool:
        """The skeleton through the model's markers ``uv (n_marker, 2)`` px (NaN: none)."""
        if not self._changed("model", uv):
            return False
        uv = np.asarray(uv, dtype=float)
        seg = uv[self.links] if self.links.size else np.empty((0, 2, 2))
        ok = np.isfinite(seg).all(axis=(1, 2))
        self._show("skeleton", seg[ok])
        return True

    def set_prediction(self, uv, cov, visible) -> bool:
        """Predicted markers ``uv (M, 2)`` px, ``cov (M, 2, 2)`` px², ``visible (M,)`` bool."""
        if not self._changed("prediction", uv, cov, visible):
            return False
        uv, cov = np.asarray(uv, float), np.asarray(cov, float)
        visible = np.asarray(visible, bool)
        usable = np.isfinite(uv).all(-1) & np.isfinite(cov).all((-1, -2))
        polys = ellipse_polygons(np.where(usable[:, None], uv, 0.0),
                                 np.where(usable[:, None, None], cov, np.eye(2)),
                                 n_sigma=self.n_sigma, n_vertices=24)
        self._show("ellipses", polys[usable & visible])
        self._show("ellipses_outline", polys[usable & visible])
        self._show("ellipses_occluded", polys[usable & ~visible])
        return True

    def set_measurements(self, uv, source) -> bool:
        """Measurements ``uv (M, 2)`` px coloured by ``source (M,)`` (:class:`schema.Source`)."""
        if not self._changed("measurements", uv, source):
            return False
        uv = np.asarray(uv, float)
        seen = np.isfinite(uv).all(-1)
        colors = [SOURCE_STYLE.get(int(s), ("white", ""))[0] for s in np.asarray(source)[seen]]
        self._show("measurements", uv[seen].reshape(-1, 2), colors)
        return True

    def set_clicks(self, uv) -> bool:
        """Clicks and corrections of this frame ``(n, 2)`` px."""
        if not self._changed("clicks", uv):
            return False
        self._show("clicks", np.asarray(uv, float).reshape(-1, 2))
        return True

    def set_residuals(self, start, end) -> bool:
        """Lines from each click ``start (n, 2)`` to the fitted marker ``end (n, 2)``, px."""
        if not self._changed("residuals", start, end):
            return False
        seg = np.stack([np.asarray(start, float).reshape(-1, 2),
                        np.asarray(end, float).reshape(-1, 2)], axis=1)
        self._show("residuals", seg[np.isfinite(seg).all(axis=(1, 2))])
        return True

    def set_epipolar(self, curves) -> bool:
        """Epipolar curves: a sequence of ``(n_i, 2)`` px polylines (distortion applied)."""
        curves = [np.asarray(c, float) for c in curves]
        key = np.concatenate(curves) if curves else np.empty((0, 2))
        if not self._changed("epipolar", key, np.array([len(c) for c in curves])):
            return False
        self._show("epipolar", curves)
        return True

    def set_selected(self, uv) -> bool:
        """Ring around the selected marker at ``uv (2,)`` px, or none (None / NaN)."""
        uv = np.empty((0, 2)) if uv is None else np.asarray(uv, float).reshape(-1, 2)
        uv = uv[np.isfinite(uv).all(-1)]
        if not self._changed("selected", uv):
            return False
        self._show("selected", uv)
        return True

    def set_title(self, text: str) -> bool:
        """The view's title (camera, frame, time): on the figure unless ``title=False``."""
        if self.title_text == text:
            return False
        self.title_text = text
        if self.title is not None:
            self.title.set_text(text)
        return True
