"""Which markers a camera can see (paper §3.4): in the image, in front, not hidden by the body.

Self-occlusion is found by casting the ray from each camera centre to each marker against the
triangles of the model's mesh at the predicted pose (Möller–Trumbore, vectorised over cameras,
markers and triangles at once). A triangle that has the marker as a vertex cannot hide it: the
membrane is attached to the bone at that point.
"""

from __future__ import annotations

import numpy as np

__all__ = ["occluded_by_mesh", "marker_visibility"]

_EPS_PARALLEL = 1e-15


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def occluded_by_mesh(vertices, triangles, marker_xyz, camera_centers, *, marker_vertex=None,
                     margin=1e-6):
    """Whether the segment from each camera centre to each marker crosses the mesh.

    Parameters
    ----------
    vertices : (..., n_vertex, 3) array_like
        Mesh vertices, metres (world frame).
    triangles : (n_triangle, 3) int array_like
    marker_xyz : (..., n_marker, 3) array_like
        Marker positions, metres, same batch shape as ``vertices``.
    camera_centers : (n_camera, 3) array_like
        Optical centres, metres.
    marker_vertex : (n_marker,) int array_like, optional
        Vertex index of each marker (-1 if none); triangles that use it are ignored for it.
    margin : float
        Relative distance along the ray, next to the marker, inside which hits are ignored (a
        marker sitting on a surface is not hidden by that surface).

    Returns
    -------
    (..., n_camera, n_marker) bool ndarray
        True where the marker is hidden.

    Notes
    -----
    Two passes. A cheap conservative one: seen from each camera centre (a central projection
    onto a plane facing the markers), the marker must fall in the bounding box of the
    triangle's projection, slightly enlarged; a triangle reaching behind that plane is always a
    candidate. Then the exact segment-triangle test (Möller–Trumbore) on the candidates only,
    typically a few per cent of the camera-marker-triangle triples; the answer is that of the
    exact test on every triple.
    """
    vertices = np.asarray(vertices, dtype=float)
    marker_xyz = np.asarray(marker_xyz, dtype=float)
    centers = np.asarray(camera_centers, dtype=float)
    tri = np.asarray(triangles, dtype=int)
    batch = np.broadcast_shapes(vertices.shape[:-2], marker_xyz.shape[:-2])
    verts = np.broadcast_to(vertices, (*batch, *vertices.shape[-2:])).reshape(
        -1, *vertices.shape[-2:])                                              # (B, V, 3)
    markers = np.broadcast_to(marker_xyz, (*batch, *marker_xyz.shape[-2:])).reshape(
        -1, *marker_xyz.shape[-2:])                                            # (B, M, 3)
    n_batch, n_marker, n_camera = len(markers), markers.shape[1], len(centers)
    b, c, m, t = np.nonzero(_candidates(verts, tri, markers, centers))       # (B, C, M, T)
    if marker_vertex is not None:  # a triangle with the marker as a vertex cannot hide it
        mv = np.asarray(marker_vertex, dtype=int)
        other = ~(tri[t] == mv[m][:, None]).any(axis=-1)
        b, c, m, t = b[other], c[other], m[other], t[other]
    hidden = np.zeros((n_batch, n_camera, n_marker), bool)
    if b.size:
        corners = verts[b[:, None], tri[t]]                                    # (K, 3, 3)
        v0 = [corners[:, 0, k] for k in range(3)]
        e1 = [corners[:, 1, k] - v0[k] for k in range(3)]
        e2 = [corners[:, 2, k] - v0[k] for k in range(3)]
        o = [centers[c, k] for k in range(3)]
        d = [markers[b, m, k] - o[k] for k in range(3)]
        hit = _segment_hits(o, d, v0, e1, e2, margin)
        hidden[b[hit], c[hit], m[hit]] = True
    return hidden.reshape(*batch, n_camera, n_marker)


