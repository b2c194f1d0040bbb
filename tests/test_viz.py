"""The viz layer: each plot draws what the data say, handles untracked frames, saves a picture.

Everything runs on small synthetic Datasets built here from the model (no tracker): a truth
Dataset of a flapping bat seen by two cameras, and a "track" made from it with known errors,
standard deviations and prediction covariances, so every drawn quantity has an exact oracle.
"""

from __future__ import annotations

import subprocess
import sys

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.collections import PathCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.image import imread  # noqa: E402
from scipy import special, stats  # noqa: E402

from batbench import schema  # noqa: E402
from batbench.cameras import Camera, CameraRig  # noqa: E402
from batbench.errors import InputError  # noqa: E402
from batbench.model import load  # noqa: E402
from batbench.viz import (  # noqa: E402
    ellipse_polygons,
    plot_accuracy,
    plot_frame_overlay,
    plot_joint_angles,
    plot_nis,
    plot_skeleton_3d,
    plot_skeleton_view,
    render_skeleton_pyvista,
)

MODEL = load("bat52")
FPS = 500.0
N_FRAME = 40
UNTRACKED = slice(32, None)            # the last frames are not tracked yet (NaN)
DIVERGED = [5, 6, 7, 20]               # two runs
SIGMA_DEG = 2.0
SIZE = (640, 480)


def flapping_poses(n_frame: int) -> np.ndarray:
    """Poses ``(n_frame, n_q)``: the neutral posture flying along x and flapping at 10 Hz."""
    t = np.arange(n_frame) / FPS
    q = np.tile(MODEL.neutral(), (n_frame, 1))
    q[:, 0] = 3.0 * t                                   # 3 m/s forward
    phase = 2 * np.pi * 10.0 * t
    for side in MODEL.sides:
        q[:, MODEL.dof_index(f"{side}_shoulder_elevation")] = np.radians(40) * np.cos(phase)
        q[:, MODEL.dof_index(f"{side}_elbow_flexion")] = np.radians(25 + 15 * np.sin(phase))
        q[:, MODEL.dof_index(f"{side}_wrist_flexion")] = np.radians(20 + 20 * np.sin(phase))
        q[:, MODEL.dof_index(f"{side}_d3_mcp_flexion")] = np.radians(10 + 5 * np.sin(phase))
        q[:, MODEL.dof_index(f"{side}_d4_pip_flexion")] = np.radians(8 + 4 * np.sin(phase))
        q[:, MODEL.dof_index(f"{side}_knee_flexion")] = np.radians(15 + 5 * np.cos(phase))
    return q


def rig() -> CameraRig:
    centre = (0.03, 0.0, 0.0)
    return CameraRig([Camera.look_at("cam_a", SIZE, 1000.0, (0.03, -1.0, 0.6), centre),
                      Camera.look_at("cam_b", SIZE, 1000.0, (0.9, 0.6, 0.7), centre)])


