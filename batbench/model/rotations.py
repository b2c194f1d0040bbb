"""Vectorised rotation utilities (any leading batch axes, no loop over the batch).

Conventions
-----------
* Quaternions are scalar-first, ``(..., 4)`` = ``(w, x, y, z)``, Hamilton product, and rotate
  vectors actively: ``v' = q v q*``. Functions that turn a quaternion into a rotation divide by its
  norm, so a non-unit quaternion (a sigma point, say) means the rotation of ``q / |q|``.
* Rotation vectors (exponential maps) are ``(..., 3)``: axis times angle in radians.
* Euler angles ``(..., 3)`` are intrinsic z-y'-x'' (yaw, pitch, roll), returned as
  ``(roll, pitch, yaw)`` — the aerospace convention biologists use for body attitude.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "axis_angle_to_matrix",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_multiply",
    "quat_conjugate",
    "quat_normalize",
    "quat_to_euler",
    "euler_to_quat",
    "rotvec_to_quat",
    "quat_to_rotvec",
]


def axis_angle_to_matrix(axis, angle):
    """Rotation matrices about unit ``axis (..., 3)`` by ``angle (...)`` radians (Rodrigues).

    Returns
    -------
    (..., 3, 3) ndarray
    """
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    x, y, z = np.moveaxis(axis, -1, 0)
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    shape = np.broadcast_shapes(x.shape, angle.shape)
    out = np.empty((*shape, 3, 3))
    out[..., 0, 0] = c + x * x * C
    out[..., 0, 1] = x * y * C - z * s
    out[..., 0, 2] = x * z * C + y * s
    out[..., 1, 0] = y * x * C + z * s
    out[..., 1, 1] = c + y * y * C
    out[..., 1, 2] = y * z * C - x * s
    out[..., 2, 0] = z * x * C - y * s
    out[..., 2, 1] = z * y * C + x * s
    out[..., 2, 2] = c + z * z * C
    return out


def rotvec_to_matrix(rotvec):
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (radians)."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(angle > 0, angle, 1.0)
    axis = np.where(angle[..., None] > 0, rotvec / safe[..., None], [1.0, 0.0, 0.0])
    return axis_angle_to_matrix(axis, angle)


def quat_normalize(q):
    """Unit quaternions ``(..., 4)``; raises ``ValueError`` on a zero quaternion."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("a zero quaternion has no rotation; check the body_q* entries of the pose")
    return q / norm


def quat_to_matrix(q):
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (w, x, y, z), normalised."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    out = np.empty((*w.shape, 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(R):
    """Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices ``(..., 3, 3)``.

    Uses the largest of the four candidate denominators (Shepperd's method) for stability.
    """
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.take_along_axis(cand, k[..., None], -1)[..., 0]) * 2  # 4 * component
    q = np.empty((*R.shape[:-2], 4))
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    d21, d02, d10 = r21 - r12, r02 - r20, r10 - r01
    s21, s02, s10 = r21 + r12, r02 + r20, r10 + r01
    rows = [
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, s10 / s, s02 / s], -1),
        np.stack([d02 / s, s10 / s, s / 4, s21 / s], -1),
        np.stack([d10 / s, s02 / s, s21 / s, s / 4], -1),
    ]
    for i, row in enumerate(rows):
        q = np.where((k == i)[..., None], row, q)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def quat_multiply(a, b):
    """Hamilton product ``a ⊗ b`` of quaternions ``(..., 4)`` (rotate by b, then by a)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conjugate(q):
    """Conjugate (inverse rotation for unit quaternions) of ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotvec_to_quat(rotvec):
    """Unit quaternions ``(..., 4)`` of rotation vectors ``(..., 3)`` (radians)."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    # sin(a/2)/a -> 1/2 as a -> 0; np.sinc(x) = sin(pi x)/(pi x)
    factor = 0.5 * np.sinc(angle / (2 * np.pi))
    return np.concatenate([np.cos(angle / 2), rotvec * factor], axis=-1)


def quat_to_rotvec(q):
    """Rotation vectors ``(..., 3)`` (angle in [0, pi]) of quaternions ``(..., 4)``."""
    q = quat_normalize(q)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    vec = q[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return vec * scale


def matrix_to_rotvec(R):
    """Rotation vectors ``(..., 3)`` of rotation matrices ``(..., 3, 3)``."""
    return quat_to_rotvec(matrix_to_quat(R))


def quat_to_euler(q):
    """Body attitude ``(roll, pitch, yaw)`` in radians ``(..., 3)`` of quaternions ``(..., 4)``.

    Intrinsic z-y'-x'': the body is yawed about world z, pitched about the new y, rolled about the
    new x (its longitudinal axis). Pitch is in [-pi/2, pi/2].
    """
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_quat(rpy):
    """Quaternions ``(..., 4)`` of ``(roll, pitch, yaw)`` radians ``(..., 3)``.

    Inverse of :func:`quat_to_euler`.
    """
    rpy = np.asarray(rpy, dtype=float)
    hr, hp, hy = np.moveaxis(rpy / 2, -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)
