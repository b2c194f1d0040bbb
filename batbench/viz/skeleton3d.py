"""The articulated model drawn in 3D (matplotlib, pyvista) and in orthographic views.

Bones come from :meth:`ArticulatedModel.forward_kinematics`, membranes and the body from
:meth:`ArticulatedModel.mesh`, markers from :meth:`ArticulatedModel.marker_positions`. The
matplotlib drawings are in millimetres (a bat is a few hundred mm across); pyvista in metres.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.lines import Line2D

from batbench.errors import BatbenchError, InputError
from batbench.viz._common import SIDE_COLORS, new_figure, side_of

__all__ = ["plot_skeleton_3d", "plot_skeleton_view", "render_skeleton_pyvista", "RenderError",
           "VIEWS"]

MEMBRANE_COLOR = "#D9B38C"     # wing and tail membranes (translucent)
BODY_COLOR = "0.55"

#: orthographic views of the world frame: rotation whose rows are the picture's horizontal axis,
#: vertical axis and the direction towards the viewer; title; axis names
VIEWS = {
    "top": (np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
            "top view (from above, head up)", ("−y", "x")),
    "front": (np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
              "front view (from ahead)", ("y", "z")),
    "side": (np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
             "side view (from the left, head left)", ("−x", "z")),
}


class RenderError(BatbenchError, RuntimeError):
    """3D rendering (pyvista / VTK) is not possible in this environment."""


def _geometry(model, q, scale):
    q = np.asarray(q, dtype=float)
    if q.shape != (model.n_q,):
        raise InputError(f"one pose of model {model.name!r} is a vector of {model.n_q} entries "
                         f"(model.dof_names); got shape {q.shape}")
    _, origins, tips = model.forward_kinematics(q, scale=scale)
    bones = np.stack([origins, tips], axis=-2).reshape(-1, 2, 3)          # (n_bone, 2, 3)
    mesh = model.mesh(q, scale=scale)
    markers = model.marker_positions(q, scale=scale)
    return bones, mesh, markers


def _marker_colors(model):
    return [SIDE_COLORS[side_of(m)] for m in model.marker_names]


def plot_skeleton_3d(model, q, *, ax=None, scale=None, color="0.15", membranes: bool = True,
                     body: bool = True, markers: bool = True, labels: bool = False,
                     elev: float = 30.0, azim: float = -150.0):
    """The model in one pose on matplotlib 3D axes: bones, membranes, body and markers.

    Parameters
    ----------
    model : ArticulatedModel
        From :func:`batbench.model.load`.
    q : (n_q,) array_like
        One pose (``model.dof_names`` order: m, unit quaternion, rad).
    ax : mpl_toolkits.mplot3d.axes3d.Axes3D, optional
        3D axes to draw into (``fig.add_subplot(projection="3d")``); default a new Figure's.
    scale : float, optional
        Overall size factor of the animal (see ``ArticulatedModel.segment_frames``).
    color : color, keyword-only
        Colour of the bones.
    membranes, body, markers : bool, keyword-only
        Draw the wing and tail membranes, the body ellipsoid, the markers (left blue, right
        vermillion, body black).
    labels : bool, keyword-only
        Write the marker names.
    elev, azim : float, keyword-only
        View angles, degrees (matplotlib's ``view_init``).

    Returns
    -------
    mpl_toolkits.mplot3d.axes3d.Axes3D
        Artists, by label: ``"bones"`` (Line3DCollection, one segment per bone of both sides),
        ``"membranes"`` and ``"body"`` (Poly3DCollection, one polygon per triangle), ``"markers"``
        (one point per marker). Axes in mm with equal scale on x, y and z.
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    bones, mesh, xyz = _geometry(model, q, scale)
    bones, verts, xyz = bones * 1e3, mesh.vertices * 1e3, xyz * 1e3
    if ax is None:
        ax = new_figure((7.0, 6.0)).add_subplot(projection="3d")
    elif getattr(ax, "name", "") != "3d":
        raise InputError("plot_skeleton_3d draws on 3D axes: pass "
                         "ax=fig.add_subplot(projection='3d')")
    tris = verts[mesh.triangles]                                           # (n_tri, 3, 3)
    if body:
        ax.add_collection3d(Poly3DCollection(tris[mesh.part == 0], facecolors=BODY_COLOR,
                                             edgecolors="none", alpha=0.45, label="body"))
    if membranes:
        ax.add_collection3d(Poly3DCollection(tris[mesh.part > 0], facecolors=MEMBRANE_COLOR,
                                             edgecolors="0.4", linewidths=0.3, alpha=0.45,
                                             label="membranes"))
    ax.add_collection3d(Line3DCollection(bones, colors=color, linewidths=2.0, label="bones"))
    if markers:
        ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=_marker_colors(model), s=14,
                   depthshade=False, label="markers")
        ax.legend(handles=[Line2D([], [], marker="o", linestyle="none", color=SIDE_COLORS[s],
                                  label=f"{s or 'body'} markers")
                           for s in ("left", "right", None)], fontsize=8, loc="upper left")
    if labels:
        for name, p in zip(model.marker_names, xyz, strict=True):
            ax.text(*p, " " + name, fontsize=6, color=SIDE_COLORS[side_of(name)])
    # equal scale: a cube around everything drawn
    pts = np.concatenate([bones.reshape(-1, 3), verts, xyz])
    centre = 0.5 * (pts.min(0) + pts.max(0))
    half = 0.5 * np.max(pts.max(0) - pts.min(0)) * 1.02
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.view_init(elev=elev, azim=azim)
    return ax


