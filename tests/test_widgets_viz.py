"""The viz layer's updatable artists (issue 12): a new frame changes their data, not the figure.

Each check compares what an artist holds after an update with the same quantity computed
directly (ellipse polygons, forward kinematics, the band's ±2σ edges).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from batbench.errors import InputError  # noqa: E402
from batbench.model import load  # noqa: E402
from batbench.viz import (  # noqa: E402
    AngleTraces,
    CameraOverlay,
    Skeleton3D,
    ellipse_polygons,
    marker_links,
)

MODEL = load("bat52")


def test_marker_links_join_every_marker_into_one_skeleton():
    links = marker_links(MODEL)
    n = MODEL.n_marker
    # a tree over the markers: n - 1 links, every marker reachable from body_front
    assert len(links) == n - 1
    reach, frontier = {0}, [0]
    while frontier:
        a = frontier.pop()
        for b in links[(links == a).any(1)].ravel():
            if b not in reach:
                reach.add(int(b))
                frontier.append(int(b))
    assert reach == set(range(n))
    names = MODEL.marker_names
    pairs = {frozenset((names[a], names[b])) for a, b in links}
    assert frozenset(("left_elbow", "left_wrist")) in pairs
    assert frozenset(("left_knee", "left_ankle")) in pairs


def test_camera_overlay_updates_in_place():
    ax = Figure().add_subplot()
    ov = CameraOverlay(ax, (640, 480), marker_links(MODEL))
    n_artists = len(ax.get_children())
    rng = np.random.default_rng(0)
    uv = rng.uniform(50, 400, (MODEL.n_marker, 2))
    cov = np.tile(np.diag([4.0, 1.0]), (MODEL.n_marker, 1, 1))
    visible = np.arange(MODEL.n_marker) % 3 > 0
    assert ov.set_prediction(uv, cov, visible)
    assert not ov.set_prediction(uv, cov, visible)            # same data: nothing to redraw
    want = ellipse_polygons(uv[visible], cov[visible], n_vertices=24)
    np.testing.assert_allclose(ov.layers["ellipses"].data, want)
    assert len(ov.layers["ellipses_occluded"].data) == (~visible).sum()
    uv[3] = np.nan
    assert ov.set_model(uv)
    links = marker_links(MODEL)
    assert len(ov.layers["skeleton"].data) == (~(links == 3).any(1)).sum()
    assert ov.set_measurements(uv, np.full(MODEL.n_marker, 4))
    assert len(ov.layers["measurements"].data) == MODEL.n_marker - 1
    image = np.zeros((480, 640), np.uint8)
    assert ov.set_image(image) and not ov.set_image(image)
    assert ov.set_image(None) and (ov.artists["image"].get_array() == 96).all()
    assert len(ax.get_children()) == n_artists                # no artist added or rebuilt


def test_skeleton3d_draws_the_forward_kinematics():
    ax = Figure().add_subplot(projection="3d")
    sk = Skeleton3D(ax, MODEL)
    q = MODEL.neutral((0.1, 0.2, 0.3))
    q[MODEL.dof_index("left_elbow_flexion")] = 0.6
    sk.update(q, scale=1.1)
    _, origins, tips = MODEL.forward_kinematics(q, scale=1.1)
    bones = np.stack([origins, tips], axis=-2).reshape(-1, 2, 3) * 1e3
    np.testing.assert_allclose(sk.bones.data, bones)
    np.testing.assert_allclose(sk.markers.data, MODEL.marker_positions(q, scale=1.1) * 1e3)
    sk.update(np.full(MODEL.n_q, np.nan))
    assert len(sk.bones.data) == 0 and not sk.bones.visible


def test_angle_traces_band_and_cursor():
    fig = Figure()
    axes = fig.subplots(2, 1)[:]
    tr = AngleTraces(axes, ["left_elbow_flexion", "right_knee_flexion"])
    t = np.arange(10.0)
    mean = np.stack([np.sin(t), np.cos(t)], -1)
    std = np.full_like(mean, 0.5)
    mean[7:] = np.nan                                       # not tracked yet
    tr.update(t, mean, std)
    band = tr.bands[0].get_paths()[0].vertices
    assert np.isclose(band[:, 1].max(), np.nanmax(mean[:, 0] + 1.0))
    assert np.isclose(band[:, 1].min(), np.nanmin(mean[:, 0] - 1.0))
    assert band[:, 0].max() == 6.0
    tr.set_cursor(4.0)
    assert list(tr.cursors[1].get_xdata()) == [4.0, 4.0]


def test_angle_traces_set_frame_equals_update_and_min_span_widens_the_limits():
    t = np.arange(30.0)
    mean = np.stack([5 * np.sin(t / 4), np.cos(t)], -1)
    std = np.full_like(mean, 0.5)
    part = mean.copy()
    part[20:] = np.nan
    one = AngleTraces(Figure().subplots(2, 1)[:], ["left_elbow_flexion", "right_knee_flexion"],
                      min_span=[40.0, np.nan])
    with pytest.raises(InputError, match="update"):
        one.set_frame(0, mean[0], std[0])
    one.update(t, part, std)
    for i in range(20, 30):                               # frames added one at a time
        one.set_frame(i, mean[i], std[i])
    whole = AngleTraces(Figure().subplots(2, 1)[:], ["left_elbow_flexion", "right_knee_flexion"],
                        min_span=[40.0, np.nan])
    whole.update(t, mean, std)
    for k in range(2):
        np.testing.assert_array_equal(one.lines[k].get_xydata(), whole.lines[k].get_xydata())
        np.testing.assert_array_equal(one.bands[k].get_paths()[0].vertices,
                                      whole.bands[k].get_paths()[0].vertices)
    # 40 degrees and a quarter on each side, centred on the data; NaN: the data's own range
    lo, hi = mean[:, 0] - 1.0, mean[:, 0] + 1.0
    y0, y1 = whole.axes[0].get_ylim()
    assert y1 - y0 == pytest.approx(1.5 * 40.0)
    assert 0.5 * (y0 + y1) == pytest.approx(0.5 * (lo.min() + hi.max()))
    y0, y1 = whole.axes[1].get_ylim()
    span = (mean[:, 1] + 1).max() - (mean[:, 1] - 1).min()
    assert y1 - y0 == pytest.approx(1.5 * span)


def _screen_image_canvas(image, size_px, xlim=None, ylim=None):
    """A figure whose only axes fill ``size_px = (w, h)`` display pixels, showing ``image``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from batbench.viz import ScreenImage

    fig = Figure(figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.add_artist(ScreenImage(image))
    h, w = image.shape[:2]
    ax.set_xlim(*(xlim or (-0.5, w - 0.5)))
    ax.set_ylim(*(ylim or (h - 0.5, -0.5)))
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)