def synthetic_data(seed: int = 3):
    """(truth, track): synthetic, with exact known errors and uncertainties."""
    rng = np.random.default_rng(seed)
    q = flapping_poses(N_FRAME)
    xyz = MODEL.marker_positions(q)
    cams = rig()
    uv = cams.project(xyz)                                         # (F, C, M, 2)
    visible = rng.random(uv.shape[:-1]) > 0.25
    common = dict(frames=np.arange(N_FRAME), fps=FPS, cameras=cams.names,
                  markers=MODEL.marker_names, dof_names=MODEL.dof_names,
                  angle_names=MODEL.angle_names)
    truth = schema.truth_dataset(q, np.degrees(MODEL.joint_angles(q)), xyz, uv, visible,
                                 **common)

    angle_true = truth["joint_angle"].values
    angle_std = np.full(angle_true.shape, SIGMA_DEG)
    angle = angle_true + rng.normal(0, SIGMA_DEG, angle_true.shape)
    cov_root = rng.normal(0, 1.5, (*uv.shape, 2)) + 3.0 * np.eye(2)   # px, correlated
    cov = cov_root @ np.swapaxes(cov_root, -1, -2)
    predicted = uv + rng.normal(0, 1.0, uv.shape)
    observed = np.where(visible[..., None], uv + rng.normal(0, 0.5, uv.shape), np.nan)
    source = np.where(visible, rng.integers(1, 5, visible.shape), 0).astype(np.int8)
    n_meas = 2 * visible.sum(axis=(1, 2)).astype(float)
    nis = stats.chi2.rvs(n_meas, random_state=rng)
    nis[10] = 5 * n_meas[10]                                        # one inconsistent frame
    diverged = np.zeros(N_FRAME, np.int8)
    diverged[DIVERGED] = 1

    track = truth.drop_vars(["uv"]).copy()
    dims = schema.VARIABLES
    track["joint_angle"] = (dims["joint_angle"][0], angle)
    track["joint_angle_std"] = (dims["joint_angle_std"][0], angle_std)
    track["predicted_uv"] = (dims["predicted_uv"][0], predicted)
    track = track.assign_coords({schema.UV_AXIS_COL: ["u", "v"]})
    track["predicted_uv_cov"] = (dims["predicted_uv_cov"][0], cov)
    track["observed_uv"] = (dims["observed_uv"][0], observed)
    track["observed_source"] = (dims["observed_source"][0], source)
    track["nis"] = (dims["nis"][0], nis)
    track["n_measurements"] = (dims["n_measurements"][0], n_meas)
    track["diverged"] = (dims["diverged"][0], diverged)
    for name in ("joint_angle", "joint_angle_std", "predicted_uv", "predicted_uv_cov",
                 "observed_uv", "nis", "n_measurements", "q", "marker_xyz"):
        track[name][{schema.FRAME: UNTRACKED}] = np.nan
    track["observed_source"][{schema.FRAME: UNTRACKED}] = 0
    track.attrs["smoothed"] = 0
    return schema.annotate(truth), schema.annotate(track)


@pytest.fixture(scope="module")
def data():
    return synthetic_data()


def image_for(frame_uv) -> np.ndarray:
    """A gray test image (H, W) uint8: a gradient with bright blobs at the given pixels."""
    w, h = SIZE
    vv, uu = np.mgrid[0:h, 0:w]
    img = 40 + 60 * uu / w
    for u, v in frame_uv[np.all(np.isfinite(frame_uv), axis=-1)]:
        img += 140 * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / 8.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def assert_png_not_blank(fig: Figure, path) -> None:
    fig.savefig(path, dpi=60)
    pixels = imread(path)
    assert pixels.ndim == 3 and pixels.shape[0] > 50 and pixels.shape[1] > 50
    assert pixels[..., :3].std() > 0.02, "the saved picture is (almost) one colour"


def by_label(artists, label):
    found = [a for a in artists if a.get_label() == label]
    assert len(found) == 1, f"expected one artist labelled {label!r}, got {len(found)}"
    return found[0]


# ---------------------------------------------------------------------------- joint angles
def test_joint_angles_panels_bands_truth_and_gaps(data, tmp_path):
    truth, track = data
    fig = plot_joint_angles(track, truth=truth)
    assert isinstance(fig, Figure)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 6
    assert panels[0].get_title() == "L shoulder elevation"

    name = "left_elbow_flexion"
    ax = panels[1]
    mean = track["joint_angle"].sel(angle=name).values
    std = track["joint_angle_std"].sel(angle=name).values
    band = by_label(ax.collections, "±2σ")
    vertices = np.concatenate([p.vertices for p in band.get_paths()])
    t = track["time"].values * 1e3
    tracked = np.isfinite(mean)
    for k in np.flatnonzero(tracked):                              # the band spans mean ± 2σ
        ys = vertices[np.isclose(vertices[:, 0], t[k]), 1]
        assert ys.min() == pytest.approx(mean[k] - 2 * std[k])
        assert ys.max() == pytest.approx(mean[k] + 2 * std[k])
    assert vertices[:, 0].max() <= t[tracked].max() + 1e-9        # nothing drawn where NaN

    line = by_label(ax.lines, "filtered estimate")
    np.testing.assert_array_equal(line.get_xdata(), t)
    assert np.all(np.isnan(line.get_ydata()[UNTRACKED]))
    true_line = by_label(ax.lines, "truth")
    np.testing.assert_allclose(true_line.get_ydata(), truth["joint_angle"].sel(angle=name))
    spans = by_label(ax.collections, "diverged")
    assert len(spans.get_paths()) == 2                             # frames 5-7 and 20
    x = spans.get_paths()[0].vertices[:, 0]
    assert x.min() == pytest.approx((5 - 0.5) / FPS * 1e3)
    assert x.max() == pytest.approx((7 + 0.5) / FPS * 1e3)
    assert "time (ms)" in [a.get_xlabel() for a in panels]
    assert panels[0].get_ylabel() == "angle (°)"
    assert_png_not_blank(fig, tmp_path / "angles.png")


