"""The notebook workbench: click to initialise, step and correct, traces with their bands.

:class:`Workbench` holds UI state only (the selected marker and frame, the clicks before the
fit, an undo history) and drives a :class:`batbench.Tracker` for everything numerical, so what
the widgets produce is what the plain Tracker API produces for the same inputs. Every action a
person takes in the browser is a method (``goto``, ``select_marker``, ``click``, ``fit``,
``track``, ``smooth``, ``undo``, ``save``), and the widgets call exactly those methods: tests
and scripts drive the app as a person does, without a browser.

Bad input never raises into the cell: it is reported on the status line (``wb.status``) and
kept in ``wb.last_error``. Set ``wb.raise_errors = True`` in scripts that prefer exceptions.
"""

from __future__ import annotations

import asyncio
import html
import tomllib
from pathlib import Path

import numpy as np
from matplotlib.artist import Artist

from batbench import schema
from batbench.errors import BatbenchError, InputError, SequenceError
from batbench.schema import Source
from batbench.widgets.session import Click, Correction, Session, read_session, write_session

__all__ = ["Workbench", "display_to_image", "image_to_display", "marker_state"]


#: px of room left of each canvas for ipympl's toolbar (its buttons are 34 px wide in JupyterLab)
TOOLBAR_GUTTER_PX = 38
#: lines the status line always takes, and their height (px); a longer message scrolls inside
STATUS_LINES, STATUS_LINE_PX = 2, 20

#: angles shown by default in the traces (present in bat52; others fall back to the first three)
DEFAULT_TRACES = ("left_elbow_flexion", "left_wrist_flexion", "left_knee_flexion")


def display_to_image(ax, xy) -> np.ndarray:
    """Display coordinates of a canvas event ``(x, y)`` (px from the figure's bottom left) to
    the image pixel under them ``(u, v)`` (OpenCV: origin top-left, pixel centres at integers).

    The camera axes show the image with extent ``(-0.5, W - 0.5, H - 0.5, -0.5)``, so their data
    coordinates are image pixels; this is the inverse of the axes' data transform, which zoom and
    pan keep up to date.
    """
    return ax.transData.inverted().transform(np.asarray(xy, dtype=float).reshape(-1, 2))[0]


def _event_pixel(ax, event) -> np.ndarray:
    """The image pixel of a mouse event on ``ax``.

    Matplotlib rounds ``event.x``/``event.y`` down to whole display pixels but computes
    ``xdata``/``ydata`` with the same transform from the unrounded position: take those when
    the event carries them (a display pixel covers several image pixels at the default size).
    """
    if event.inaxes is ax and event.xdata is not None:
        return np.array([event.xdata, event.ydata], dtype=float)
    return display_to_image(ax, (event.x, event.y))


def image_to_display(ax, uv) -> np.ndarray:
    """Image pixel ``(u, v)`` to display coordinates ``(x, y)``: the inverse of
    :func:`display_to_image` (what a browser test needs to click on a pixel)."""
    return ax.transData.transform(np.asarray(uv, dtype=float).reshape(-1, 2))[0]


def marker_state(n_clicked, n_measured, n_visible, tracked) -> str:
    """The picker's word for a marker in a frame.

    Parameters
    ----------
    n_clicked : int
        Cameras with a click or correction of the marker in this frame.
    n_measured : int
        Cameras whose measurement of it was used in the update.
    n_visible : int
        Cameras where the model predicts it visible (mesh rays).
    tracked : bool
        Whether the frame has a posterior.
    """
    if n_clicked:
        return f"clicked in {n_clicked}"
    if not tracked:
        return "—"
    if n_measured:
        return f"measured in {n_measured}"
    if n_visible:
        return "predicted only"
    return "occluded"


def _ui(method):
    """Run a user action; bad input goes to the status line instead of raising."""
    import functools

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except BatbenchError as exc:
            self.last_error = exc
            self._say(str(exc), level="error")
            if self.raise_errors:
                raise
            return None
        finally:
            self._flush()
    return wrapper