def test_screen_image_shows_area_means_and_zoomed_pixels():
    image = np.random.default_rng(1).integers(0, 256, (384, 512), dtype=np.uint8)
    # four image pixels per screen pixel: each screen pixel is the mean of a 4 x 4 block
    # (two 2 x 2 area reductions, each rounding to uint8: within one gray level)
    shown = _screen_image_canvas(image, (128, 96))
    block = image.reshape(96, 4, 128, 4).mean(axis=(1, 3))
    assert np.abs(shown[..., 0] - block).max() <= 1.0
    assert (shown[..., 0] == shown[..., 2]).all()                         # gray
    # zoomed in eight times on columns 100-115, rows 50-61: every image pixel an 8 x 8 square
    shown = _screen_image_canvas(image, (128, 96), (99.5, 115.5), (61.5, 49.5))
    want = np.kron(image[50:62, 100:116], np.ones((8, 8), int))
    np.testing.assert_array_equal(shown[..., 0], want)
    # panned past the image's left edge: the axes' white background shows there
    shown = _screen_image_canvas(image, (128, 96), (-8.5, 7.5), (11.5, -0.5))
    assert (shown[:, :64] == 255).all()
    np.testing.assert_array_equal(shown[:, 64:, 0], np.kron(image[:12, :8], np.ones((8, 8))))


def test_dash_segments_cover_the_dash_fraction_of_each_polyline():
    from batbench.viz.raster import dash_segments

    rng = np.random.default_rng(3)
    polylines = [rng.uniform(0, 200, (n, 2)) for n in (2, 5, 17)]
    on, off = 4.0, 3.0
    pieces = dash_segments(polylines, on, off, closed=True)
    total = sum(np.hypot(*np.diff(np.concatenate([p, p[:1]]), axis=0).T).sum()
                for p in polylines)
    drawn = np.hypot(*(pieces[:, 1] - pieces[:, 0]).T).sum()
    # each polyline starts a dash: at most one partial period off the exact fraction
    assert abs(drawn - total * on / (on + off)) <= len(polylines) * on
    # every piece lies along an edge of the polylines (collinear with one)
    edges = np.concatenate([np.stack([p, np.roll(p, -1, 0)], 1) for p in polylines])
    d = edges[:, 1] - edges[:, 0]
    tol = 1e-6 * np.hypot(*d.T) ** 2 + 1e-9

    def on_line(x):                      # x on the line of each edge (cross product ~ 0)
        rel = x - edges[:, 0]
        return np.abs(d[:, 0] * rel[:, 1] - d[:, 1] * rel[:, 0]) < tol

    for a, b in pieces[::7]:
        on_edge = on_line(a) & on_line(b)
        assert on_edge.any()


