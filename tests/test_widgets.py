"""The notebook workbench without a browser (issue 12): the headless API is what a click does.

The oracle throughout is the plain :class:`Tracker` API given the same inputs: the widgets add
UI, not numerics, so the tracks must be equal bit for bit. Clicks are the true projections of
the bundled sample (``truth.nc``) plus 1 px Gaussian noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backend_bases import MouseButton, MouseEvent

from batbench.features import refine_click
from batbench.io import open_sequence, open_track
from batbench.tracker import Tracker, TrackerConfig
from batbench.tracker.images import ImageConfig
from batbench.widgets import Workbench, display_to_image, image_to_display
from batbench.widgets.session import read_session
from batbench.widgets.workbench import marker_state

SAMPLE = "data_samples/sample_flight"
# 20 markers: the body and nine per side. They leave some digit joints and the hips' rotation
# to the prior, so the fit is told to allow that (the status line lists them).
SIDE = ("shoulder", "elbow", "wrist", "thumb", "d3_tip", "d4_tip", "d5_tip", "knee", "ankle")
MARKERS = ("body_front", "body_rear", *(f"{s}_{p}" for s in ("left", "right") for p in SIDE))
CONFIG = TrackerConfig(allow_unobserved=True)
CLICK_CAMERAS = (0, 1)
EXACT = ("q", "state_mean", "chol_cov", "joint_angle", "joint_angle_std", "observed_uv",
         "observed_source", "predicted_uv", "predicted_uv_cov", "visible")


@pytest.fixture(scope="module")
def seq():
    return open_sequence(SAMPLE)


def noisy_clicks(seq, frame=0, seed=0):
    """True projections + N(0, 1 px) in two cameras for the 20 markers, ``(C, M, 2)`` NaN."""
    rng = np.random.default_rng(seed)
    names = list(seq.truth.marker.values)
    true = seq.truth.uv.sel(frame=frame).transpose("camera", "marker", "uv_axis").values
    uv = np.full(true.shape, np.nan)
    for m in MARKERS:
        k = names.index(m)
        for c in CLICK_CAMERAS:
            uv[c, k] = true[c, k] + rng.normal(0.0, 1.0, 2)
    return uv


def click_all(wb, uv):
    names = list(wb.model.marker_names)
    for m in MARKERS:
        wb.select_marker(m)
        for c in CLICK_CAMERAS:
            assert wb.click(c, uv[c, names.index(m)]) is not None, wb.status


def assert_same_track(a, b):
    for name in EXACT:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


def true_uv(seq, frame, camera, marker):
    return seq.truth.uv.sel(frame=frame, camera=camera, marker=marker).values


def test_clicks_fit_track_correct_equal_the_tracker_api(seq, tmp_path):
    uv = noisy_clicks(seq)
    # snap=False: the clicks are used as clicked (the image-mode test below snaps them)
    wb = Workbench(seq, tracker=Tracker(seq, config=CONFIG), autosave=tmp_path / "s.json",
                   clicks=False, snap=False)
    click_all(wb, uv)
    np.testing.assert_array_equal(wb.ds.click_uv.values, uv)      # in the Dataset as clicked
    fit = wb.fit()
    assert fit is not None, wb.status
    assert "not determined" in wb.status and "left_hip_rotation" in wb.status
    assert wb.track(30) == 30
    fix_30 = true_uv(seq, 30, "cam1", "left_d3_tip") + [1.0, -0.5]
    wb.select_marker("left_d3_tip")
    used = wb.click("cam1", fix_30)
    np.testing.assert_array_equal(used, fix_30)                   # marker mode: no snapping

    plain = Tracker(seq, config=CONFIG)
    plain.initialize(frame=0, clicks=uv)
    plain.run(stop=31, progress=False)
    plain.correct("cam1", "left_d3_tip", fix_30)
    assert_same_track(wb.ds, plain.ds)
    assert list(wb.ds.correction_marker.values) == ["left_d3_tip"]
    assert "corrected left_d3_tip in cam1 at frame 30" in wb.status

    # a correction of an earlier frame re-runs it and re-tracks as far as before
    wb.goto(12)
    fix_12 = true_uv(seq, 12, "cam0", "left_wrist") + [0.7, 0.4]
    wb.correct("cam0", "left_wrist", fix_12)
    assert wb.tracker.frame == 30
    plain.correct("cam0", "left_wrist", fix_12, frame=12)
    plain.run(stop=31, progress=False)
    assert_same_track(wb.ds, plain.ds)

    # undo takes the last correction back: the track without it
    wb.undo()
    without = Tracker(seq, config=CONFIG)
    without.initialize(frame=0, clicks=uv)
    without.run(stop=31, progress=False)
    without.correct("cam1", "left_d3_tip", fix_30)
    assert_same_track(wb.ds, without.ds)

    out = wb.save(tmp_path / "track.nc")
    back = open_track(out)
    assert list(back.correction_marker.values) == ["left_d3_tip"]
    np.testing.assert_array_equal(back.click_uv.values, uv)
    assert_same_track(back, without.ds)


def test_image_mode_snaps_clicks_to_corners_and_equals_the_api(seq, tmp_path):
    uv = noisy_clicks(seq, seed=3)
    wb = Workbench(seq, tracker=Tracker(seq, config=CONFIG, mode="images"), autosave=False,
                   clicks=False)
    click_all(wb, uv)
    names = list(wb.model.marker_names)
    snapped = np.full_like(uv, np.nan)
    corners = ImageConfig()                # the snapping the tracker's corrections use
    for c in CLICK_CAMERAS:
        image = seq.frames(c, 0)
        for m in MARKERS:
            k = names.index(m)
            hit = refine_click(image, uv[c, k], corners.snap_radius, config=corners.corners)
            snapped[c, k] = hit.uv if hit.found else uv[c, k]
    np.testing.assert_array_equal(wb.ds.click_uv.values, snapped)
    true = seq.truth.uv.sel(frame=0).transpose("camera", "marker", "uv_axis").values
    clicked = np.isfinite(uv[..., 0])
    # snapping moved the 1 px-noisy clicks onto the rendered markers
    assert np.median(np.linalg.norm(snapped - true, axis=-1)[clicked]) < \
        np.median(np.linalg.norm(uv - true, axis=-1)[clicked])
    wb.fit()
    wb.track(30)
    fix = true_uv(seq, 30, "cam2", "right_d4_tip") + [1.5, 1.0]
    wb.correct("cam2", "right_d4_tip", fix)
    plain = Tracker(seq, config=CONFIG, mode="images")
    plain.initialize(frame=0, clicks=snapped)
    plain.run(stop=31, progress=False)
    plain.correct("cam2", "right_d4_tip", fix)
    assert_same_track(wb.ds, plain.ds)
    assert bool(wb.ds.correction_snapped.values[0]) == bool(plain.ds.correction_snapped.values[0])


def test_bad_input_goes_to_the_status_line(seq, tmp_path):
    wb = Workbench(seq, mode="markers", autosave=False, clicks=False)
    assert wb.click("cam0", (1030.0, 10.0)) is None
    assert "outside camera 'cam0'" in wb.status and "1024x1024" in wb.status
    assert wb.clicks == {}
    assert wb.correct("cam0", "left_wrist", (100.0, 100.0)) is None
    assert "correction needs a fitted model" in wb.status
    assert wb.fit() is None and "no clicks yet" in wb.status
    assert wb.track(5) is None and "press Fit first" in wb.status
    assert wb.save(tmp_path / "x.nc") is None and "press Fit first" in wb.status
    assert wb.select_marker("wingtip") is None and "no marker 'wingtip'" in wb.status
    assert wb.goto(10_000) is None and "frame 10000 is not in this sequence" in wb.status
    assert wb.click("cam9", (1.0, 1.0)) is None and "no camera 'cam9'" in wb.status
    # Fit with too few clicks names the markers to click
    wb.select_marker("body_front")
    for m in ("body_front", "body_rear", "left_shoulder", "right_shoulder"):
        wb.select_marker(m)
        for c in (0, 1):
            wb.click(c, true_uv(seq, 0, seq.rig.names[c], m))
    assert wb.fit() is None
    assert "Fit failed" in wb.status and "click left_elbow" in wb.status
    assert not wb.fitted
    # clicks belong to one frame
    wb.goto(5)
    assert wb.click(0, (500.0, 500.0)) is None and "clicks are in frame 0" in wb.status
    assert isinstance(wb.last_error, Exception)
    wb.raise_errors = True
    with pytest.raises(ValueError, match="outside camera"):
        wb.click(0, (-3.0, 2.0))


def test_a_sequence_without_frames_opens_in_marker_mode(seq, tmp_path):
    import shutil

    folder = tmp_path / "no_frames"
    folder.mkdir()
    for name in ("sequence.toml", "calibration.toml", "observations.nc"):
        shutil.copy(seq.path / name, folder / name)
    wb = Workbench(folder, autosave=tmp_path / "nf.json")
    assert "no frames" in wb.status and "marker mode" in wb.status
    overlay = wb.overlays[0]
    assert (overlay.artists["image"].get_array() == 96).all()           # a blank image
    obs = seq.observations.uv.sel(frame=0, camera="cam0").values
    assert len(overlay.layers["measurements"].data) == np.isfinite(obs[:, 0]).sum()
    assert wb.fit() is not None, wb.status                            # the file's clicks
    assert wb.track(5) == 5
    plain = Tracker.from_observations(seq.observations, seq.rig)
    plain.initialize()
    plain.run(stop=6, progress=False)
    assert_same_track(wb.ds, plain.ds)


def test_canvas_click_converts_display_to_image_pixels(seq):
    wb = Workbench(seq, mode="markers", autosave=False, clicks=False, snap=False)
    ax, fig = wb.camera_axes[1], wb.camera_figures[1]
    fig.canvas.draw()
    # the image's corner pixels sit at the axes' corners (pixel centres at integers)
    x0, y0, x1, y1 = ax.bbox.extents
    np.testing.assert_allclose(image_to_display(ax, (-0.5, -0.5)), (x0, y1), atol=1e-9)
    np.testing.assert_allclose(image_to_display(ax, (1023.5, 1023.5)), (x1, y0), atol=1e-9)
    uv = np.array([412.25, 733.5])
    np.testing.assert_allclose(display_to_image(ax, image_to_display(ax, uv)), uv, atol=1e-9)

    def press(uv):
        x, y = image_to_display(ax, uv)
        event = MouseEvent("button_press_event", fig.canvas, x, y, MouseButton.LEFT)
        fig.canvas.callbacks.process("button_press_event", event)

    wb.select_marker("body_front")
    press(uv)
    np.testing.assert_allclose(wb.clicks[("cam1", "body_front")], uv, atol=1e-9)
    # a browser sends whole display pixels: the click lands within half a display pixel
    x, y = np.floor(image_to_display(ax, (600.3, 250.8)))
    wb.select_marker("left_wrist")
    event = MouseEvent("button_press_event", fig.canvas, x + 0.5, y + 0.5, MouseButton.LEFT)
    fig.canvas.callbacks.process("button_press_event", event)
    image_px_per_display_px = 1024 / ax.bbox.width
    np.testing.assert_allclose(wb.clicks[("cam1", "left_wrist")], (600.3, 250.8),
                               atol=image_px_per_display_px)
    # while zooming, a press is the toolbar's, not a click; zoomed, pixels still map right
    fig.canvas.toolbar.zoom()
    wb.select_marker("body_rear")
    press((100.0, 100.0))
    assert ("cam1", "body_rear") not in wb.clicks
    fig.canvas.toolbar.zoom()
    ax.set_xlim(300, 500)
    ax.set_ylim(800, 600)
    press((350.0, 650.0))
    np.testing.assert_allclose(wb.clicks[("cam1", "body_rear")], (350.0, 650.0), atol=1e-9)


def test_picker_states_follow_the_frame(seq):
    assert marker_state(2, 0, 0, False) == "clicked in 2"
    assert marker_state(0, 3, 3, True) == "measured in 3"
    assert marker_state(0, 0, 2, True) == "predicted only"
    assert marker_state(0, 0, 0, True) == "occluded"
    wb = Workbench(seq, mode="markers", autosave=False)               # the file's clicks
    wb.fit()
    wb.track(20)
    wb.goto(20)
    labels = dict((v, k) for k, v in wb.picker.options)
    measured = np.isfinite(wb.ds.observed_uv.sel(frame=20).values[..., 0]).sum(0)
    for m, name in enumerate(wb.model.marker_names):
        if measured[m]:
            assert labels[name].endswith(f"measured in {measured[m]}"), labels[name]
        else:
            assert labels[name].split()[-1] in ("only", "occluded")


def test_only_changed_views_are_redrawn(seq):
    wb = Workbench(seq, mode="markers", autosave=False, clicks=False, snap=False)
    drawn = []
    for fig in [*wb.camera_figures, wb.figure_3d, wb.traces_figure]:
        fig.canvas.draw_idle = lambda fig=fig: drawn.append(fig)
    wb.goto(0)                                        # nothing changed
    wb.select_marker("body_rear")                     # no clicks: nothing to show for it
    assert drawn == []
    uv = true_uv(seq, 0, "cam0", "body_front")
    wb.select_marker("body_front")
    wb.click(0, uv)
    # the click in cam0 and its epipolar curves in the other cameras; no 3D, no traces
    assert set(map(id, drawn)) == set(map(id, wb.camera_figures))
    drawn.clear()
    wb.click(0, uv)                                   # the same click again changes nothing
    assert drawn == []
    wb.goto(1)                                        # a new frame: images, 3D and cursor
    assert set(map(id, drawn)) == set(map(id, [*wb.camera_figures, wb.traces_figure]))


def test_traces_follow_the_track_and_a_trace_click_jumps(seq):
    wb = Workbench(seq, mode="markers", autosave=False)
    wb.fit()
    wb.track(40)
    traces = wb.traces
    k = wb.angles.index("left_elbow_flexion")
    t, y = traces.lines[k].get_data()
    np.testing.assert_array_equal(y, wb.ds.joint_angle.sel(angle="left_elbow_flexion").values)
    band = traces.bands[k].get_paths()[0].vertices
    std = wb.ds.joint_angle_std.sel(angle="left_elbow_flexion").values
    assert np.isclose(band[:, 1].max(), np.nanmax(y + 2 * std))
    ax = traces.axes[k]
    ax.figure.canvas.draw()
    x, yy = ax.transData.transform((t[17], y[17]))
    event = MouseEvent("button_press_event", wb.traces_figure.canvas, x, yy, MouseButton.LEFT)
    wb.traces_figure.canvas.callbacks.process("button_press_event", event)
    assert wb.frame == 17
    # the cursor is drawn over the panels' pixels at frame 17's time
    x_cursor = wb.traces_cursor.get_segments()[k][0, 0]
    assert x_cursor == pytest.approx(ax.transData.transform((t[17], 0.0))[0])
    # the shown figure is the panels' rendering, pixel for pixel
    wb.traces_cursor.set_visible(False)
    wb.traces_figure.canvas.draw()
    np.testing.assert_array_equal(np.asarray(wb.traces_figure.canvas.buffer_rgba()),
                                  np.asarray(ax.figure.canvas.buffer_rgba()))
    wb.smooth()
    sm = traces.smoothed[k].get_data()[1]
    np.testing.assert_array_equal(sm, wb.tracker.smoothed.joint_angle.sel(
        angle="left_elbow_flexion").values)
    # new frames redraw only the data artists onto the panels kept from the last whole
    # rendering (while the limits hold): the same pixels as a whole redraw
    backdrop, reused = wb._traces_backdrop, 0
    for _ in range(4):
        kept = backdrop._background_key
        wb.track(1)
        wb.traces_figure.canvas.draw()
        reused += backdrop._background_key == kept
        shown = np.asarray(wb.traces_figure.canvas.buffer_rgba()).copy()
        ax.figure.canvas.draw()
        np.testing.assert_array_equal(shown, np.asarray(ax.figure.canvas.buffer_rgba()))
    assert reused >= 2


def test_stepping_on_sets_each_new_frame_in_the_traces_like_a_whole_update(seq):
    """``next()`` onto the frame to track adds that frame to the traces (AngleTraces.set_frame,
    not a re-read of the whole track): the lines and bands are those a whole update with the
    track draws, and the limits hold the data."""
    from matplotlib.figure import Figure

    from batbench.viz import AngleTraces

    wb = Workbench(seq, mode="markers", autosave=False)
    wb.fit()
    wb.track(3)
    n_update = []
    real_update = wb.traces.update
    wb.traces.update = lambda *a, **k: (n_update.append(1), real_update(*a, **k))
    for _ in range(12):
        wb.next()
    assert wb.tracker.frame == 15 and n_update == []          # no whole update on the way
    oracle = AngleTraces(Figure().subplots(len(wb.angles), 1, squeeze=False)[:, 0], wb.angles)
    ds = wb.ds
    oracle.update(1e3 * ds.time.values, ds.joint_angle.sel(angle=list(wb.angles)).values,
                  ds.joint_angle_std.sel(angle=list(wb.angles)).values)
    for k in range(len(wb.angles)):
        np.testing.assert_array_equal(wb.traces.lines[k].get_xydata(),
                                      oracle.lines[k].get_xydata())
        band = wb.traces.bands[k].get_paths()[0].vertices
        np.testing.assert_array_equal(band, oracle.bands[k].get_paths()[0].vertices)
        y0, y1 = wb.traces.axes[k].get_ylim()
        assert y0 <= band[:, 1].min() and band[:, 1].max() <= y1
    # the shown traces are drawn from them: the same pixels as a whole redraw of the panels
    wb.traces_cursor.set_visible(False)
    wb.traces_figure.canvas.draw()
    shown = np.asarray(wb.traces_figure.canvas.buffer_rgba()).copy()
    src = wb.traces.axes[0].figure
    src.canvas.draw()
    np.testing.assert_array_equal(shown, np.asarray(src.canvas.buffer_rgba()))
    # a tracker stepped behind the workbench's back: the next step reads the whole track
    wb.tracker.step()
    wb.goto(17)
    assert n_update == [1]
    np.testing.assert_array_equal(
        wb.traces.lines[0].get_ydata(),
        wb.ds.joint_angle.sel(angle=wb.angles[0]).values)


def test_next_tracks_the_next_frame_like_step(seq):
    wb = Workbench(seq, mode="markers", autosave=False)
    wb.fit()
    wb.next()
    wb.buttons["next"].click()                       # the button calls the same method
    assert wb.frame == 2 and wb.tracker.frame == 2
    plain = Tracker(seq)
    plain.initialize()
    plain.step()
    plain.step()
    assert_same_track(wb.ds, plain.ds)


def test_arrow_keys_on_a_view_step_frames(seq):
    from matplotlib.backend_bases import KeyEvent

    wb = Workbench(seq, mode="markers", autosave=False)
    wb.fit()
    canvas = wb.camera_figures[2].canvas
    for key, frame in (("right", 1), ("right", 2), ("left", 1), ("n", 2), ("p", 1)):
        canvas.callbacks.process("key_press_event", KeyEvent("key_press_event", canvas, key))
        assert wb.frame == frame
    assert wb.tracker.frame == 2                      # stepping on tracked the new frames


def test_every_click_is_autosaved_and_restored(seq, tmp_path):
    path = tmp_path / "flight.workbench.json"
    uv = noisy_clicks(seq, seed=5)
    wb = Workbench(seq, tracker=Tracker(seq, config=CONFIG), autosave=path, clicks=False)
    names = list(wb.model.marker_names)
    for n, m in enumerate(MARKERS[:4]):
        wb.select_marker(m)
        wb.click(0, uv[0, names.index(m)])
        saved = read_session(path)
        assert len(saved.clicks) == n + 1
        assert saved.clicks[-1].marker == m or m in [k.marker for k in saved.clicks]
    again = Workbench(seq, tracker=Tracker(seq, config=CONFIG), autosave=path, clicks=False)
    assert again.clicks == wb.clicks
    assert "restored 4 click(s)" in again.status
    assert list(tmp_path.glob("*.tmp")) == []                     # atomic writes left no temp


def test_a_restored_session_retracks_to_the_same_track(seq, tmp_path):
    path = tmp_path / "s.json"
    uv = noisy_clicks(seq, seed=6)
    wb = Workbench(seq, tracker=Tracker(seq, config=CONFIG), autosave=path, clicks=False,
                   snap=False)
    click_all(wb, uv)
    wb.fit()
    wb.track(25)
    wb.correct("cam0", "right_wrist", true_uv(seq, 25, "cam0", "right_wrist") + [1.0, 1.0])
    wb.goto(10)
    wb.correct("cam1", "left_elbow", true_uv(seq, 10, "cam1", "left_elbow") + [-1.0, 0.5])
    assert wb.tracker.frame == 25
    again = Workbench(seq, tracker=Tracker(seq, config=CONFIG), autosave=path, clicks=False)
    assert "press Re-track" in again.status and "2 correction(s)" in again.status
    assert not again.fitted
    again.retrack()
    assert again.tracker.frame == 25 and again.frame == 10
    assert_same_track(again.ds, wb.ds)
    assert again.tracker.corrections == wb.tracker.corrections


def test_epipolar_curves_pass_through_the_marker_in_the_other_cameras(seq):
    wb = Workbench(seq, mode="markers", autosave=False, clicks=False, snap=False)
    wb.select_marker("left_wrist")
    wb.click(0, true_uv(seq, 0, "cam0", "left_wrist"))
    for c in (1, 2, 3):
        curves = wb.overlays[c].layers["epipolar"].data
        assert len(curves) == 1                   # the one click, in camera 0
        target = true_uv(seq, 0, seq.rig.names[c], "left_wrist")
        # a polyline sampled every few px: its nearest vertex is within half a step of it
        pts = curves[0]
        step = np.median(np.linalg.norm(np.diff(pts, axis=0), axis=1))
        assert np.min(np.linalg.norm(pts - target, axis=1)) < 0.5 * step + 0.01
    assert len(wb.overlays[0].layers["epipolar"].data) == 0
    wb.select_marker("body_front")                # curves are the selected marker's
    assert all(len(ov.layers["epipolar"].data) == 0 for ov in wb.overlays)


def test_stop_cancels_tracking_between_frames(seq):
    import asyncio

    wb = Workbench(seq, mode="markers", autosave=False)
    wb.fit()
    seen = []
    step = wb.tracker.step

    def counting_step():
        result = step()
        seen.append(wb.tracker.frame)
        if len(seen) == 7:
            wb.stop()                             # what the Stop button does
        return result

    wb.tracker.step = counting_step

    async def main():
        await wb.track_async(to=200)

    asyncio.run(main())
    assert wb.tracker.frame == 7 and wb.frame == 7
    assert "stopped" in wb.status
    plain = Tracker(seq)
    plain.initialize()
    plain.run(stop=8, progress=False)
    assert_same_track(wb.ds, plain.ds)


def test_the_canvas_sends_the_pixels_it_drew(seq):
    from io import BytesIO

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    wb = Workbench(seq, mode="markers", autosave=False)
    canvas = wb.camera_figures[0].canvas
    canvas.draw()                                     # a full picture, sent

    def sent():
        canvas._png_is_old = True
        return np.asarray(Image.open(BytesIO(canvas.get_diff_image())).convert("RGBA"))

    before = np.asarray(canvas.buffer_rgba()).copy()
    wb.fit()                                          # the model appears: a diff is sent
    FigureCanvasAgg.draw(canvas)
    after = np.asarray(canvas.buffer_rgba()).copy()
    diff = sent()
    assert canvas._current_image_mode == "diff" and (after != before).any()
    # the front end paints the non-transparent pixels of a diff over what it shows
    shown = np.where(diff[..., 3:] > 0, diff, before)
    np.testing.assert_array_equal(shown, after)
    canvas._force_full = True
    np.testing.assert_array_equal(sent(), after)