def _pack(desired, gap):
    """1D positions closest (on average) to ``desired`` with consecutive gaps >= ``gap``.

    ``desired`` is sorted from top to bottom (descending); the result keeps that order.
    """
    p = np.array(desired, dtype=float)
    for i in range(1, p.size):
        p[i] = min(p[i], p[i - 1] - gap)
    return p + np.mean(np.asarray(desired) - p) if p.size else p


def _points_per_data_unit(ax) -> float:
    """Scale of the (equal-aspect) axes: display points per data unit."""
    ax.apply_aspect()
    (x0, _), (x1, _) = ax.transData.transform([(0.0, 0.0), (1.0, 0.0)])
    return abs(x1 - x0) * 72.0 / ax.figure.dpi


def _column_labels(ax, xy, names, extent, *, fontsize):
    """Marker names in a column on each side of the drawing, with leader lines.

    Markers left of the drawing's centre are labelled in a column left of it, those right of it
    on the right, markers on the centre line above or below the drawing; the labels of a column
    are stacked so that none overlap. The axes limits grow (keeping equal aspect) to hold them.
    """
    lo, hi = extent
    width = hi[0] - lo[0]
    centre = 0.5 * (lo[0] + hi[0])
    side = np.where(xy[:, 0] < centre - 0.02 * width, -1,
                    np.where(xy[:, 0] > centre + 0.02 * width, 1, 0))
    longest = max(len(n) for n in names)
    text_pt = 0.6 * fontsize * longest                    # width of the longest label, points
    gap_pt, pad_pt = 1.35 * fontsize, 10.0
    xlim = np.array([lo[0], hi[0]])
    ylim = np.array([lo[1], hi[1]])
    placed = {}
    ax.figure.draw_without_rendering()                     # settle the layout engine's boxes
    for _ in range(4):                                     # scale and limits settle together
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        scale = _points_per_data_unit(ax)                 # points per data unit
        gap, pad, text = gap_pt / scale, pad_pt / scale, text_pt / scale
        need_x = np.array([lo[0], hi[0]])
        need_y = np.array([lo[1], hi[1]])
        for s in (-1, 1):
            pick = np.flatnonzero(side == s)
            if not pick.size:
                continue
            order = pick[np.argsort(-xy[pick, 1])]
            ys = _pack(xy[order, 1], gap)
            x = (lo[0] - pad) if s < 0 else (hi[0] + pad)
            for i, y in zip(order, ys, strict=True):
                placed[i] = (x, y, "right" if s < 0 else "left", "center")
            need_x[0 if s < 0 else 1] = x + s * text
            need_y = [min(need_y[0], ys.min() - gap), max(need_y[1], ys.max() + gap)]
        for i in np.flatnonzero(side == 0):
            above = xy[i, 1] >= 0.5 * (lo[1] + hi[1])
            y = hi[1] + pad if above else lo[1] - pad
            placed[i] = (xy[i, 0], y, "center", "bottom" if above else "top")
            need_y = [min(need_y[0], y - 1.5 * gap), max(need_y[1], y + 1.5 * gap)]
        margin = 0.5 * gap
        xlim = np.array([need_x[0] - margin, need_x[1] + margin])
        ylim = np.array([need_y[0] - margin, need_y[1] + margin])
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    halo = [patheffects.withStroke(linewidth=2.0, foreground="white")]
    for i, name in enumerate(names):
        x, y, ha, va = placed[i]
        ax.annotate(name, xy[i], xytext=(x, y), textcoords="data", fontsize=fontsize,
                    color=SIDE_COLORS[side_of(name)], ha=ha, va=va, path_effects=halo,
                    zorder=4, arrowprops=dict(arrowstyle="-", color="0.6", linewidth=0.5,
                                              shrinkA=1.5, shrinkB=2.5))