def _segment_hits(o, d, v0, e1, e2, margin):
    """Möller–Trumbore on component lists: does ``o + t d`` (0 < t < 1 - margin) hit?"""
    p = _cross(d, e2)
    det = _dot(e1, p)
    ok = np.abs(det) > _EPS_PARALLEL
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = [o[k] - v0[k] for k in range(3)]
    u = _dot(tv, p) * inv_det
    qv = _cross(tv, e1)
    v = _dot(d, qv) * inv_det
    t = _dot(e2, qv) * inv_det
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < 1 - margin)


def _candidates(verts, tri, markers, centers):
    """``(B, C, M, T)``: triples the exact test must check (a superset of the hits).

    Each camera looks along the direction to the markers' centroid; points are projected to
    ``(x / z, y / z)`` in that frame. The segment from the centre to a marker in front can only
    cross a triangle whose vertices are all in front if the marker's projection lies in the
    triangle's projection, so in its bounding box; triangles with a vertex at or behind the
    plane ``z = 0`` (and markers there) are kept whatever their projection.
    """
    axis = markers.mean(axis=(0, 1)) - centers                                 # (C, 3)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x_axis = np.stack(_cross(axis.T, helper.T), axis=-1)
    x_axis /= np.linalg.norm(x_axis, axis=-1, keepdims=True)
    frame = np.stack([x_axis, np.stack(_cross(axis.T, x_axis.T), axis=-1), axis], axis=-1)

    def project(points):                                                       # (B, N, 3)
        local = (points[:, None] - centers[None, :, None]) @ frame[None]     # (B, C, N, 3)
        depth = local[..., 2]
        front = depth > 1e-9 * np.abs(local).max(axis=-1)
        xy = local[..., :2] / np.where(front, depth, 1.0)[..., None]
        return xy, front                                                       # (B, C, N, 2)

    vert_xy, vert_front = project(verts)
    marker_xy, marker_front = project(markers)
    tri_xy = vert_xy[:, :, tri]                                                # (B, C, T, 3, 2)
    lo, hi = tri_xy.min(axis=-2), tri_xy.max(axis=-2)                          # (B, C, T, 2)
    pad = 1e-9 * (np.abs(lo) + np.abs(hi)) + 1e-12  # rounding of the projection
    lo, hi = lo - pad, hi + pad
    tri_front = vert_front[:, :, tri].all(axis=-1)                             # (B, C, T)
    mu, mv = marker_xy[..., 0, None], marker_xy[..., 1, None]                  # (B, C, M, 1)
    inside = ((mu >= lo[:, :, None, :, 0]) & (mu <= hi[:, :, None, :, 0])
              & (mv >= lo[:, :, None, :, 1]) & (mv <= hi[:, :, None, :, 1]))
    return inside | ~tri_front[:, :, None, :] | ~marker_front[..., None]


def marker_visibility(model, q, rig, *, lengths=None, scale=None, check_occlusion=True):
    """Visibility of every marker in every camera for poses ``q (..., n_q)``.

    A marker is visible where it projects inside the image, lies in front of the camera and
    (with ``check_occlusion``) the ray to it crosses no triangle of the mesh.

    Parameters
    ----------
    model : ArticulatedModel
    q : (..., n_q) array_like
    rig : CameraRig
    lengths : (..., n_segment) array_like, optional
    scale : (...) array_like, optional
        Overall size factor of the animal.

    Returns
    -------
    (..., n_camera, n_marker) bool ndarray
    """
    mesh = model.mesh(q, lengths=lengths, scale=scale)
    markers = model.marker_positions(q, lengths=lengths, scale=scale)
    uv = rig.project(markers)
    visible = rig.in_front(markers) & rig.in_image(uv)
    if check_occlusion:
        visible &= ~occluded_by_mesh(mesh.vertices, mesh.triangles, markers, rig.centers,
                                     marker_vertex=mesh.marker_vertex)
    return visible