def test_overlay_layers_are_painted_where_their_image_pixels_are_shown():
    """A measurement, a click and an ellipse land on the screen pixels under their image
    coordinates, at the axes' transform, also when zoomed in (the layers follow the view)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_rgb

    from batbench import schema
    from batbench.viz._common import SOURCE_STYLE

    fig = Figure(figsize=(3.2, 2.4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ov = CameraOverlay(ax, (640, 480), np.empty((0, 2), int), title=False)
    uv = np.full((3, 2), np.nan)
    uv[0] = (100.0, 200.0)                                   # a corner measurement
    source = np.array([int(schema.Source.CORNER)] * 3)
    assert ov.set_measurements(uv, source)
    assert ov.set_prediction(np.array([[400.0, 120.0], [np.nan, np.nan], [np.nan, np.nan]]),
                             np.tile(np.eye(2) * 400.0, (3, 1, 1)), np.array([1, 0, 0], bool))
    corner = np.array(to_rgb(SOURCE_STYLE[schema.Source.CORNER][0])) * 255
    yellow = np.array(to_rgb("#F0E442")) * 255

    def shown_at(u, v):
        fig.canvas.draw()
        px = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float)
        x, y = ax.transData.transform((u, v))
        return px, int(x), int(px.shape[0] - y)              # buffer rows run top down

    for lims in [((-0.5, 639.5), (479.5, -0.5)), ((50.0, 210.0), (260.0, 140.0))]:
        ax.set_xlim(*lims[0])
        ax.set_ylim(*lims[1])
        px, col, row = shown_at(100.0, 200.0)
        assert np.abs(px[row, col] - corner).max() < 40           # the disc's face
        if lims[0][0] < 0:                                        # the 2σ = 40 px circle
            _, col, row = shown_at(440.0, 120.0)
            ring = px[row - 1:row + 2, col - 1:col + 2].reshape(-1, 3)
            assert (np.abs(ring - yellow).max(axis=1) < 60).any()
            _, col, row = shown_at(400.0, 120.0)                  # its empty centre
            assert np.abs(px[row, col] - 96).max() < 1            # the blank gray image
    # hiding: an empty layer is not painted
    assert ov.set_measurements(np.full((3, 2), np.nan), source)
    px, col, row = shown_at(100.0, 200.0)
    assert not ov.layers["measurements"].visible
    assert np.abs(px[row, col] - 96).max() < 1


def test_filled_polygons_composite_over_what_is_below():
    from batbench.viz.raster import Layer

    canvas = np.zeros((40, 40, 4), np.uint8)
    square = np.array([[[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]])
    red = Layer("polygons", color="#FF0000", alpha=0.5)
    red.set_data(square)
    red.paint(canvas, lambda xy: xy, 1.0)
    assert tuple(canvas[20, 20]) == (255, 0, 0, 128) and tuple(canvas[2, 2]) == (0, 0, 0, 0)
    blue = Layer("polygons", color="#0000FF", alpha=0.5)
    blue.set_data(square + [10.0, 0.0])
    blue.paint(canvas, lambda xy: xy, 1.0)
    # "over": alpha 0.5 + 0.5 (1 - 0.5) = 0.75; colour (0.5 blue + 0.25 red) / 0.75
    np.testing.assert_allclose(canvas[20, 25], [85, 0, 170, 191], atol=1)
    assert tuple(canvas[20, 35]) == (0, 0, 255, 128)


def test_skeleton3d_paints_its_bones_at_mplot3d_projection():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from mpl_toolkits.mplot3d import proj3d

    fig = Figure(figsize=(3.0, 3.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1), projection="3d")
    sk = Skeleton3D(ax, MODEL, membranes=False)
    q = MODEL.neutral((0.0, 0.0, 0.0))
    sk.update(q)
    for elev, azim in [(30.0, -150.0), (80.0, 10.0)]:          # the view turned: follows it
        ax.view_init(elev=elev, azim=azim)
        fig.canvas.draw()
        px = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
        mid = sk.bones.data.mean(axis=1)                       # (n_bone, 3) mm
        x, y, _ = proj3d.proj_transform(mid[:, 0], mid[:, 1], mid[:, 2], ax.M)
        disp = ax.transData.transform(np.column_stack([x, y]))
        dark = 0
        for dx, dy in disp:
            col, row = int(dx), int(px.shape[0] - dy)
            dark += px[row - 1:row + 2, col - 1:col + 2].min() < 120   # "0.15" gray bone
        assert dark >= 0.9 * len(disp)