def plot_skeleton_view(model, q, *, view: str = "top", ax: Axes | None = None, scale=None,
                       color="0.15", labels=False, label_fontsize: float = 7.0) -> Axes:
    """An orthographic view of the model in one pose (world axes), in millimetres.

    Membranes are drawn translucent in depth order (far first), then bones and markers
    (left side blue, right side vermillion, body black).

    Parameters
    ----------
    model : ArticulatedModel
    q : (n_q,) array_like
        One pose.
    view : {"top", "front", "side"}, keyword-only
        ``"top"``: from above (+z), head (+x) up, the bat's left on the left of the picture;
        ``"front"``: from ahead (+x), z up, the bat's left on the right;
        ``"side"``: from the bat's left (+y), z up, head on the left.
    ax : matplotlib.axes.Axes, optional
    scale : float, optional
        Overall size factor of the animal.
    color : color, keyword-only
        Bone colour.
    labels : bool or sequence of str, keyword-only
        Write marker names: all (True), none (False) or the markers named. Names go in a column
        on either side of the drawing with leader lines (the axes limits grow to hold them).
    label_fontsize : float, keyword-only
        Points.

    Returns
    -------
    matplotlib.axes.Axes
        Equal aspect, axes in mm. Artists by label: ``"membranes"``, ``"body"``
        (PolyCollection), ``"bones"`` (LineCollection), ``"markers"`` (PathCollection).
    """
    if view not in VIEWS:
        raise InputError(f"view must be one of {list(VIEWS)}; got {view!r}")
    names = list(model.marker_names)
    chosen = names if labels is True else [] if labels is False else [str(n) for n in labels]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise InputError(f"no markers {unknown} in model {model.name!r}")
    rot, title, (h_axis, v_axis) = VIEWS[view]
    bones, mesh, xyz = _geometry(model, q, scale)

    def to_view(p):
        return (p * 1e3) @ rot.T

    bones, verts, xyz = to_view(bones), to_view(mesh.vertices), to_view(xyz)
    pts = np.concatenate([bones.reshape(-1, 3), verts, xyz])[:, :2]
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.04 * np.max(hi - lo)
    lo, hi = lo - pad, hi + pad
    if ax is None:
        width = 7.0
        aspect = (hi[1] - lo[1]) / (hi[0] - lo[0])
        ax = new_figure((width, max(2.2, width * aspect * (1.6 if chosen else 1.0) + 0.8)))
        ax = ax.add_subplot()

    tris = verts[mesh.triangles]
    order = np.argsort(tris[..., 2].mean(-1))                               # far first
    body_tri = mesh.part[order] == 0
    ax.add_collection(PolyCollection(tris[order][~body_tri][..., :2], facecolors=MEMBRANE_COLOR,
                                     edgecolors="0.45", linewidths=0.3, alpha=0.45,
                                     label="membranes"))
    ax.add_collection(PolyCollection(tris[order][body_tri][..., :2], facecolors=BODY_COLOR,
                                     edgecolors="none", alpha=0.35, label="body"))
    ax.add_collection(LineCollection(bones[..., :2], colors=color, linewidths=1.8,
                                     label="bones", capstyle="round"))
    ax.scatter(xyz[:, 0], xyz[:, 1], c=_marker_colors(model), s=18, zorder=3,
               edgecolors="white", linewidths=0.5, label="markers")

    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"{h_axis} (mm)")
    ax.set_ylabel(f"{v_axis} (mm)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, linewidth=0.3, alpha=0.4)
    if chosen:
        idx = np.array([names.index(n) for n in chosen])
        _column_labels(ax, xyz[idx, :2], chosen, (lo, hi), fontsize=label_fontsize)
    else:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    return ax


def render_skeleton_pyvista(model, q, *, off_screen: bool = True, screenshot=None, scale=None,
                            window_size=(1024, 768), background="white",
                            camera_position=None) -> np.ndarray:
    """Render the model in one pose with pyvista (VTK): shaded membranes, body, bones, markers.

    Off-screen rendering uses EGL (no display needed): ``VTK_DEFAULT_OPENGL_WINDOW`` is set to
    ``vtkEGLRenderWindow`` unless already set, before pyvista is imported.

    Parameters
    ----------
    model : ArticulatedModel
    q : (n_q,) array_like
        One pose.
    off_screen : bool, keyword-only
        Render without a window (default); False opens an interactive window and returns the
        last image when it is closed.
    screenshot : str or pathlib.Path, optional
        Also write the image to this PNG file.
    scale : float, optional
        Overall size factor of the animal.
    window_size : (int, int), keyword-only
        Image width and height, px.
    background : color, keyword-only
    camera_position : str or list, optional
        A pyvista camera position (e.g. ``"xy"`` for a top view); default the oblique view of
        :func:`plot_skeleton_3d`, from behind, to the right and above.

    Returns
    -------
    (H, W, 3) uint8 ndarray
        The rendered image.

    Raises
    ------
    RenderError
        When pyvista cannot be imported or VTK cannot render (no OpenGL/EGL), or the rendered
        image is blank; the message says what to install or set.
    """
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        import pyvista as pv
    except ImportError as exc:
        raise RenderError("render_skeleton_pyvista needs pyvista (pip install pyvista); "
                          f"importing it failed: {exc}") from exc

    bones, mesh, xyz = _geometry(model, q, scale)
    faces = np.column_stack([np.full(len(mesh.triangles), 3), mesh.triangles]).ravel()
    surface = pv.PolyData(mesh.vertices, faces)
    n_bone = len(bones)
    lines = np.column_stack([np.full(n_bone, 2), np.arange(0, 2 * n_bone).reshape(-1, 2)])
    skeleton = pv.PolyData(bones.reshape(-1, 3), lines=lines.ravel())
    points = pv.PolyData(xyz)
    points["rgb"] = np.array([_hex_rgb(c) for c in _marker_colors(model)], dtype=np.uint8)

    try:
        plotter = pv.Plotter(off_screen=off_screen, window_size=list(window_size))
    except Exception as exc:   # VTK raises a variety of errors when no context can be made
        raise RenderError(_render_hint(exc)) from exc
    try:
        plotter.set_background(background)
        wing = surface.extract_cells(np.flatnonzero(mesh.part > 0))
        trunk = surface.extract_cells(np.flatnonzero(mesh.part == 0))
        plotter.add_mesh(trunk, color="#8C8C8C", smooth_shading=True)
        plotter.add_mesh(wing, color=MEMBRANE_COLOR, opacity=0.75, show_edges=True,
                         edge_color="#7A6A5A", line_width=0.5)
        plotter.add_mesh(skeleton, color="#262626", line_width=5, render_lines_as_tubes=True)
        plotter.add_mesh(points, scalars="rgb", rgb=True, point_size=12,
                         render_points_as_spheres=True)
        if camera_position is None:      # as plot_skeleton_3d: from behind, right, above
            plotter.view_vector((-0.87, -0.5, 0.58), viewup=(0.0, 0.0, 1.0))
        else:
            plotter.camera_position = camera_position
        plotter.reset_camera()
        plotter.camera.zoom(1.3)
        if off_screen:
            image = plotter.screenshot(filename=None, return_img=True)
        else:
            image = plotter.show(return_img=True, auto_close=False)
            if isinstance(image, tuple):
                image = image[-1]
        image = np.asarray(image)[..., :3].astype(np.uint8)
    except RenderError:
        raise
    except Exception as exc:
        raise RenderError(_render_hint(exc)) from exc
    finally:
        plotter.close()
    if image.size == 0 or np.ptp(image) == 0:
        raise RenderError("VTK rendered a blank image (no OpenGL context?); "
                          + _render_hint(None))
    if screenshot is not None:
        _write_png(image, Path(screenshot))
    return image


def _render_hint(exc) -> str:
    cause = f" ({type(exc).__name__}: {exc})" if exc is not None else ""
    return ("3D rendering with pyvista failed" + cause + ". Off-screen rendering needs a VTK "
            "built with EGL or OSMesa (the vtk wheel has EGL; it needs libEGL and a GPU or "
            "Mesa's llvmpipe), or a display. VTK_DEFAULT_OPENGL_WINDOW is "
            f"{os.environ.get('VTK_DEFAULT_OPENGL_WINDOW')!r}. Use plot_skeleton_3d (matplotlib) "
            "where VTK cannot render.")


def _hex_rgb(color) -> tuple[int, int, int]:
    from matplotlib.colors import to_rgb

    return tuple(int(round(255 * c)) for c in to_rgb(color))


def _write_png(image: np.ndarray, path: Path) -> None:
    from matplotlib.image import imsave

    path.parent.mkdir(parents=True, exist_ok=True)
    imsave(path, image)


class Skeleton3D:
    """The model on matplotlib 3D axes, updated in place for a new pose (bones, membranes,
    markers), in millimetres. :func:`plot_skeleton_3d` draws one finished picture.

    The axes are mplot3d's (the view turns with the mouse); what they show is painted with
    OpenCV by one :class:`batbench.viz.raster.PaintedLayers` artist, projected with the axes'
    current view: as mplot3d collections the bones, membranes and markers took 5 ms of a
    workbench step, painted 1 ms. Membranes are drawn below the bones and the markers,
    without depth sorting among themselves (translucent, they read the same).

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.axes3d.Axes3D
    model : ArticulatedModel
    membranes : bool
        Draw the wing membranes (the body ellipsoid is left out: it hides little).

    Attributes
    ----------
    bones, membranes, membrane_edges, markers : batbench.viz.raster.Layer
        Their ``data`` in mm: ``(n_bone, 2, 3)``, ``(n_triangle, 3, 3)`` (both),
        ``(n_marker, 3)``; ``membranes`` and ``membrane_edges`` are None without membranes.
    """

    def __init__(self, ax, model, *, membranes: bool = True, elev: float = 30.0,
                 azim: float = -150.0):
        from batbench.viz.raster import Layer, PaintedLayers

        if getattr(ax, "name", "") != "3d":
            raise InputError("Skeleton3D draws on 3D axes: ax=fig.add_subplot(projection='3d')")
        self.ax, self.model = ax, model
        self.membranes = self.membrane_edges = None
        layers = []
        if membranes:
            self.membranes = Layer("polygons", color=MEMBRANE_COLOR, alpha=0.45,
                                   label="membranes")
            # matplotlib's 0.2 pt gray edges: a 1 px line of a lighter gray
            self.membrane_edges = Layer("lines", color="0.7", linewidth=0.2, closed=True,
                                        label="membrane edges")
            layers += [self.membranes, self.membrane_edges]
        self.bones = Layer("lines", color="0.15", linewidth=1.8, label="bones")
        self.markers = Layer("markers", color="0.15", marker="o", size=10, edgecolor=None,
                             label="markers")
        self._colors = _marker_colors(model)
        self.painted = ax.add_artist(PaintedLayers([*layers, self.bones, self.markers]))
        # no panes, ticks or labels: they are most of a 3D draw (160 ms against 15 ms here)
        ax.set_axis_off()
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect((1.0, 1.0, 1.0))
        self._half = None

    def update(self, q, *, scale=None) -> None:
        """Draw pose ``q (n_q,)`` (m, unit quaternion, rad); NaN hides the drawing."""
        q = np.asarray(q, dtype=float)
        self.painted.stale = True
        if not np.isfinite(q).all():
            for layer in (self.bones, self.membranes, self.membrane_edges, self.markers):
                if layer is not None:
                    layer.set_data(np.empty((0, 2, 3)))
            return
        bones, mesh, xyz = _geometry(self.model, q, scale)
        bones, xyz = bones * 1e3, xyz * 1e3
        self.bones.set_data(bones)
        if self.membranes is not None:
            tris = (mesh.vertices * 1e3)[mesh.triangles[mesh.part > 0]]
            self.membranes.set_data(tris)
            self.membrane_edges.set_data(tris)
        self.markers.set_data(xyz, self._colors)
        pts = np.concatenate([bones.reshape(-1, 3), xyz])
        centre = 0.5 * (pts.min(0) + pts.max(0))
        half = 0.5 * np.max(pts.max(0) - pts.min(0)) * 1.05
        self._half = half if self._half is None else max(self._half, half)   # no breathing
        h = self._half
        self.ax.set_xlim(centre[0] - h, centre[0] + h)
        self.ax.set_ylim(centre[1] - h, centre[1] + h)
        self.ax.set_zlim(centre[2] - h, centre[2] + h)