def test_joint_angles_choice_sigma_and_errors(data):
    _, track = data
    fig = plot_joint_angles(track, ["right_knee_flexion", "body_pitch"], n_sigma=1, ncols=1)
    assert len(fig.axes) == 2
    band = by_label(fig.axes[0].collections, "±1σ")
    verts = np.concatenate([p.vertices for p in band.get_paths()])
    mean = track["joint_angle"].sel(angle="right_knee_flexion").values
    assert verts[:, 1].max() == pytest.approx(np.nanmax(mean + SIGMA_DEG))
    with pytest.raises(InputError, match="left_elbow"):
        plot_joint_angles(track, ["left_elbow"])
    # a track with no std and no diverged flags still plots (no band)
    bare = track.drop_vars(["joint_angle_std", "diverged"])
    fig = plot_joint_angles(bare, "left_knee_flexion")
    assert not fig.axes[0].collections


def test_joint_angles_into_given_axes_and_all_nan(data):
    _, track = data
    fig = Figure()
    axes = fig.subplots(1, 2)
    untracked = track.isel(frame=UNTRACKED)
    out = plot_joint_angles(untracked, ["left_elbow_flexion", "left_knee_flexion"], axes=axes)
    assert out is fig and len(fig.axes) == 2
    assert any(t.get_text() == "not tracked" for t in axes[0].texts)


# ---------------------------------------------------------------------------- image overlay
def test_frame_overlay_ellipses_measurements_truth(data, tmp_path):
    truth, track = data
    frame, camera = 12, "cam_b"
    at = track.sel(frame=frame, camera=camera)
    image = image_for(truth["uv"].sel(frame=frame, camera=camera).values)
    ax = plot_frame_overlay(image, track, frame, camera, truth=truth, labels=True)
    assert ax.images[0].get_array().shape == image.shape

    visible = at["visible"].values == 1
    ellipses = by_label(ax.collections, "prediction ±2σ")
    assert isinstance(ellipses, PolyCollection)
    assert len(ellipses.get_paths()) == visible.sum()
    occluded = by_label(ax.collections, "prediction (occluded)")
    assert len(occluded.get_paths()) == (~visible).sum()
    # every vertex is at Mahalanobis distance 2 from its marker's predicted position
    mu = at["predicted_uv"].values[visible]
    cov = at["predicted_uv_cov"].values[visible]
    for path, m, c in zip(ellipses.get_paths(), mu, cov, strict=True):
        d = path.vertices[:-1] - m if path.codes is not None else path.vertices - m
        maha = np.einsum("vi,ij,vj->v", d, np.linalg.inv(c), d)
        np.testing.assert_allclose(maha, 4.0, rtol=1e-9)

    source = at["observed_source"].values
    for value, label in ((1, "corner (Harris)"), (2, "optical flow"), (3, "user click"),
                         (4, "imported")):
        dots = by_label(ax.collections, label)
        assert isinstance(dots, PathCollection)
        np.testing.assert_allclose(dots.get_offsets(),
                                   at["observed_uv"].values[source == value])
    crosses = by_label(ax.collections, "truth")
    assert len(crosses.get_offsets()) == len(MODEL.marker_names)
    assert len(ax.texts) == len(MODEL.marker_names)
    assert ax.get_xlim() == (-0.5, SIZE[0] - 0.5) and ax.get_ylim() == (SIZE[1] - 0.5, -0.5)
    assert_png_not_blank(ax.figure, tmp_path / "overlay.png")