class Workbench:
    """Step through a flight in JupyterLab: click, fit, track, correct, look, save.

    Parameters
    ----------
    source : str, Path, Sequence or Tracker
        A sequence folder (``batbench.io.open_sequence``), an opened sequence, or a tracker
        (its sequence, if any, gives the frames). A folder whose frames are missing still opens
        in marker mode from its ``observations.nc``, drawn on blank images.
    tracker : Tracker, optional
        Use this tracker (e.g. with your own ``TrackerConfig``) for the source's frames.
    autosave : str, Path or False, optional
        Session sidecar (JSON) written atomically after every click and correction. Default
        ``<sequence folder>.workbench.json`` beside the folder; False: no autosave. An existing
        session there is restored (clicks now; corrections and tracking by :meth:`retrack`).
    mode : {"auto", "images", "markers"}
        For a sequence without ``tracker``: track from the frames or from the observations;
        ``"auto"`` takes the frames when there are any.
    config : TrackerConfig, optional
        For the tracker the workbench makes.
    clicks : bool
        Start from the clicks stored in the observations (``click_uv``), if any.
    snap : bool
        Move clicks and corrections onto the nearest image corner (images only).
    angles : sequence of str, optional
        Joint angles traced (default elbow, wrist and knee flexion of the left side).
    pick_radius : float
        A click after the fit corrects the selected marker if its estimate is within this many
        pixels, otherwise the nearest marker within it.
    view_inches : float
        Width of each camera view, inches.

    Attributes
    ----------
    tracker : Tracker
    frame : int
        The frame shown.
    marker : str
        The selected marker.
    status : str
        The status line's text.
    widget : ipywidgets.VBox
        The app (displayed when the Workbench is the last expression of a cell).
    """

    def __init__(self, source=None, *, tracker=None, autosave=None, mode="auto", config=None,
                 clicks=True, snap=True, angles=None, pick_radius=20.0, view_inches=3.4):
        from batbench.tracker import Tracker

        self.raise_errors = False
        self.last_error = None
        self.messages: list[str] = []
        self._status_msg, self._status_level = "", "info"
        self._dirty: set = set()
        self._ready = False
        note = None
        self.sequence = None
        if isinstance(source, Tracker):
            tracker, source = source, None
        if source is not None:
            self.sequence, tracker_nf, note = _open_source(source, config)
            if tracker is None:
                tracker = tracker_nf
        if tracker is None:
            if self.sequence is None:
                raise InputError("Workbench needs a sequence folder, a Sequence or a Tracker")
            tracker = Tracker.from_sequence(self.sequence, config=config, mode=mode)
        if self.sequence is None:
            self.sequence = tracker.sequence
        self.tracker = tracker
        self.model, self.rig = tracker.model, tracker.rig
        self.frames = np.asarray(tracker.ds[schema.FRAME].values)
        self._frame_numbers = frozenset(int(x) for x in self.frames)
        self.snap = bool(snap)
        self.pick_radius = float(pick_radius)
        self._has_images = bool(getattr(self.sequence, "has_frames", False)) and \
            hasattr(self.sequence, "frames")
        self._image_cache: dict = {}
        self._reader = None
        self._obs = self._display_observations()
        self.frame = int(self.frames[0])
        self.marker = self.model.marker_names[0]
        self._clicks: dict[tuple[int, int], Click] = {}
        self._click_frame: int | None = None
        self._corrections: list[Correction] = []
        self._history: list[tuple] = []
        self._cancel = False
        self._task = None
        self._restored: Session | None = None
        self.autosave = self._autosave_path(autosave)
        self.output = self._default_output()
        names = [str(a) for a in tracker.ds[schema.ANGLE].values]
        chosen = [a for a in (angles or DEFAULT_TRACES) if a in names] or names[3:6]
        self._angles = chosen
        self._build_ui(view_inches)
        restored = self._restore()
        if not restored and clicks:
            self._clicks_from_observations()
        self._ready = True
        self._render(traces=True)
        start = [] if note is None else [note]
        if restored:
            start.append(restored)
        elif self.autosave is None:
            start.append("autosave is off (pass autosave=path to keep clicks)")
        self._say("; ".join(start) or self._hint(), level="warn" if note else "info")
        self._flush()

    # ------------------------------------------------------------------ set-up helpers
    def _autosave_path(self, autosave):
        if autosave is False:
            return None
        if autosave is not None:
            return Path(autosave)
        path = getattr(self.sequence, "path", None)
        return None if path is None else Path(path).with_name(Path(path).name + ".workbench.json")

    def _default_output(self):
        if self.autosave is not None:
            return self.autosave.with_name(self.autosave.name.replace(".workbench.json", "")
                                           .removesuffix(".json") + ".track.nc")
        return None

    def _display_observations(self):
        """Observations to draw on frames not tracked yet: uv (F, C, M, 2), source (F, C, M)."""
        obs = getattr(self.sequence, "observations", None) if self.sequence is not None else None
        if obs is None:
            obs = getattr(self, "_source_observations", None)
        F, C, M = self.frames.size, len(self.rig), self.model.n_marker
        uv = np.full((F, C, M, 2), np.nan)
        src = np.zeros((F, C, M), np.int8)
        if obs is None or "uv" not in obs:
            return uv, src
        names = list(self.model.marker_names)
        cols = [names.index(str(m)) for m in obs[schema.MARKER].values if str(m) in names]
        keep = [str(m) in names for m in obs[schema.MARKER].values]
        o = obs["uv"].transpose(schema.FRAME, schema.CAMERA, schema.MARKER, schema.UV_AXIS)
        o = o.reindex({schema.FRAME: self.frames}).values[:, :, keep]
        uv[:, :, cols] = o
        if "source" in obs:
            s = obs["source"].transpose(schema.FRAME, schema.CAMERA, schema.MARKER)
            src[:, :, cols] = np.nan_to_num(s.reindex({schema.FRAME: self.frames})
                                            .values[:, :, keep]).astype(np.int8)
        src[np.isfinite(uv[..., 0]) & (src == Source.NONE)] = Source.IMPORTED
        return uv, src

    def _clicks_from_observations(self):
        obs = getattr(self.sequence, "observations", None) if self.sequence is not None else None
        if obs is None or "click_uv" not in obs:
            return
        frame = int(obs.attrs.get("click_frame", self.frames[0]))
        uv = obs["click_uv"].transpose(schema.CAMERA, schema.MARKER, schema.UV_AXIS).values
        sig = (obs["click_sigma"].transpose(schema.CAMERA, schema.MARKER).values
               if "click_sigma" in obs else np.full(uv.shape[:2], np.nan))
        names = list(self.model.marker_names)
        for ci, cam in enumerate(obs[schema.CAMERA].values):
            for mi, m in enumerate(obs[schema.MARKER].values):
                if str(m) in names and np.isfinite(uv[ci, mi]).all():
                    s = sig[ci, mi] if np.isfinite(sig[ci, mi]) else \
                        self.tracker.config.click_sigma_px
                    p = tuple(float(x) for x in uv[ci, mi])
                    c = self.rig.index(str(cam))
                    self._clicks[(c, names.index(str(m)))] = Click(str(cam), str(m), p, p,
                                                                  float(s), False)
        self._click_frame = frame
        self._record_clicks()
        self.frame = frame

    # ------------------------------------------------------------------ properties
    @property
    def ds(self):
        """The tracker's track Dataset, with the clicks (``click_uv``) and corrections."""
        return self.tracker.ds

    @property
    def _live(self):
        # The tracker's Dataset object: its variables view the arrays the tracker fills, so
        # reading them needs no ``tracker.ds`` (which rewrites the correction variables, 7 ms)
        live = getattr(self, "_live_ds", None)
        if live is None:
            live = self._live_ds = self.tracker.ds
        return live

    @property
    def fitted(self) -> bool:
        """Whether the tracker has been initialised (Fit)."""
        return self.tracker.frame is not None

    @property
    def clicks(self) -> dict:
        """Clicks before the fit: ``{(camera, marker): (u, v)}`` px as used (after snapping)."""
        return {(self.rig.names[c], self.model.marker_names[m]): k.uv
                for (c, m), k in sorted(self._clicks.items())}

    @property
    def click_frame(self) -> int | None:
        """The frame the clicks were made in (None before the first click)."""
        return self._click_frame

    # the parts of the app, for tests, benchmarks and people who want to restyle a view
    @property
    def camera_figures(self) -> tuple:
        """The camera views' figures, in camera order (ipympl canvases)."""
        return tuple(self._figs)

    @property
    def camera_axes(self) -> tuple:
        """The camera views' axes (data coordinates are OpenCV image pixels)."""
        return tuple(self._axes)

    @property
    def camera_labels(self) -> tuple:
        """The labels above the camera views (ipywidgets.HTML: camera, frame, time)."""
        return tuple(self._labels)

    @property
    def overlays(self) -> tuple:
        """The camera views' :class:`batbench.viz.CameraOverlay` (their ``layers``)."""
        return tuple(self._overlays)

    @property
    def traces(self):
        """The :class:`batbench.viz.AngleTraces` of the chosen angles (off-screen panels)."""
        return self._traces

    @property
    def traces_figure(self):
        """The shown traces figure: the panels' pixels and the frame cursor."""
        return self._traces_fig

    @property
    def traces_cursor(self):
        """The frame cursor over the traces (a LineCollection in display pixels)."""
        return self._traces_cursor

    @property
    def angles(self) -> tuple:
        """The angles traced (``track.angle`` names)."""
        return tuple(self._angles)

    @property
    def figure_3d(self):
        """The 3D view's figure."""
        return self._fig3d

    @property
    def buttons(self) -> dict:
        """The action buttons by name: prev, next, fit, track, stop, smooth, save, undo,
        retrack."""
        return dict(self._buttons)

    @property
    def picker(self):
        """The marker list (ipywidgets.Select; labels give each marker's state)."""
        return self._picker

    @property
    def status(self) -> str:
        """The status line: frame, NIS, outliers, then the latest message."""
        return self._status_text()

    # ------------------------------------------------------------------ user actions
    @_ui
    def goto(self, frame):
        """Show ``frame`` (a frame number). The frame right after the last tracked one is
        tracked first (so next and play step the tracker)."""
        f = self._check_frame(frame)
        t = self.tracker
        traces = False
        if self.fitted and f == t.frame + 1 and not self._tracked(f) and t.stage == "updated":
            known = getattr(self, "_traces_tracked", None) == t.frame
            t.step()
            # stepping on adds one point to each trace: that point only, onto the traces
            # as they were (all of them again if the tracker moved behind the workbench)
            if known:
                self._trace_step()
            else:
                traces = True
        self.frame = f
        self._render(traces=traces)
        self._say("")
        self._prefetch(f + 1)
        return f

    def next(self):
        """One frame on (tracked first if it is the next to track)."""
        return self.goto(min(self.frame + 1, int(self.frames[-1])))

    def previous(self):
        """One frame back."""
        return self.goto(max(self.frame - 1, int(self.frames[0])))

    @_ui
    def select_marker(self, name):
        """Select the marker the next click places (before the fit) or prefers (after)."""
        name = str(name)
        if name not in self.model.marker_names:
            raise InputError(f"no marker {name!r} in model {self.model.name!r}; markers are "
                             + ", ".join(self.model.marker_names))
        self.marker = name
        if self._picker.value != name:
            self._updating = True
            try:
                self._picker.value = name
            finally:
                self._updating = False
        self._render()
        return name

    @_ui
    def click(self, camera, uv):
        """What a click on ``camera``'s canvas at pixel ``uv = (u, v)`` (OpenCV) does now.

        Before the fit it places the selected marker (snapped to the nearest corner unless
        ``snap`` is off) and draws its epipolar curves in the other cameras; after the fit it
        corrects a marker in that camera at this frame (:meth:`Tracker.correct_at`), re-tracking
        up to where tracking had got.

        Returns
        -------
        (2,) ndarray or None
            The pixel used (after snapping), None when the click was refused (see status).
        """
        c, uv = self._check_click(camera, uv)
        if not self.fitted:
            return self._place(c, uv)
        return self._correct(c, uv)

    @_ui
    def correct(self, camera, marker, uv):
        """Correct ``marker`` in ``camera`` at the frame shown to pixel ``uv`` (OpenCV): what a
        click near it does after the fit, with the marker named instead of picked.

        Returns
        -------
        (2,) ndarray or None
            The measurement used, None when refused (see status).
        """
        if not self.fitted:
            raise InputError("a correction needs a fitted model: click markers (two cameras "
                             "each) and press Fit first")
        c, uv = self._check_click(camera, uv)
        if str(marker) not in self.model.marker_names:
            raise InputError(f"no marker {marker!r} in model {self.model.name!r}")
        return self._correct(c, uv, marker=self.model.marker_names.index(str(marker)))

    def _check_click(self, camera, uv):
        c = self._camera_index(camera)
        cam = self.rig[c]
        uv = np.asarray(uv, dtype=float).reshape(-1)
        if uv.shape != (2,) or not np.isfinite(uv).all():
            raise InputError(f"a click is a pixel (u, v); got {uv}")
        if not cam.in_image(uv[None])[0]:
            raise InputError(f"click at ({uv[0]:.1f}, {uv[1]:.1f}) is outside camera "
                             f"{cam.name!r}'s {cam.size[0]}x{cam.size[1]} image")
        return c, uv

    @_ui
    def fit(self, *, observations=False, frame=None):
        """Initialise the tracker from the clicks (paper eq. 2–6); lists weak joints.

        Parameters
        ----------
        observations : bool
            Fit to the imported observations (DLTdv, Argus) instead of clicks: of ``frame``, or
            of the first frame with enough markers.
        frame : int, optional
            With ``observations``: the frame to fit.

        Returns
        -------
        InitialFit or None
        """
        if observations:
            fit = self.tracker.initialize(frame=None if frame is None else
                                          self._check_frame(frame))
            self.frame = int(self.tracker.frame)
            self._history.append(("fit",))
            self._autosave()
            self._render(traces=True)
            self._say(f"fitted the observations of frame {self.frame}"
                      + ("; weakly determined: " + ", ".join(fit.weak) if fit.weak else ""))
            return fit
        if not self._clicks:
            raise InputError("no clicks yet: select a marker, click it in two or more cameras "
                             "(at least three of body_front, body_rear and the shoulders), "
                             "then Fit")
        uv, sig = self._click_arrays()
        from batbench.tracker import InitializationError

        try:
            fit = self.tracker.initialize(frame=self._click_frame, clicks=uv, sigma=sig)
        except InitializationError as exc:
            raise InitializationError(f"Fit failed: {exc}") from None
        self._history.append(("fit",))
        self._restored = None
        self.frame = int(self._click_frame)
        self._autosave()
        self._render(traces=True)
        rms = np.sqrt(np.nanmean(fit.residual_px ** 2))
        parts = [f"fitted {len(self._clicks)} clicks (RMS residual {rms:.2f} px, scale "
                 f"{fit.scale:.3f})"]
        if fit.unobserved:
            parts.append("these joints are not determined (held by the prior): "
                         + ", ".join(fit.unobserved))
        if fit.weak:
            parts.append("weakly determined: " + ", ".join(fit.weak))
        self._say("; ".join(parts), level="warn" if fit.unobserved else "info")
        return fit

    @_ui
    def track(self, n_frames=None, *, to=None):
        """Track ``n_frames`` more frames (or up to frame ``to``, inclusive; default the end).

        Returns
        -------
        int or None
            The last frame tracked.
        """
        self._require_fit("tracking")
        stop = self._stop(n_frames, to)
        last = None
        self._cancel = False
        self._progress.max = max(1, stop - self.tracker.frame - 1)
        self._progress.value = 0
        for k, f in enumerate(self.tracker.iter_run(stop), 1):
            last = f
            self._progress.value = k
            if self._cancel:
                break
        return self._after_track(last)

    def stop(self):
        """Cancel tracking in progress (between two frames) and stop playing."""
        self._cancel = True
        self._play.playing = False

    @_ui
    def smooth(self):
        """RTS-smooth everything tracked; the traces show the smoothed estimate too."""
        self._require_fit("smoothing")
        out = self.tracker.smooth()
        self._render(traces=True)
        self._say(f"smoothed frames {self._tracked_range()}")
        return out

    @_ui
    def save(self, path=None, *, smoothed=None):
        """Save the track (NetCDF, with clicks and corrections); also the smoothed track, as
        ``<name>.smoothed.nc``, when it has been smoothed. Returns the path written."""
        self._require_fit("saving")
        path = self.output if path is None else Path(path)
        if path is None:
            raise InputError("save(path): no default output (no sequence folder or autosave); "
                             "pass a path")
        path = Path(path)
        written = self.tracker.save(path)
        extra = ""
        if smoothed is not False and self.tracker.smoothed is not None:
            spath = path.with_name(path.stem + ".smoothed" + path.suffix)
            self.tracker.save(spath, smoothed=True)
            extra = f" and {spath.name}"
        self.output = written
        self._say(f"saved {written}{extra}")
        return written

    @_ui
    def undo(self):
        """Take back the last click or correction (a Fit is not undone: Fit again)."""
        while self._history and self._history[-1][0] == "fit":
            self._history.pop()
        if not self._history:
            raise InputError("nothing to undo")
        kind, *rest = self._history.pop()
        if kind == "click":
            key, previous, frame_before = rest
            if previous is None:
                self._clicks.pop(key, None)
            else:
                self._clicks[key] = previous
            if not self._clicks:
                self._click_frame = None
            elif frame_before is not None:
                self._click_frame = frame_before
            self._record_clicks()
            msg = (f"undid the click of {self.model.marker_names[key[1]]} in "
                   f"{self.rig.names[key[0]]}")
        else:
            correction, tracked_to = rest
            self.tracker.undo()
            self._corrections.pop()
            self._retrack_to(tracked_to)
            msg = (f"undid the correction of {correction.marker} in {correction.camera} at "
                   f"frame {correction.frame}")
        self._autosave()
        self._render(traces=True)
        self._say(msg)
        return True

    @_ui
    def retrack(self):
        """Replay a restored session: fit its clicks, apply its corrections, track as far."""
        session = self._restored
        if session is None:
            raise InputError("no restored session to re-track (see the status when opening)")
        fit = self.fit.__wrapped__(self)
        for k in session.corrections:
            self.tracker.correct_at(k.frame, k.camera, k.marker, k.uv, k.sigma, snap=k.snap)
            self._corrections.append(k)
            self._history.append(("correction", k, None))
        if session.tracked_to is not None and session.tracked_to > self.tracker.frame:
            for _ in self.tracker.iter_run(self._frame_stop(session.tracked_to)):
                pass
        self._restored = None
        if session.frame is not None:
            self.frame = self._check_frame(session.frame)
        self._autosave()
        self._render(traces=True)
        self._say(f"re-tracked the restored session to frame {self.tracker.frame} "
                  f"({len(session.corrections)} corrections)")
        return fit

    # ------------------------------------------------------------------ click internals
    def _place(self, c, uv):
        m = self.model.marker_names.index(self.marker)
        if self._click_frame is not None and self._clicks and self.frame != self._click_frame:
            raise InputError(f"the clicks are in frame {self._click_frame}: go back there to "
                             "click, or undo them to start in this frame")
        used, snapped = uv.copy(), False
        if self.snap and self._has_images:
            used, snapped = self._snap(c, uv)
        key = (c, m)
        self._history.append(("click", key, self._clicks.get(key), self._click_frame))
        self._click_frame = self.frame
        self._clicks[key] = Click(self.rig.names[c], self.marker, tuple(map(float, used)),
                                  tuple(map(float, uv)), float(self.tracker.config.click_sigma_px),
                                  bool(snapped))
        self._record_clicks()
        self._autosave()
        self._render()
        n = sum(1 for (_, mm) in self._clicks if mm == m)
        self._say(f"{self.marker} clicked in {self.rig.names[c]}"
                  + (f" (snapped {np.hypot(*(used - uv)):.1f} px)" if snapped else "")
                  + f"; in {n} camera(s)" + ("" if n > 1 else ": click it in another camera"))
        return used

    def _snap(self, c, uv):
        from batbench.features import refine_click
        from batbench.tracker.images import ImageConfig

        cfg = getattr(self.tracker.evidence, "config", None)
        cfg = cfg if isinstance(cfg, ImageConfig) else ImageConfig()
        m = refine_click(self._image(c, self.frame), uv, cfg.snap_radius, config=cfg.corners)
        if bool(m.found):
            return np.asarray(m.uv, float), True
        return uv, False

    def _correct(self, c, uv, marker=None):
        t = self.tracker
        f = self.frame
        m = self._pick_marker(c, uv) if marker is None else marker
        if f < t.initial_frame:
            raise InputError(f"frame {f} is before the fitted frame {t.initial_frame}: "
                             "corrections start there")
        tracked_to = t.frame
        name = self.model.marker_names[m]
        k = Correction(int(f), self.rig.names[c], name, tuple(map(float, uv)), None,
                       bool(self.snap))
        t.correct_at(f, c, m, uv, snap=self.snap)
        self._corrections.append(k)
        self._history.append(("correction", k, tracked_to))
        self._retrack_to(tracked_to)
        self._autosave()
        self._render(traces=True)
        used = self._at("observed_uv", self._index(f))[c, m]
        if not self._tracked(f):
            used = np.asarray(uv, float)
            self._say(f"correction of {name} in {self.rig.names[c]} at frame {f} recorded: it "
                      "is used when tracking gets there")
        else:
            self._say(f"corrected {name} in {self.rig.names[c]} at frame {f}"
                      + (f"; re-tracked to frame {t.frame}" if t.frame > f else ""))
        return np.asarray(used, float)

    def _pick_marker(self, c, uv):
        """The marker a click after the fit corrects (see ``pick_radius``)."""
        est = self._estimates()[c]                                    # (M, 2)
        d = np.linalg.norm(est - uv, axis=-1)
        sel = self.model.marker_names.index(self.marker)
        if np.isfinite(d[sel]) and d[sel] <= self.pick_radius:
            return sel
        if np.isfinite(d).any() and np.nanmin(d) <= self.pick_radius:
            return int(np.nanargmin(d))
        return sel

    def _retrack_to(self, tracked_to):
        """After a correction or undo moved the tracker back, track again as far as before."""
        t = self.tracker
        if tracked_to is not None and t.frame is not None and t.frame < tracked_to:
            for _ in t.iter_run(self._frame_stop(tracked_to)):
                pass

    def _click_arrays(self):
        C, M = len(self.rig), self.model.n_marker
        uv = np.full((C, M, 2), np.nan)
        sig = np.full((C, M), float(self.tracker.config.click_sigma_px))
        for (c, m), k in self._clicks.items():
            uv[c, m], sig[c, m] = k.uv, k.sigma
        return uv, sig

    def _record_clicks(self):
        uv, sig = self._click_arrays()
        frame = self._click_frame if self._click_frame is not None else self.frame
        self.tracker.record_clicks(frame, uv, sig)

    # ------------------------------------------------------------------ session
    def _session(self) -> Session:
        return Session(
            sequence=str(getattr(self.sequence, "path", "")), cameras=tuple(self.rig.names),
            markers=tuple(self.model.marker_names), click_frame=self._click_frame,
            clicks=tuple(v for _, v in sorted(self._clicks.items())), fitted=self.fitted,
            corrections=tuple(self._corrections), tracked_to=self.tracker.frame,
            frame=int(self.frame))

    def _autosave(self):
        if self.autosave is not None and self._ready:
            write_session(self._session(), self.autosave)

    def _restore(self) -> str | None:
        if self.autosave is None:
            return None
        try:
            session = read_session(self.autosave)
        except BatbenchError as exc:
            return f"could not restore {self.autosave} ({exc}); it will be overwritten"
        if session is None:
            return None
        if tuple(session.cameras) != tuple(self.rig.names) or \
                not set(session.markers) <= set(self.model.marker_names):
            return (f"{self.autosave} is a session of other cameras or markers; not restored "
                    "(it will be overwritten)")
        names = list(self.model.marker_names)
        self._clicks = {(self.rig.index(k.camera), names.index(k.marker)): k
                        for k in session.clicks}
        self._click_frame = session.click_frame
        if self._clicks:
            self._record_clicks()
        if session.frame is not None and session.frame in self.frames:
            self.frame = int(session.frame)
        n_c, n_k = len(session.clicks), len(session.corrections)
        msg = (f"restored {n_c} click(s) and {n_k} correction(s) from {self.autosave.name} "
               f"(saved {session.saved})")
        if session.fitted or n_k:
            self._restored = session
            msg += (f"; press Re-track to fit them and track to frame {session.tracked_to}"
                    if session.tracked_to is not None else "; press Re-track to fit them")
        return msg

    # ------------------------------------------------------------------ checks and lookups
    def _camera_index(self, camera) -> int:
        if isinstance(camera, int | np.integer):
            if not 0 <= int(camera) < len(self.rig):
                raise InputError(f"camera {camera} out of range; cameras are "
                                 f"{list(self.rig.names)}")
            return int(camera)
        if str(camera) not in self.rig.names:
            raise InputError(f"no camera {camera!r}; cameras are {list(self.rig.names)}")
        return self.rig.index(str(camera))

    def _check_frame(self, frame) -> int:
        try:
            f = int(frame)
        except (TypeError, ValueError):
            raise InputError(f"a frame is a frame number; got {frame!r}") from None
        if f not in self._frame_numbers:
            raise InputError(f"frame {f} is not in this sequence (frames {self.frames[0]}.."
                             f"{self.frames[-1]})")
        return f


    def _at(self, name, i) -> np.ndarray:
        """Frame position ``i`` of a track variable: one frame read, no Dataset built."""
        return self.tracker.frame_values(name, int(self.frames[i]))

    def _index(self, frame) -> int:
        return int(np.searchsorted(self.frames, frame))

    def _frame_stop(self, last) -> int | None:
        """``stop`` (exclusive frame number) of :meth:`Tracker.iter_run` to track to ``last``."""
        i = self._index(last)
        return None if i + 1 >= self.frames.size else int(self.frames[i + 1])

    def _stop(self, n_frames, to):
        t = self.tracker
        if to is not None:
            last = self._check_frame(to)
        elif n_frames is not None:
            n = int(n_frames)
            if n < 1:
                raise InputError(f"track(n_frames): at least one frame; got {n_frames}")
            last = int(self.frames[min(self._index(t.frame) + n, self.frames.size - 1)])
        else:
            last = int(self.frames[-1])
        if last <= t.frame:
            raise InputError(f"already tracked to frame {t.frame}; track to a later frame "
                             f"(or rewind by correcting an earlier one)")
        return self._frame_stop(last)

    def _require_fit(self, what):
        if not self.fitted:
            raise InputError(f"{what} needs a fitted model: click markers (two cameras each) and "
                             "press Fit first")

    def _tracked(self, frame) -> bool:
        return bool(np.isfinite(self._at("q", self._index(frame))[0]))

    def _tracked_range(self) -> str:
        ok = np.flatnonzero(np.isfinite(self._live["q"].values[:, 0]))
        return f"{self.frames[ok[0]]}–{self.frames[ok[-1]]}" if ok.size else "none"

    def _after_track(self, last):
        if last is not None:
            self.frame = int(last)
        self._autosave()
        self._render(traces=True)
        new = [m for m in self.tracker.messages[-3:]]
        self._say(f"tracked to frame {self.tracker.frame}"
                  + (" (stopped)" if self._cancel else "")
                  + ("; " + "; ".join(new) if new else ""))
        return last

    # ------------------------------------------------------------------ images and estimates
    def _image(self, c, frame):
        if not self._has_images:
            return None
        key = (c, int(frame))
        entry = self._image_cache.get(key)
        if entry is None:
            ev = self.tracker.evidence
            if hasattr(ev, "frame_image") and getattr(ev, "name", "") == "images":
                return ev.frame_image(self.tracker.sequence, c, int(frame))  # its cache
            entry = self._image_cache[key] = self.sequence.frames(c, int(frame))
        if not isinstance(entry, np.ndarray):
            entry = self._image_cache[key] = entry.result()
        return entry

    def _prefetch(self, frame):
        """Read the frames of ``frame`` in a background thread (PNG decoding is a third of a
        step); only from image folders, whose reads are independent files (a video decoder
        is shared with the tracker's reader and must not be read from two threads)."""
        if not self._has_images or frame not in self._frame_numbers:
            return
        if getattr(self.tracker.evidence, "name", "") == "images" and not self._tracked(frame):
            return                    # tracking will read it, into the tracker's cache
        if not all(Path(self.sequence.video_path(c)).is_dir() for c in range(len(self.rig))):
            return
        from concurrent.futures import ThreadPoolExecutor

        if self._reader is None:
            self._reader = ThreadPoolExecutor(1, thread_name_prefix="batbench-workbench-frames")
        for c in range(len(self.rig)):
            key = (c, int(frame))
            if key not in self._image_cache:
                self._image_cache[key] = self._reader.submit(self.sequence.frames, c, int(frame))
        keep = {(c, f) for c in range(len(self.rig)) for f in (self.frame, int(frame))}
        for key in [k for k in self._image_cache if k not in keep][:-2 * len(self.rig) or None]:
            del self._image_cache[key]

    def _estimates(self, frame=None):
        """Model markers of ``frame`` projected into every camera ``(C, M, 2)`` px (NaN)."""
        i = self._index(self.frame if frame is None else frame)
        xyz = self._at("marker_xyz", i)
        if not np.isfinite(xyz).all():
            pred = self._at("predicted_uv", i)
            return pred
        return self.rig.project(xyz)

    # ------------------------------------------------------------------ status line
    def _say(self, msg, level="info"):
        if msg:
            self._status_msg, self._status_level = msg, level
            self.messages.append(msg)
        if hasattr(self, "_status"):
            color = {"info": "#1b5e20", "warn": "#8a6d00", "error": "#b71c1c"}[
                self._status_level]
            # a box of fixed height: a message that wraps to another line (or stops
            # wrapping) would move the views below it under the pointer, between the moment
            # the user aims and the click (measured: 28 CSS px, 105 image px, in a browser)
            self._status.value = (f"<div style='height:{STATUS_LINES * STATUS_LINE_PX}px;"
                                  f"line-height:{STATUS_LINE_PX}px;overflow-y:auto'>"
                                  f"<span style='font-family:monospace'>"
                                  f"{html.escape(self._frame_info())}</span> — <span style="
                                  f"'color:{color}'>{html.escape(self._status_msg)}</span></div>")

    def _frame_info(self) -> str:
        i = self._index(self.frame)
        parts = [f"frame {self.frame}"]
        if self._tracked(self.frame):
            nis, n = self._at("nis", i), self._at("n_measurements", i)
            if np.isfinite(nis):
                parts.append(f"NIS {nis:.1f} ({n} meas.)")
            parts.append(f"{int(self._at('n_rejected', i))} outliers rejected")
            if self._at("diverged", i):
                parts.append("DIVERGED")
        elif self.fitted:
            parts.append(f"not tracked (tracked to {self.tracker.frame})")
        else:
            parts.append(f"{len(self._clicks)} clicks, not fitted")
        return " · ".join(parts)

    def _status_text(self) -> str:
        return f"{self._frame_info()} — {self._status_msg}"

    def _hint(self) -> str:
        if self.fitted:
            return "tracking: click near a marker to correct it"
        return ("select a marker, click it in two or more cameras, then Fit "
                "(zoom/pan from each view's toolbar; clicks while zooming are ignored)")

    # ------------------------------------------------------------------ UI
    def _figure(self, figsize, **kw):
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize, dpi=80, **kw)
        try:
            from ipympl.backend_nbagg import FigureManager
        except ImportError:       # no ipympl: a static canvas (tests, scripts)
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            FigureCanvasAgg(fig)
            return fig
        canvas = _canvas_class()(fig)
        FigureManager(canvas, 0)
        canvas.header_visible = False
        canvas.footer_visible = False
        canvas.resizable = False
        canvas.toolbar_position = "left"
        canvas.capture_scroll = False
        return fig

    def _build_ui(self, inches):
        import ipywidgets as w

        from batbench.viz import CameraOverlay, Skeleton3D, marker_links

        links = marker_links(self.model)
        self._figs, self._axes, self._overlays = [], [], []
        self._labels = []
        for c, cam in enumerate(self.rig):
            wpx, hpx = cam.size
            fig = self._figure((inches, inches * hpx / wpx))
            ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_axis_off()
            self._figs.append(fig)
            self._axes.append(ax)
            # the title is a label above the canvas: the browser sets text for free, where
            # matplotlib's glyph-by-glyph text took half of each view's redraw
            self._overlays.append(CameraOverlay(ax, cam.size, links, title=False))
            self._labels.append(w.HTML(cam.name, layout=w.Layout(margin="0 0 0 4px")))
            fig.canvas.mpl_connect("button_press_event", lambda e, c=c: self._on_press(e, c))
            fig.canvas.mpl_connect("key_press_event", self._on_key)
        self._traces_fig = self._figure((5.2, 1.2 + 1.1 * len(self._angles)))
        self._traces_fig.canvas.mpl_connect("button_press_event", self._on_trace_press)
        self._make_traces()
        self._fig3d = self._figure((3.6, 3.4))
        ax3 = self._fig3d.add_axes((0, 0, 1, 1), projection="3d")
        self._skeleton3d = Skeleton3D(ax3, self.model)
        self._label3d = w.HTML("3D", layout=w.Layout(margin="0 0 0 4px"))

        self._updating = False
        self._picker = w.Select(options=self._picker_options(), value=self.marker, rows=16,
                                layout=w.Layout(width="260px"))
        self._picker.observe(self._on_pick, names="value")
        f0, f1 = int(self.frames[0]), int(self.frames[-1])
        self._slider = w.IntSlider(value=self.frame, min=f0, max=f1, description="frame",
                                   continuous_update=False, layout=w.Layout(width="420px"))
        self._slider.observe(self._on_slider, names="value")
        self._play = w.Play(value=self.frame, min=f0, max=f1, interval=150, description="play")
        w.jslink((self._play, "value"), (self._slider, "value"))
        self._target = w.BoundedIntText(value=min(f1, f0 + 30), min=f0, max=f1,
                                        description="to frame", layout=w.Layout(width="150px"))
        self._progress = w.IntProgress(value=0, min=0, max=1, layout=w.Layout(width="140px"))
        self._snap_box = w.Checkbox(value=self.snap, description="snap to corners", indent=False,
                                    layout=w.Layout(width="140px"))
        self._snap_box.observe(lambda ch: setattr(self, "snap", bool(ch["new"])), names="value")
        buttons = {}
        for key, label, tip, handler in [
            ("prev", "◀", "previous frame (left arrow on a view)", lambda _: self.previous()),
            ("next", "▶", "next frame; tracks it if it is the next (right arrow)",
             lambda _: self.next()),
            ("fit", "Fit", "initialise from the clicks", lambda _: self.fit()),
            ("track", "Track", "track to the frame given", self._on_track_button),
            ("stop", "Stop", "stop tracking or playing", lambda _: self.stop()),
            ("smooth", "Smooth", "RTS smoother over what is tracked", lambda _: self.smooth()),
            ("save", "Save", "save the track (NetCDF)", lambda _: self.save()),
            ("undo", "Undo", "take back the last click or correction", lambda _: self.undo()),
            ("retrack", "Re-track", "replay a restored session", lambda _: self.retrack()),
        ]:
            b = w.Button(description=label, tooltip=tip,
                         layout=w.Layout(width="46px" if len(label) < 2 else "86px"))
            b.on_click(handler)
            buttons[key] = b
        self._buttons = buttons
        self._angle_box = w.SelectMultiple(
            options=[str(a) for a in self.ds[schema.ANGLE].values], value=tuple(self._angles),
            rows=6, description="traces", layout=w.Layout(width="300px"))
        self._angle_box.observe(self._on_angles, names="value")
        self._status = w.HTML(layout=w.Layout(width="100%"))
        canvases = [w.VBox([label, f.canvas if isinstance(f.canvas, w.DOMWidget) else
                            w.HTML("(no ipympl)")])
                    for f, label in zip(self._figs, self._labels, strict=True)]
        grid = w.GridBox(canvases, layout=w.Layout(
            grid_template_columns=f"repeat({min(2, len(canvases))}, max-content)",
            grid_gap="4px"))
        frame_row = w.HBox([buttons["prev"], self._slider, buttons["next"], self._play])
        action_row = w.HBox([buttons["fit"], self._target, buttons["track"], buttons["stop"],
                             self._progress, buttons["smooth"], buttons["undo"], buttons["save"],
                             buttons["retrack"], self._snap_box])
        lower = [self._traces_fig.canvas, self._fig3d.canvas]
        lower = [c if isinstance(c, w.DOMWidget) else w.HTML("") for c in lower]
        lower[1] = w.VBox([self._label3d, lower[1]])
        # ipympl's toolbar is absolutely positioned over the canvas's left edge, where in
        # fade-in-fade-out mode it appears as the pointer enters and swallows clicks on the
        # image under it (measured: a marker 35 px from a view's left edge could not be
        # clicked). The margin puts the toolbar beside each canvas instead.
        style = w.HTML("<style>.batbench-workbench .jupyter-matplotlib-figure "
                       f"{{margin-left: {TOOLBAR_GUTTER_PX}px;}}</style>")
        self.widget = w.VBox([
            style, action_row, frame_row, self._status,
            w.HBox([w.VBox([w.HTML("<b>markers</b> (state in this frame)"), self._picker,
                            self._angle_box]), grid]),
            w.HBox(lower),
        ])
        self.widget.add_class("batbench-workbench")

    def _make_traces(self):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure
        from matplotlib.transforms import IdentityTransform

        from batbench.viz import AngleTraces

        # The traces are drawn into an off-screen figure and shown as its pixels: a frame step
        # moves only the cursor, and redrawing three panels of lines, bands and labels for it
        # was the slowest part of a step (90 ms against 5 ms for the pixels and the cursor).
        shown = self._traces_fig
        shown.clear()
        src = Figure(figsize=shown.get_size_inches(), dpi=shown.dpi)
        FigureCanvasAgg(src)
        n = max(1, len(self._angles))
        axes = src.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
        # fixed margins: a layout engine re-measures every label on each draw (0.2 s)
        src.subplots_adjust(left=0.13, right=0.98, top=0.93, bottom=0.1 + 0.25 / n,
                            hspace=0.45)
        self._traces = AngleTraces(axes, self._angles, min_span=self._typical_spans())
        # the traced angles' columns of the track's joint_angle, for each step's new point
        names = [str(a) for a in self._live[schema.ANGLE].values]
        self._angle_columns = [names.index(a) for a in self._angles]
        self._traces_backdrop = shown.add_artist(_Pixels(src, lambda: self._traces.data_artists))
        self._traces_cursor = shown.add_artist(LineCollection(
            [], colors="0.2", linewidths=1.0, transform=IdentityTransform(), zorder=3))

    def _typical_spans(self):
        """Degrees each traced angle typically sweeps in flight: twice its spread in the
        tracker's pose prior (NaN without one), the least y range of its panel.

        Stepping on adds a frame to the traces at every step, and a panel whose limits
        change is drawn again whole, text and all (50-100 ms against 5 ms for its data): on
        the sample, limits fitted to the first frames' few degrees moved 11 times in the
        first 60 frames tracked, limits at least as wide as the joint's typical sweep
        (bat52's elbow, wrist and knee flexion: 51, 64 and 21 degrees; the sample's sweep
        42, 60 and 25) 3 times, none in the first 36.
        """
        prior = self.tracker.config.pose_prior
        joints = list(self.model.joint_names)
        spans = np.full(len(self._angles), np.nan)
        if prior is None or not prior.per_dof:
            return spans
        _, std, _ = prior.arrays(joints)
        for k, name in enumerate(self._angles):
            if name in joints:
                spans[k] = 2 * np.degrees(std[joints.index(name)])
        return spans

    def _set_trace_cursor(self, t_ms):
        segments = []
        for ax in self._traces.axes[:len(self._angles)]:
            x = ax.transData.transform((t_ms, 0.0))[0]
            if ax.bbox.x0 <= x <= ax.bbox.x1:
                segments.append([(x, ax.bbox.y0), (x, ax.bbox.y1)])
        self._traces_cursor.set_segments(segments)

    def _picker_options(self):
        i = self._index(self.frame)
        tracked = self._tracked(self.frame)
        n_meas = np.isfinite(self._at("observed_uv", i)[..., 0]).sum(0)
        n_vis = self._at("visible", i).sum(0)
        n_click = np.zeros(self.model.n_marker, int)
        if self._click_frame == self.frame and not self.fitted:
            for (_, m) in self._clicks:
                n_click[m] += 1
        for k in self.tracker.corrections:
            if k[0] == self.frame:
                n_click[self.model.marker_names.index(k[2])] += 1
        return [(f"{name:<15} {marker_state(n_click[m], n_meas[m], n_vis[m], tracked)}", name)
                for m, name in enumerate(self.model.marker_names)]

    def _render(self, *, traces=False):
        """Bring every view to the current frame; only changed artists are touched."""
        if not self._ready:
            return
        f, i = self.frame, self._index(self.frame)
        ds = self._live
        sel = self.model.marker_names.index(self.marker)
        tracked = self._tracked(f)
        est = self._estimates() if tracked else np.full((len(self.rig), self.model.n_marker, 2),
                                                        np.nan)
        pred, cov = self._at("predicted_uv", i), self._at("predicted_uv_cov", i)
        vis = self._at("visible", i).astype(bool)
        if tracked:
            meas, src = self._at("observed_uv", i), self._at("observed_source", i)
        else:
            meas, src = self._obs[0][i], self._obs[1][i]
        clicks_here = (self._click_frame == f) and bool(self._clicks)
        cuv, _ = self._click_arrays()
        corr = [k for k in self.tracker.corrections if k[0] == f]
        t_ms = 1e3 * float(ds[schema.TIME].values[i])
        for c, ov in enumerate(self._overlays):
            changed = ov.set_image(self._image(c, f))
            changed |= ov.set_model(est[c])
            changed |= ov.set_prediction(pred[c], cov[c], vis[c])
            changed |= ov.set_measurements(meas[c], src[c])
            pts = [cuv[c][np.isfinite(cuv[c, :, 0])]] if clicks_here and not self.fitted else []
            pts += [np.array([k[3]]) for k in corr if k[1] == self.rig.names[c]]
            changed |= ov.set_clicks(np.concatenate(pts) if pts else np.empty((0, 2)))
            if clicks_here and self.fitted and self.tracker.frame is not None:
                ok = np.isfinite(cuv[c, :, 0])
                changed |= ov.set_residuals(cuv[c][ok], est[c][ok])
            else:
                changed |= ov.set_residuals(np.empty((0, 2)), np.empty((0, 2)))
            changed |= ov.set_epipolar(self._epipolar(c, sel) if clicks_here and
                                       not self.fitted else [])
            ring = est[c, sel] if tracked else (cuv[c, sel] if clicks_here else None)
            changed |= ov.set_selected(ring)
            if ov.set_title(f"{self.rig.names[c]} · frame {f} · {t_ms:.1f} ms"):
                self._labels[c].value = (f"<span style='font-size:11px'>"
                                         f"{html.escape(ov.title_text)}</span>")
            if changed:
                self._dirty.add(self._figs[c])
        q = self._at("q", i) if tracked else np.full(self.model.n_q, np.nan)
        key3d = (f if tracked else None, q.tobytes())
        if key3d != getattr(self, "_last_3d", None):          # the 3D view is the slowest
            self._last_3d = key3d
            scale = self.tracker.layout.scale_of(self._at("state_mean", i)) if tracked else None
            self._skeleton3d.update(q, scale=scale)
            # a label above the canvas: an axes title makes a 3D draw measure its hidden
            # axes (19 ms of 30)
            self._label3d.value = (f"<span style='font-size:11px'>3D · "
                                   f"{f'frame {f}' if tracked else 'not tracked'}</span>")
            self._dirty.add(self._fig3d)
        if traces:
            names = self._angles
            mean = ds["joint_angle"].sel(angle=names).values
            std = ds["joint_angle_std"].sel(angle=names).values
            sm = self.tracker.smoothed
            self._traces.update(1e3 * ds[schema.TIME].values, mean, std,
                                smoothed=None if sm is None else
                                sm["joint_angle"].sel(angle=names).values)
            self._traces_backdrop.stale_source = True
            self._traces_tracked = self.tracker.frame
            self._last_cursor = None          # the axes limits may have moved
            self._dirty.add(self._traces_fig)
        if t_ms != getattr(self, "_last_cursor", None):
            self._last_cursor = t_ms
            self._set_trace_cursor(t_ms)
            self._dirty.add(self._traces_fig)
        self._updating = True
        try:
            if self._slider.value != f:
                self._slider.value = f
            options = self._picker_options()
            if list(self._picker.options) != options:
                self._picker.options = options
                self._picker.value = self.marker
        finally:
            self._updating = False

    def _trace_step(self):
        """The traces after one step of the tracker: the frame it tracked set in each, as
        :meth:`AngleTraces.set_frame` (the same artists as a whole update of the traces,
        without reading the whole track again)."""
        t = self.tracker
        i = self._index(t.frame)
        cols = self._angle_columns
        self._traces.set_frame(i, self._at("joint_angle", i)[cols],
                               self._at("joint_angle_std", i)[cols])
        self._traces_backdrop.stale_source = True
        self._traces_tracked = t.frame
        self._dirty.add(self._traces_fig)

    def _epipolar(self, c, m):
        """Epipolar curves in camera ``c`` of marker ``m``'s clicks in the other cameras."""
        from batbench.cameras import epipolar_line

        cam = self.rig[c]
        w_, h_ = cam.size
        curves = []
        for (a, mm), k in self._clicks.items():
            if mm != m or a == c:
                continue
            line = epipolar_line(self.rig[a], cam, np.asarray(k.uv))       # ideal px of c
            n, d0 = line[:2], line[2]
            p0, d = -d0 * n, np.array([-n[1], n[0]])
            # sample the line over the image (ideal coordinates), then distort: a curve
            span = np.hypot(w_, h_)
            centre = np.array([w_ / 2, h_ / 2])
            s0 = (centre - p0) @ d
            s = np.linspace(s0 - span, s0 + span, 80)
            pts = cam.distort(p0 + s[:, None] * d)
            inside = (pts[:, 0] > -0.5) & (pts[:, 0] < w_ - 0.5) & (pts[:, 1] > -0.5) & \
                (pts[:, 1] < h_ - 0.5)
            if inside.sum() >= 2:
                curves.append(pts[inside])
        return curves

    def _flush(self):
        for fig in list(self._dirty):
            fig.canvas.draw_idle()
        self._dirty.clear()
        if self._ready:
            self._say("")

    # ------------------------------------------------------------------ widget callbacks
    def _on_press(self, event, c):
        from matplotlib.backend_bases import MouseButton

        if event.button != MouseButton.LEFT or event.inaxes is not self._axes[c]:
            return
        toolbar = getattr(event.canvas, "toolbar", None)
        if toolbar is not None and getattr(toolbar, "mode", ""):
            return                    # zooming or panning: not a click
        self.click(c, _event_pixel(self._axes[c], event))

    def _on_key(self, event):
        if event.key in ("right", "n"):
            self.next()
        elif event.key in ("left", "p"):
            self.previous()

    def _on_trace_press(self, event):
        # the shown figure holds pixels only: find the panel under the press in the source
        for ax in self._traces.axes[:len(self._angles)]:
            if ax.bbox.contains(event.x, event.y):
                t_ms = ax.transData.inverted().transform((event.x, event.y))[0]
                t = 1e3 * self._live[schema.TIME].values
                self.goto(int(self.frames[int(np.argmin(np.abs(t - t_ms)))]))
                return

    def _on_pick(self, change):
        if not self._updating and change["new"] is not None:
            self.select_marker(change["new"])

    def _on_slider(self, change):
        if not self._updating:
            self.goto(change["new"])

    @_ui
    def _on_angles_impl(self, names):
        if not names:
            raise InputError("choose at least one angle to trace")
        self._angles = list(names)
        self._make_traces()
        self._last_cursor = None
        self._render(traces=True)

    def _on_angles(self, change):
        self._on_angles_impl(change["new"])

    def _on_track_button(self, _):
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            loop = None
        if loop is None or not self.fitted:
            self.track(to=self._target.value)
            return
        self._task = loop.create_task(self.track_async(to=self._target.value))

    async def track_async(self, n_frames=None, *, to=None):
        """:meth:`track` as a coroutine that yields to the event loop between frames, so a
        Stop (:meth:`stop`) is heard: what the Track button runs in a kernel."""
        try:
            self._require_fit("tracking")
            stop = self._stop(n_frames, to)
        except BatbenchError as exc:
            self._say(str(exc), level="error")
            self._flush()
            return
        self._cancel = False
        self._progress.max = max(1, stop - self.tracker.frame - 1 if stop else 1)
        self._progress.value = 0
        last = None
        for k, f in enumerate(self.tracker.iter_run(stop), 1):
            last = f
            self._progress.value = k
            if k % 10 == 0:
                self.frame = f
                self._render()
                self._flush()
            await asyncio.sleep(0)
            if self._cancel:
                break
        self._after_track(last)
        self._flush()

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)

    def close(self):
        """Close the widgets and the reader threads (the workbench's and the tracker's)."""
        if self._reader is not None:
            self._reader.shutdown(wait=True, cancel_futures=True)
            self._reader = None
        self.tracker.close()
        self.widget.close()


