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
    """
    vertices = np.asarray(vertices, dtype=float)
    marker_xyz = np.asarray(marker_xyz, dtype=float)
    centers = np.asarray(camera_centers, dtype=float)
    tri = np.asarray(triangles, dtype=int)
    # components as separate arrays (x, y, z): explicit cross and dot products are several
    # times faster than np.cross/einsum on these small trailing axes
    v0 = [vertices[..., tri[:, 0], k][..., None, None, :] for k in range(3)]   # (..., 1, 1, T)
    e1 = [vertices[..., tri[:, 1], k][..., None, None, :] - v0[k] for k in range(3)]
    e2 = [vertices[..., tri[:, 2], k][..., None, None, :] - v0[k] for k in range(3)]
    o = [centers[:, k][:, None, None] for k in range(3)]                       # (C, 1, 1)
    d = [(marker_xyz[..., None, :, k] - centers[:, k][:, None])[..., None]       # (..., C, M, 1)
         for k in range(3)]
    p = _cross(d, e2)                                                          # (..., C, M, T)
    det = _dot(e1, p)
    ok = np.abs(det) > _EPS_PARALLEL
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = [o[k] - v0[k] for k in range(3)]                                      # (..., C, 1, T)
    u = _dot(tv, p) * inv_det
    qv = _cross(tv, e1)
    v = _dot(d, qv) * inv_det
    t = _dot(e2, qv) * inv_det
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < 1 - margin)
    if marker_vertex is not None:
        mv = np.asarray(marker_vertex, dtype=int)
        own = (tri[None, :, :] == mv[:, None, None]).any(axis=-1)   # (M, T)
        hit &= ~own
    return hit.any(axis=-1)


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