def test_frame_overlay_untracked_frame_and_options(data):
    _, track = data
    image = np.full(SIZE[::-1], 90, np.uint8)
    ax = plot_frame_overlay(image, track, 35, 0, show_occluded=False)
    assert len(by_label(ax.collections, "prediction ±2σ").get_paths()) == 0
    assert "not tracked" in ax.get_title()
    assert all(c.get_label() != "prediction (occluded)" for c in ax.collections)
    with pytest.raises(InputError, match="frame 999"):
        plot_frame_overlay(image, track, 999, 0)
    with pytest.raises(InputError, match="cam_z"):
        plot_frame_overlay(image, track, 0, "cam_z")


def test_frame_overlay_crop_holds_every_prediction(data):
    _, track = data
    image = np.full(SIZE[::-1], 90, np.uint8)
    ax = plot_frame_overlay(image, track, 3, "cam_a", crop=True)
    uv = track["predicted_uv"].sel(frame=3, camera="cam_a").values
    (x0, x1), (y1, y0) = ax.get_xlim(), ax.get_ylim()
    assert -0.5 <= x0 < uv[:, 0].min() and uv[:, 0].max() < x1 <= SIZE[0] - 0.5
    assert -0.5 <= y0 < uv[:, 1].min() and uv[:, 1].max() < y1 <= SIZE[1] - 0.5
    assert x1 - x0 < SIZE[0] - 1                                    # it did zoom in


def test_ellipse_polygons_axes():
    cov = np.array([[9.0, 0.0], [0.0, 1.0]])
    v = ellipse_polygons([[0.0, 0.0]], cov[None], n_sigma=2.0, n_vertices=4)[0]
    np.testing.assert_allclose(np.abs(v).max(axis=0), [6.0, 2.0])