class _Pixels(Artist):
    """Draws another figure's rendering pixel for pixel (re-rendered when marked stale, or when
    the shown figure's dpi or size changed, e.g. on a high-resolution screen).

    ``dynamic`` (a callable returning artists of the source figure, above all its others)
    makes a re-render draw only those onto a kept rendering of the rest, as long as the dpi,
    size and every axes' limits are those of that rendering: the same pixels as a whole
    redraw (the traces' panels: 6 ms against 85 ms, most of it their text).
    """

    def __init__(self, source, dynamic=None):
        super().__init__()
        self.source, self.stale_source, self._buffer = source, True, None
        self.dynamic = dynamic
        self._background, self._background_key = None, None

    def _key(self):
        src = self.source
        return (src.dpi, tuple(src.get_size_inches()),
                tuple((*ax.get_xlim(), *ax.get_ylim()) for ax in src.axes))

    def _render_source(self):
        src = self.source
        dynamic = list(self.dynamic()) if self.dynamic is not None else []
        if not dynamic:
            src.canvas.draw()
            return
        key = self._key()
        if key != self._background_key:
            visible = [a.get_visible() for a in dynamic]
            for a in dynamic:
                a.set_visible(False)
            try:
                src.canvas.draw()
            finally:
                for a, v in zip(dynamic, visible, strict=True):
                    a.set_visible(v)
            self._background = src.canvas.copy_from_bbox(src.bbox)
            self._background_key = key
        else:
            src.canvas.restore_region(self._background)
        for a in dynamic:
            a.axes.draw_artist(a)

    def draw(self, renderer):
        fig, src = self.figure, self.source
        if self.stale_source or src.dpi != fig.dpi or \
                tuple(src.get_size_inches()) != tuple(fig.get_size_inches()):
            src.set_dpi(fig.dpi)
            src.set_size_inches(fig.get_size_inches())
            self._render_source()
            self._buffer = np.asarray(src.canvas.buffer_rgba()).copy()
            self.stale_source = False
        gc = renderer.new_gc()
        renderer.draw_image(gc, 0, 0, self._buffer[::-1])     # rows bottom-up for the renderer
        gc.restore()


