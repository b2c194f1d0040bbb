"""Camera rig and renderer: markers in view, blobs where visible, none where hidden, z-buffer."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from batbench.cameras import Camera
from batbench.model import load
from batbench.sim import (
    RenderConfig,
    corridor_rig,
    rasterize,
    render_frame,
    render_view,
    surface_depth_at,
    wingbeat,
)
from batbench.visibility import marker_visibility

MODEL = load("bat52")


@pytest.fixture(scope="module")
def flight():
    return wingbeat(MODEL, 240, rng=7)


@pytest.fixture(scope="module")
def rig(flight):
    return corridor_rig(MODEL.marker_positions(flight.q), size=(512, 512), rng=7)


# ------------------------------------------------------------------------------ rig
@pytest.mark.parametrize("distortion", [False, True])
def test_default_flight_is_in_view_of_every_camera(flight, distortion):
    xyz = MODEL.marker_positions(flight.q)
    rig = corridor_rig(xyz, n_camera=4, size=(1024, 1024), distortion=distortion, rng=7)
    assert rig.names == ("cam0", "cam1", "cam2", "cam3")
    uv = rig.project(xyz)
    assert np.all(rig.in_front(xyz))
    assert np.all(rig.in_image(uv))
    for cam in rig:
        assert 800 < cam.K[0, 0] < 4000                  # plausible lenses for 1024 px
        assert np.any(cam.dist) == distortion
    # diverse viewing directions: every pair of cameras at least 40 degrees apart
    view = rig.R[:, 2, :]
    cosines = view @ view.T
    assert np.all(cosines[~np.eye(4, dtype=bool)] < np.cos(np.radians(40)))
    # one camera sees the bat from below
    assert np.any(rig.centers[:, 2] < xyz[..., 2].min())


def test_most_markers_are_seen_by_two_cameras_but_some_are_hidden(flight, rig):
    q = flight.q[::10]
    visible = marker_visibility(MODEL, q, rig)              # (F, C, M)
    n_views = visible.sum(axis=1)
    assert (n_views >= 2).mean() > 0.9
    assert 0.02 < 1 - visible.mean() < 0.3                  # self-occlusion happens


# ------------------------------------------------------------------------------ z-buffer
def test_rasterize_matches_a_brute_force_oracle():
    rng = np.random.default_rng(1)
    uv = rng.uniform(-5, 45, size=(12, 3, 2))
    depth = rng.uniform(1.0, 2.0, size=(12, 3))
    zbuf, tri = rasterize(uv, depth, (40, 30))
    # oracle: loop over pixels and triangles, barycentrics by solving a 3x3 system
    want_z = np.full((30, 40), np.inf)
    want_t = np.full((30, 40), -1)
    for v in range(30):
        for u in range(40):
            for t in range(12):
                m = np.vstack([uv[t].T, np.ones(3)])
                w = np.linalg.solve(m, [u, v, 1.0])
                if np.all(w >= -1e-9):
                    z = 1.0 / np.dot(w, 1.0 / depth[t])
                    if z < want_z[v, u]:
                        want_z[v, u], want_t[v, u] = z, t
    np.testing.assert_allclose(zbuf, want_z, rtol=1e-5)
    np.testing.assert_array_equal(tri, want_t)
    # sampling at pixel centres gives back the buffer
    pts = np.stack(np.meshgrid(np.arange(40), np.arange(30)), -1).reshape(-1, 2).astype(float)
    z, t = surface_depth_at(uv, depth, pts)
    np.testing.assert_allclose(z.reshape(30, 40), want_z, rtol=1e-9)
    np.testing.assert_array_equal(t.reshape(30, 40), want_t)


def test_depth_buffer_is_exact_for_a_plane():
    cam = Camera.look_at("c", (64, 48), 60.0, (0, 0, 2.0), (0, 0, 0), up=(0, 1, 0))
    corners = np.array([[-3.0, -3, 0.5], [3, -3, -0.5], [0, 3, 0.0]])   # a tilted plane
    zbuf, tri = rasterize(cam.project(corners)[None], cam.depth(corners)[None], cam.size)
    v, u = np.nonzero(tri == 0)
    assert v.size > 100
    rays = cam.normalize(np.stack([u, v], -1).astype(float))
    rays = np.concatenate([rays, np.ones((len(u), 1))], -1) @ cam.R     # world directions
    n = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    s = ((corners[0] - cam.center) @ n) / (rays @ n)
    np.testing.assert_allclose(zbuf[v, u], s, rtol=1e-5)                # camera depth = s


# ------------------------------------------------------------------------------ images
def _render_pair(flight, rig, f, config=None):
    config = config or RenderConfig()
    clean = replace(config, noise=False, markers=False)
    mesh = MODEL.mesh(flight.q[f])
    xyz = MODEL.marker_positions(flight.q[f])
    out = []
    for cam in rig:
        args = (mesh.vertices, mesh.triangles, mesh.part, xyz, mesh.marker_vertex, cam)
        out.append((render_view(*args, config=config, rng=f),
                    render_view(*args, config=clean, rng=f)))
    return out


def test_visible_markers_are_blobs_at_their_projection_and_hidden_ones_are_absent(flight, rig):
    checked_visible = checked_hidden = 0
    r = 3
    for f in (0, 37, 81, 150, 222):
        for view, clean in _render_pair(flight, rig, f):
            assert view.image.dtype == np.uint8 and view.image.shape == (512, 512)
            diff = view.image.astype(float) - clean.image
            uv = view.uv
            dist = np.linalg.norm(uv[:, None] - uv[None], axis=-1)
            np.fill_diagonal(dist, np.inf)
            near_visible = (dist[:, view.visible] < 2 * r + 3).any(axis=1)
            inner = np.all((uv > r + 1) & (uv < 512 - r - 2), axis=1)
            for m in np.flatnonzero(inner & ~near_visible):
                cu, cv = np.rint(uv[m]).astype(int)
                win = diff[cv - r:cv + r + 1, cu - r:cu + r + 1]
                if view.visible[m]:
                    gu, gv = np.meshgrid(np.arange(cu - r, cu + r + 1),
                                         np.arange(cv - r, cv + r + 1))
                    centroid = np.array([(win * gu).sum(), (win * gv).sum()]) / win.sum()
                    assert np.linalg.norm(centroid - uv[m]) < 0.5
                    assert win.max() > 80
                    checked_visible += 1
                else:
                    assert win.max() < 40                         # noise only, no blob
                    checked_hidden += 1
    assert checked_visible > 200 and checked_hidden > 5


def test_images_have_mild_noise_and_a_dark_background(flight, rig):
    mesh = MODEL.mesh(flight.q[10])
    args = (mesh.vertices, mesh.triangles, mesh.part, MODEL.marker_positions(flight.q[10]),
            mesh.marker_vertex, rig[0])
    view = render_view(*args, rng=1)
    clean = render_view(*args, config=RenderConfig(noise=False))
    background = clean.image == 0
    assert (view.image[background] == 0).mean() > 0.98         # at the black level
    on_bat = (clean.triangle >= 0) & (clean.image > 20)
    residual = view.image[on_bat].astype(float) - clean.image[on_bat]
    assert 1.5 < residual.std() < 8                            # shot noise, a few DN
    assert clean.image[clean.triangle >= 0].max() > clean.image[background].max()


@pytest.mark.parametrize("distortion", [False, True])
def test_mesh_visibility_agrees_with_the_renderer(flight, distortion):
    rig = corridor_rig(MODEL.marker_positions(flight.q), size=(384, 384), rng=3,
                       distortion=distortion)
    frames = range(0, 240, 8)
    config = RenderConfig(noise=False, markers=False)
    rendered = np.array([render_frame(MODEL, flight.q[f], rig, config=config).visible
                         for f in frames])
    model = marker_visibility(MODEL, flight.q[list(frames)], rig)
    assert (rendered == model).mean() >= 0.99
    assert 0 < rendered.mean() < 1
    # the true 2D positions are the projections of the true 3D ones
    frame = render_frame(MODEL, flight.q[5], rig, config=config)
    np.testing.assert_allclose(frame.uv, rig.project(MODEL.marker_positions(flight.q[5])),
                               atol=1e-9)