# ---------------------------------------------------------------------------- skeleton
def test_skeleton_3d_draws_every_part(tmp_path):
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    q = flapping_poses(3)[1]
    ax = plot_skeleton_3d(MODEL, q)
    ax.figure.draw_without_rendering()                             # projects the 3D artists
    bones = by_label(ax.collections, "bones")
    assert isinstance(bones, Line3DCollection)
    assert len(bones.get_segments()) == 2 * len(MODEL.segments)
    mesh = MODEL.mesh(q)
    membranes = by_label(ax.collections, "membranes")
    assert isinstance(membranes, Poly3DCollection)
    assert len(membranes.get_paths()) == np.count_nonzero(mesh.part > 0)
    assert len(by_label(ax.collections, "markers").get_offsets()) == MODEL.n_marker
    ranges = [np.ptp(lim) for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    np.testing.assert_allclose(ranges, ranges[0])                  # equal scale
    assert ax.get_xlabel() == "x (mm)"
    assert_png_not_blank(ax.figure, tmp_path / "skeleton3d.png")
    with pytest.raises(InputError, match="3D axes"):
        plot_skeleton_3d(MODEL, q, ax=Figure().add_subplot())
    with pytest.raises(InputError, match="53 entries"):
        plot_skeleton_3d(MODEL, q[:10])


def test_skeleton_view_top_labels_and_geometry():
    q = MODEL.neutral()
    ax = plot_skeleton_view(MODEL, q, view="top", labels=["left_d3_tip", "body_front"])
    assert len(ax.texts) == 2
    markers = by_label(ax.collections, "markers").get_offsets()
    xyz = MODEL.marker_positions(q) * 1e3
    np.testing.assert_allclose(markers, np.column_stack([-xyz[:, 1], xyz[:, 0]]))
    assert len(by_label(ax.collections, "bones").get_segments()) == 2 * len(MODEL.segments)
    assert ax.get_aspect() == 1.0
    with pytest.raises(InputError, match="view"):
        plot_skeleton_view(MODEL, q, view="oblique")


def test_pyvista_renders_a_picture(tmp_path):
    path = tmp_path / "render.png"
    image = render_skeleton_pyvista(MODEL, flapping_poses(3)[1], screenshot=path,
                                    window_size=(320, 240))
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    saved = imread(path)
    assert saved.shape[:2] == (240, 320)
    # not blank: many pixels differ from the white background, in more than one colour
    drawn = np.any(image < 250, axis=-1)
    assert 0.02 < drawn.mean() < 0.9
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50


def test_pyvista_failure_is_a_named_error(monkeypatch):
    import pyvista

    from batbench.viz import RenderError

    def no_context(*args, **kwargs):
        raise RuntimeError("Cannot create an EGL context")

    monkeypatch.setattr(pyvista, "Plotter", no_context)
    with pytest.raises(RenderError, match="EGL"):
        render_skeleton_pyvista(MODEL, MODEL.neutral())


# ---------------------------------------------------------------------------- diagnostics
def test_accuracy_bars_and_calibration(data, tmp_path):
    truth, track = data
    fig = plot_accuracy(track, truth)
    ax_bar, ax_cal = fig.axes
    left = by_label(ax_bar.containers, "left")
    names = [a for a in MODEL.angle_names if a.startswith("left_")]
    err = (track["joint_angle"] - truth["joint_angle"]).sel(angle=names)
    rms = np.sqrt((err**2).mean("frame", skipna=True)).values
    np.testing.assert_allclose([bar.get_width() for bar in left], rms)
    assert len(by_label(ax_bar.containers, "body")) == 3
    assert ax_bar.get_xlabel() == "RMS error (°)"

    expected = by_label(ax_cal.lines, "Gaussian expectation")
    np.testing.assert_allclose(expected.get_ydata(), special.erf(expected.get_xdata() / 2**0.5))
    curve = by_label(ax_cal.lines, "track")
    at2 = np.interp(2.0, curve.get_xdata(), curve.get_ydata())
    assert at2 == pytest.approx(0.954, abs=0.03)                    # errors drawn with σ
    assert_png_not_blank(fig, tmp_path / "accuracy.png")
    with pytest.raises(InputError, match="no frame"):
        plot_accuracy(track.isel(frame=UNTRACKED), truth)


def test_nis_band_and_diverged(data, tmp_path):
    _, track = data
    ax = plot_nis(track)
    band = by_label(ax.collections, "95 % band")
    verts = np.concatenate([p.vertices for p in band.get_paths()])
    n = track["n_measurements"].values
    tracked = np.isfinite(n)
    lo, hi = stats.chi2.ppf([0.025, 0.975], n[tracked][:, None]).T
    assert verts[:, 1].min() == pytest.approx(lo.min())
    assert verts[:, 1].max() == pytest.approx(hi.max())
    nis_line = by_label(ax.lines, "NIS")
    assert np.all(np.isnan(nis_line.get_ydata()[UNTRACKED]))
    assert len(by_label(ax.lines, "diverged").get_xdata()) == len(DIVERGED)
    assert "tracked frames inside the band" in ax.texts[0].get_text()
    assert_png_not_blank(ax.figure, tmp_path / "nis.png")
    with pytest.raises(InputError, match="n_measurements"):
        plot_nis(track.drop_vars("n_measurements"))


# ---------------------------------------------------------------------------- layers and state
def test_no_pyplot_figures_left_behind(data):
    import matplotlib.pyplot as plt

    truth, track = data
    before = plt.get_fignums()
    plot_joint_angles(track, truth=truth)
    plot_nis(track)
    plot_skeleton_view(MODEL, MODEL.neutral())
    assert plt.get_fignums() == before


def test_import_batbench_does_not_import_matplotlib():
    code = ("import sys, batbench, batbench.model, batbench.schema, batbench.cameras; "
            "assert 'matplotlib' not in sys.modules and 'pyvista' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_track_dataset_is_xarray(data):
    # guard the fixture itself: the synthetic track follows the contract's dims
    _, track = data
    assert isinstance(track, xr.Dataset)
    for name in ("predicted_uv_cov", "observed_source", "nis", "joint_angle_std"):
        assert track[name].dims == schema.VARIABLES[name][0]