_CANVAS = None


def _canvas_class():
    """ipympl's canvas, sending its pictures as PNGs encoded by OpenCV at zlib level 1 with
    no row filter.

    Every redraw is sent as a PNG of the whole canvas (changed pixels only, the rest
    transparent black); matplotlib encodes it with PIL at level 6, 4-5 ms for a camera view,
    as long as drawing it. PIL at level 1 takes half that; most of the rest is PIL's adaptive
    row filtering (each row tried with the five PNG filters). OpenCV's encoder with one fixed
    filter ("none") and level 1 takes 1.2 ms a camera view, 7 ms for the workbench's six
    canvases against PIL's 18 ms at level 1 (measured after a step on the sample), and the
    PNGs are as small (55 kB for the six): the views are mostly flat image regions and thin
    overlays, which the filters do not help zlib with. The pixels are the same: PNG is
    lossless (a test decodes what is sent).
    """
    global _CANVAS
    if _CANVAS is not None:
        return _CANVAS
    import cv2
    from ipympl.backend_nbagg import Canvas

    class _Canvas(Canvas):
        png_params = (cv2.IMWRITE_PNG_COMPRESSION, 1,
                      cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE)

        def get_diff_image(self):
            # matplotlib's FigureCanvasWebAggCore.get_diff_image (3.8-3.11), its encoder
            # replaced
            if not self._png_is_old:
                return None
            pixels = np.asarray(self.get_renderer().buffer_rgba())
            buff = pixels.view(np.uint32).squeeze(2)
            if (self._force_full or buff.shape != self._last_buff.shape
                    or (pixels[:, :, 3] != 255).any()):
                self.set_image_mode("full")
                output = buff
            else:
                self.set_image_mode("diff")
                output = np.where(buff != self._last_buff, buff, 0)
            self._last_buff = buff.copy()
            self._force_full = False
            self._png_is_old = False
            data = output.view(dtype=np.uint8).reshape((*output.shape, 4))
            # OpenCV writes BGRA as an RGBA PNG
            ok, png = cv2.imencode(".png", cv2.cvtColor(data, cv2.COLOR_RGBA2BGRA),
                                   list(self.png_params))
            if not ok:
                raise RuntimeError("OpenCV could not encode the canvas as PNG")
            return png.tobytes()

    _CANVAS = _Canvas
    return _CANVAS


