"""Mesh ray casting against a brute-force oracle and simple geometry."""

from __future__ import annotations

import numpy as np

from batbench.model import load
from batbench.visibility import occluded_by_mesh


def _segment_hits_triangle(p, q, a, b, c):
    """Oracle: solve p + t (q - p) = a + u (b - a) + v (c - a) with numpy.linalg.solve."""
    m = np.column_stack([q - p, a - b, a - c])
    if abs(np.linalg.det(m)) < 1e-18:
        return False
    t, u, v = np.linalg.solve(m, a - p)
    return 0 < t < 1 - 1e-6 and u >= 0 and v >= 0 and u + v <= 1


def test_single_triangle_geometry():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    tris = np.array([[0, 1, 2]])
    markers = np.array([[0.2, 0.2, -1.0], [2.0, 2.0, -1.0], [0.2, 0.2, 1.0]])
    cams = np.array([[0.2, 0.2, 5.0]])
    hidden = occluded_by_mesh(verts, tris, markers, cams)
    assert hidden.tolist() == [[True, False, False]]


def test_matches_brute_force_on_bat_mesh():
    model = load("bat52")
    rng = np.random.default_rng(0)
    q = model.neutral()
    q[7:] = rng.uniform(-0.4, 0.4, q.size - 7)
    mesh = model.mesh(q)
    markers = model.marker_positions(q)
    cams = rng.normal(size=(3, 3)) * 0.6
    got = occluded_by_mesh(mesh.vertices, mesh.triangles, markers, cams,
                           marker_vertex=mesh.marker_vertex)
    want = np.zeros_like(got)
    for c in range(len(cams)):
        for m in range(len(markers)):
            for tri in mesh.triangles:
                if mesh.marker_vertex[m] in tri:
                    continue
                if _segment_hits_triangle(cams[c], markers[m], *mesh.vertices[tri]):
                    want[c, m] = True
                    break
    np.testing.assert_array_equal(got, want)
    assert want.any() and not want.all()


def test_view_from_above_and_below_of_flat_wing():
    model = load("bat52")
    q = model.neutral()
    mesh = model.mesh(q)
    markers = model.marker_positions(q)
    above, below = np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, -1.0]])
    hid_above = occluded_by_mesh(mesh.vertices, mesh.triangles, markers, above,
                                 marker_vertex=mesh.marker_vertex)[0]
    hid_below = occluded_by_mesh(mesh.vertices, mesh.triangles, markers, below,
                                 marker_vertex=mesh.marker_vertex)[0]
    names = model.marker_names
    # dorsal body markers are seen from above and hidden by the body from below
    assert not hid_above[names.index("body_front")] and hid_below[names.index("body_front")]
    # joint markers on the flat wing are seen from both sides (they sit on the membrane edge)
    assert not hid_above[names.index("left_d3_tip")] and not hid_below[names.index("left_d3_tip")]
