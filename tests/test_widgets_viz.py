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
    got = [p.vertices[:-1] for p in ov.artists["ellipses"].get_paths()]
    want = ellipse_polygons(uv[visible], cov[visible], n_vertices=24)
    np.testing.assert_allclose(np.array(got), want)
    assert len(ov.artists["ellipses_occluded"].get_paths()) == (~visible).sum()
    uv[3] = np.nan
    assert ov.set_model(uv)
    links = marker_links(MODEL)
    assert len(ov.artists["skeleton"].get_segments()) == (~(links == 3).any(1)).sum()
    assert ov.set_measurements(uv, np.full(MODEL.n_marker, 4))
    assert len(ov.artists["measurements"].get_offsets()) == MODEL.n_marker - 1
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
    np.testing.assert_allclose(np.array(sk.bones._segments3d), bones)
    sk.update(np.full(MODEL.n_q, np.nan))
    assert len(sk.bones._segments3d) == 0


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
