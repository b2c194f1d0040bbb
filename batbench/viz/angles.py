"""Joint-angle time series with their uncertainty bands."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from batbench import schema
from batbench.errors import InputError
from batbench.viz._common import (
    DIVERGED_COLOR,
    SIDE_COLORS,
    new_figure,
    pretty_angle,
    require,
    side_of,
    time_ms,
)

__all__ = ["DEFAULT_ANGLES", "plot_joint_angles", "diverged_spans"]

#: a representative set: one angle per part of the left wing and leg
DEFAULT_ANGLES = (
    "left_shoulder_elevation",
    "left_elbow_flexion",
    "left_wrist_flexion",
    "left_d3_mcp_flexion",
    "left_d4_pip_flexion",
    "left_knee_flexion",
)


def _select_angles(track, angles) -> list[str]:
    available = [str(a) for a in track[schema.ANGLE].values]
    if angles is None:
        chosen = [a for a in DEFAULT_ANGLES if a in available]
        return chosen or available[:6]
    chosen = [angles] if isinstance(angles, str) else [str(a) for a in angles]
    unknown = [a for a in chosen if a not in available]
    if unknown:
        raise InputError(f"angles {unknown} are not in the track; it has {available}")
    if not chosen:
        raise InputError("no angle selected: pass angle names, or None for the default set")
    return chosen


def diverged_spans(ax, times_ms, diverged, *, color=DIVERGED_COLOR, alpha=0.18,
                   label="diverged"):
    """Shade the frames where the filter diverged, full height of ``ax``; one artist.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    times_ms : (n_frame,) array_like
        Frame times, ms (evenly spaced; each frame is shaded over ± half a frame interval).
    diverged : (n_frame,) array_like of bool
        Frames to shade (NaN counts as not diverged).

    Returns
    -------
    matplotlib.collections.PolyCollection
        One rectangle per run of consecutive diverged frames (possibly none).
    """
    t = np.asarray(times_ms, dtype=float)
    flag = np.nan_to_num(np.asarray(diverged, dtype=float), nan=0.0) > 0.5
    half = 0.5 * (np.median(np.diff(t)) if t.size > 1 else 1.0)
    edges = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    x0, x1 = t[starts] - half, t[stops] + half
    rects = np.stack([np.stack([x0, x0, x1, x1], -1),
                      np.broadcast_to([0.0, 1.0, 1.0, 0.0], x0.shape + (4,))], -1)
    coll = PolyCollection(rects.reshape(-1, 4, 2), facecolors=color, alpha=alpha,
                          edgecolors="none", transform=ax.get_xaxis_transform(), label=label)
    ax.add_collection(coll, autolim=False)
    return coll


def plot_joint_angles(track, angles=None, *, truth=None, n_sigma: float = 2.0, ncols: int = 3,
                      fig: Figure | None = None, axes=None) -> Figure:
    """Joint angles against time, one small panel per angle, with ±n_sigma bands.

    Parameters
    ----------
    track : xarray.Dataset
        Track Dataset: ``joint_angle (frame, angle)`` degrees, optional ``joint_angle_std``
        (degrees; draws the band) and ``diverged (frame)`` (shaded). Untracked frames are NaN
        and show as gaps.
    angles : str or sequence of str, optional
        Angle names (``track.angle``). Default :data:`DEFAULT_ANGLES`: left shoulder elevation,
        elbow, wrist, digit III MCP, digit IV PIP and knee flexion.
    truth : xarray.Dataset, optional
        Truth Dataset with ``joint_angle (frame, angle)`` degrees, drawn in black; matched to the
        track by frame and angle name (frames it lacks are gaps).
    n_sigma : float, keyword-only
        Half-width of the band in posterior standard deviations (2: about 95 %).
    ncols : int, keyword-only
        Panels per row.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (its grid is added with ``fig.subplots``); default a new Figure.
    axes : sequence of matplotlib.axes.Axes, optional
        Draw into these instead, one per angle (overrides ``fig``).

    Returns
    -------
    matplotlib.figure.Figure
        Panels in ``fig.axes``, in the order of ``angles``. Time on x in ms, angle on y in
        degrees.

    Raises
    ------
    InputError
        When ``joint_angle`` is missing or an angle name is unknown.
    """
    require(track, ["joint_angle"], "plot_joint_angles")
    names = _select_angles(track, angles)
    n = len(names)
    t = time_ms(track)
    mean = track["joint_angle"].sel(angle=names).transpose(schema.FRAME, schema.ANGLE).values
    has_std = "joint_angle_std" in track
    std = (track["joint_angle_std"].sel(angle=names).transpose(schema.FRAME, schema.ANGLE).values
           if has_std else None)
    diverged = track["diverged"].values if "diverged" in track else None
    true = None
    if truth is not None:
        require(truth, ["joint_angle"], "plot_joint_angles(truth=...)")
        ta = truth["joint_angle"].reindex({schema.FRAME: track[schema.FRAME].values})
        true_names = {str(a) for a in ta[schema.ANGLE].values}
        true = {a: ta.sel(angle=a).values for a in names if a in true_names}

    if axes is not None:
        panel_axes = list(np.ravel(axes))
        if len(panel_axes) < n:
            raise InputError(f"{n} angles need {n} axes; got {len(panel_axes)}")
        fig = panel_axes[0].figure
    else:
        ncols = max(1, min(ncols, n))
        nrows = math.ceil(n / ncols)
        fig = new_figure((3.3 * ncols, 2.3 * nrows + 0.6), fig=fig)
        grid = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
        panel_axes = list(grid.ravel())
        for k, ax in enumerate(panel_axes):
            if k >= n:
                ax.set_visible(False)
            # the panel above a hidden one is the bottom of its column: keep its time labels
            if k < n and k + ncols >= n:
                ax.xaxis.set_tick_params(labelbottom=True)
                ax.set_xlabel("time (ms)")
            if k % ncols == 0:
                ax.set_ylabel("angle (°)")

    smoothed = bool(int(track.attrs.get("smoothed", 0) or 0))
    estimate_label = "smoothed estimate" if smoothed else "filtered estimate"
    any_diverged = diverged is not None and np.nansum(np.asarray(diverged, float) > 0.5) > 0
    for k, name in enumerate(names):
        ax = panel_axes[k]
        color = SIDE_COLORS[side_of(name)]
        if has_std:
            ax.fill_between(t, mean[:, k] - n_sigma * std[:, k], mean[:, k] + n_sigma * std[:, k],
                            color=color, alpha=0.25, linewidth=0, label=f"±{n_sigma:g}σ")
        ax.plot(t, mean[:, k], color=color, linewidth=1.4, label=estimate_label)
        if true is not None and name in true:
            ax.plot(t, true[name], color="black", linewidth=0.9, label="truth")
        if any_diverged:
            diverged_spans(ax, t, diverged)
        ax.set_title(pretty_angle(name), fontsize=10)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.tick_params(labelsize=8)
        if not np.any(np.isfinite(mean[:, k])):
            ax.text(0.5, 0.5, "not tracked", transform=ax.transAxes, ha="center",
                    va="center", color="0.4")
        if t.size and np.any(np.isfinite(t)):
            ax.set_xlim(np.nanmin(t), np.nanmax(t) if t.size > 1 else np.nanmin(t) + 1)

    colors = {SIDE_COLORS[side_of(n)] for n in names}
    legend_color = colors.pop() if len(colors) == 1 else "0.3"
    handles = [Line2D([], [], color=legend_color, linewidth=1.4, label=estimate_label)]
    if has_std:
        handles.append(Patch(color=legend_color, alpha=0.25, linewidth=0,
                             label=f"±{n_sigma:g}σ (posterior)"))
    if true is not None and true:
        handles.append(Line2D([], [], color="black", linewidth=0.9, label="truth"))
    if any_diverged:
        handles.append(Patch(color=DIVERGED_COLOR, alpha=0.18, label="diverged frames"))
    if axes is None:
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=9,
                   frameon=False)
        fig.suptitle(f"Joint angles ({'smoothed' if smoothed else 'filtered'}, "
                     f"±{n_sigma:g}σ)", fontsize=11)
    else:
        panel_axes[0].legend(handles=handles, fontsize=8, loc="best")
    return fig


class AngleTraces:
    """Joint-angle traces with ±n_sigma bands and a frame cursor, updated in place.

    One panel per angle in ``axes``; :meth:`update` changes the lines and bands for new
    estimates, :meth:`set_cursor` moves the cursor (the only artist a frame step changes).

    Parameters
    ----------
    axes : sequence of matplotlib.axes.Axes
        One per angle.
    angles : sequence of str
        Angle names (``track.angle``).
    n_sigma : float
    min_span : (n_angle,) array_like or float, optional
        Degrees: the least data range a panel's y limits are made for (NaN or 0: none), e.g.
        what the joint typically sweeps, so that traces growing frame by frame do not move
        the limits at every few frames. The limits are the data's range (or this, centred
        on the data, when wider) and a quarter of it on each side.

    Notes
    -----
    The data artists (:attr:`data_artists`) are above everything else of their axes (zorder
    over the spines'), and the y limits move only when the data leave them or fill less than
    half of them: an app can keep a rendering of the axes without their data and draw only
    the data on it, and get the same pixels as a whole redraw.
    """

    def __init__(self, axes, angles, *, n_sigma: float = 2.0, min_span=None):
        self.axes, self.angles, self.n_sigma = list(axes), [str(a) for a in angles], n_sigma
        if len(self.axes) < len(self.angles):
            raise InputError(f"{len(self.angles)} angles need as many axes")
        self.min_span = np.zeros(len(self.angles)) if min_span is None else \
            np.nan_to_num(np.broadcast_to(np.asarray(min_span, float), (len(self.angles),)))
        self.lines, self.bands, self.cursors, self.smoothed = [], [], [], []
        for ax, name in zip(self.axes, self.angles, strict=False):
            color = SIDE_COLORS[side_of(name)]
            self.bands.append(ax.add_collection(PolyCollection(
                [], facecolors=color, alpha=0.25, edgecolors="none", zorder=2.6,
                label=f"±{n_sigma:g}σ")))
            self.lines.append(ax.plot([], [], color=color, linewidth=1.3, zorder=2.7,
                                      label="filtered")[0])
            self.smoothed.append(ax.plot([], [], color="black", linewidth=0.9, zorder=2.8,
                                         label="smoothed")[0])
            self.cursors.append(ax.axvline(np.nan, color="0.3", linewidth=0.8, zorder=2.9,
                                           visible=False))
            # the title's and the (empty) y label's places given, not worked out at each
            # draw from the tick labels' extents (a whole redraw of three panels 100 -> 55
            # ms); the title is where matplotlib puts it (nothing above the axes)
            ax.set_title(pretty_angle(name), fontsize=9, y=1.0)
            ax.tick_params(labelsize=7)
            ax.grid(True, linewidth=0.4, alpha=0.5)
            ax.yaxis.set_label_coords(-0.1, 0.5)
        if self.axes:
            self.axes[-1].set_xlabel("time (ms)", fontsize=8)
        self._ylim_set = [False] * len(self.angles)
        self._data = None          # (t, mean, std, smoothed) of the last update()

    @property
    def data_artists(self) -> list:
        """The artists :meth:`update` and :meth:`set_cursor` change, in drawing order."""
        return [*self.bands, *self.lines, *self.smoothed, *self.cursors]

    def update(self, times_ms, mean, std, *, smoothed=None) -> None:
        """New estimates: ``mean``, ``std`` ``(n_frame, n_angle)`` degrees; NaN = untracked.

        ``smoothed`` ``(n_frame, n_angle)`` degrees, optional: drawn as a thin black line.
        The arrays are kept (copied), so :meth:`set_frame` can change one frame of them.
        """
        t = np.array(times_ms, float)
        mean, std = np.array(mean, float), np.array(std, float)
        sm = (np.full((t.size, len(self.angles)), np.nan) if smoothed is None
              else np.array(smoothed, float))
        self._data = (t, mean, std, sm)
        self._draw_data(set_xlim=True)

    def set_frame(self, index: int, mean, std) -> None:
        """One frame's new estimates (the frame just tracked): the artists become those
        :meth:`update` makes of the kept arrays with row ``index`` replaced.

        Parameters
        ----------
        index : int
            Row of the arrays given to :meth:`update` (which must have been called).
        mean, std : (n_angle,) array_like
            Degrees.
        """
        if self._data is None:
            raise InputError("AngleTraces.set_frame needs the whole traces first: update()")
        t, m, s, _ = self._data
        m[index], s[index] = mean, std
        # the time axis and its limits are those of update(): only the data change
        self._draw_data(set_xlim=False)

    def _draw_data(self, *, set_xlim: bool) -> None:
        t, mean, std, smoothed = self._data
        for k, ax in enumerate(self.axes[:len(self.angles)]):
            m, s = mean[:, k], std[:, k]
            self.lines[k].set_data(t, m)
            ok = np.isfinite(m) & np.isfinite(s)
            if ok.any():
                lo, hi = m[ok] - self.n_sigma * s[ok], m[ok] + self.n_sigma * s[ok]
                poly = np.concatenate([np.stack([t[ok], lo], -1),
                                       np.stack([t[ok], hi], -1)[::-1]])
                self.bands[k].set_verts([poly])
                need = float(lo.min()), float(hi.max())
                y0, y1 = ax.get_ylim()
                span = max(need[1] - need[0], self.min_span[k], 1.0)
                # keep the limits while the data fit in them and fill more than half of
                # them: a re-track or a new frame then changes the data artists only
                if not (self._ylim_set[k] and y0 <= need[0] and need[1] <= y1 and
                        y1 - y0 <= 2 * span):
                    half = 0.75 * span                  # the span and a quarter of it
                    mid = 0.5 * (need[0] + need[1])
                    ax.set_ylim(mid - half, mid + half)
                    self._ylim_set[k] = True
            else:
                self.bands[k].set_verts([])
            self.smoothed[k].set_data(t, smoothed[:, k])
            # an empty line costs a draw all the same
            self.smoothed[k].set_visible(bool(np.isfinite(smoothed[:, k]).any()))
            if set_xlim and t.size:
                ax.set_xlim(float(np.nanmin(t)), float(np.nanmax(t)) + (t.size == 1))

    def set_cursor(self, time_ms) -> None:
        """Move the cursor of every panel to ``time_ms`` (NaN: none)."""
        for c in self.cursors:
            c.set_xdata([time_ms, time_ms])
            c.set_visible(bool(np.isfinite(time_ms)))