def _open_source(source, config):
    """(sequence, tracker or None, note): a folder without frames opens in marker mode."""
    from batbench.io import open_sequence

    if hasattr(source, "rig"):
        return source, None, None
    path = Path(source)
    try:
        return open_sequence(path), None, None
    except SequenceError as exc:
        reason = exc
    # no frames (or unreadable ones): marker mode from the observations, if the folder has them
    from batbench.io import read_calibration
    from batbench.io.sequence import read_netcdf
    from batbench.tracker import Tracker

    toml = path / "sequence.toml"
    try:
        with open(toml, "rb") as f:
            head = tomllib.load(f)["sequence"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        raise reason from None
    obs_path = path / head.get("observations", "observations.nc")
    if not obs_path.is_file():
        raise SequenceError(f"{reason}; and {obs_path} is missing, so there is nothing to "
                            "track") from None
    rig = read_calibration(path / head.get("calibration", "calibration.toml"))
    names = [str(c) for c in head.get("cameras", rig.names)]
    if list(rig.names) != names:
        rig = rig.subset(names)
    obs = read_netcdf(obs_path)
    tracker = Tracker.from_observations(obs, rig, fps=head["fps"],
                                        model=head.get("model", "bat52"), config=config,
                                        title=f"batbench track of {head.get('name', path.name)}")

    class _NoFrames:          # what the workbench reads of a sequence
        has_frames = False

    seq = _NoFrames()
    seq.path, seq.observations, seq.rig, seq.name = path, obs, rig, head.get("name", path.name)
    note = (f"no frames ({reason}): marker mode on {obs_path.name}; the views show the "
            "observations on blank images")
    return seq, tracker, note
