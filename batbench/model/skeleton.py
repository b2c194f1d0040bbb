"""The articulated model as data: a TOML file -> a frozen :class:`ArticulatedModel`.

Forward kinematics follows the paper's eq. (1): the frame of bone *i* is its parent's frame,
moved to the joint, turned by a fixed rest rotation and by the exponential maps of its joint
angles about fixed axes. Everything is batched over any leading axes of ``q``; the only Python
loop is over the (few) segments of the kinematic tree, never over poses, sigma points or markers.
The two sides share one description: the right side is evaluated as the left with the right's
angles and mirrored through the body's x-z plane, so both sides run in the same vectorised pass.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from batbench.errors import ModelError
from batbench.model.rotations import (
    axis_angle_to_matrix,
    quat_normalize,
    quat_to_euler,
    quat_to_matrix,
)

__all__ = ["ArticulatedModel", "Segment", "Mesh", "load", "BODY_DOF_NAMES"]

BODY_DOF_NAMES = ("body_x", "body_y", "body_z", "body_qw", "body_qx", "body_qy", "body_qz")
BODY_ANGLE_NAMES = ("body_roll", "body_pitch", "body_yaw")
_POSITION = slice(BODY_DOF_NAMES.index("body_x"), BODY_DOF_NAMES.index("body_z") + 1)
_QUATERNION = slice(BODY_DOF_NAMES.index("body_qw"), BODY_DOF_NAMES.index("body_qz") + 1)


def _rest_matrix(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) with positive pitch tipping the bone's x axis ventrally (-z)."""
    yaw, pitch = np.radians([yaw_deg, pitch_deg])
    rz = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), yaw)
    ry = axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), pitch)
    return rz @ ry


@dataclass(frozen=True)
class Segment:
    """One straight bone of one side's kinematic tree.

    Attributes
    ----------
    name : str
    parent : int
        Index of the parent segment, or -1 for the body.
    attach : str or (3,) ndarray
        ``"tip"``/``"base"`` of the parent, or a point in the body frame (m) for body children.
    base_point, tip_point : str or None
        Names of the points at the joint and at the end of the bone.
    length : float
        Default length, metres (before the model's scale).
    rest : (3, 3) ndarray
        Fixed rotation from the parent's frame to the segment's rest frame.
    axes : (k, 3) ndarray
        Unit joint axes in the rest frame, applied in order.
    dof_names : tuple of str
        Names of the k joint angles (without side prefix).
    limits : (k, 2) ndarray
        Joint limits, radians.
    """

    name: str
    parent: int
    attach: object
    base_point: str | None
    tip_point: str
    length: float
    rest: np.ndarray
    axes: np.ndarray
    dof_names: tuple[str, ...]
    limits: np.ndarray


@dataclass(frozen=True)
class Mesh:
    """A triangle surface of one or many poses.

    Attributes
    ----------
    vertices : (..., n_vertex, 3) ndarray
        World coordinates, metres.
    triangles : (n_triangle, 3) int ndarray
        Vertex indices, shared by every pose of the batch.
    part : (n_triangle,) int ndarray
        0 body, 1 wing membrane, 2 tail membrane (for shading).
    marker_vertex : (n_marker,) int ndarray
        Index of the vertex each marker sits on, or -1 where the marker is not a mesh vertex.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    part: np.ndarray
    marker_vertex: np.ndarray


@dataclass(frozen=True, eq=False)
class ArticulatedModel:
    """An articulated animal: skeleton tree, joint axes and limits, markers and membranes.

    Build with :func:`load`. The pose vector ``q (..., n_q)`` holds the body position (m), the body
    quaternion (w, x, y, z) and the joint angles (rad) of every side, in :attr:`dof_names` order.
    """

    name: str
    description: str
    scale: float
    sides: tuple[str, ...]
    segments: tuple[Segment, ...]
    body_semi_axes: np.ndarray
    body_mesh_resolution: tuple[int, int]
    body_points: dict = field(repr=False)
    marker_spec: tuple = field(repr=False)      # ((side or None, point name), ...)
    side_triangles: tuple = field(repr=False)   # ((point, point, point), ...)
    between_triangles: tuple = field(repr=False)
    source: str = ""
    #: markers the model file lacks, declared by a marker map: ((name, side or None, segment
    #: index or -1 for the body, offset given: bool), ...); they follow the file's markers
    custom_markers: tuple = field(default=(), repr=False)
    #: skin-marker offsets ``(n_marker, 3)`` m, in the frame of each marker's segment (see
    #: :meth:`marker_positions`); None = every marker on its skeleton point
    marker_offsets: np.ndarray | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ names and sizes
    @cached_property
    def side_dof_names(self) -> tuple[str, ...]:
        """Joint-angle names of one side, without the side prefix (23 for bat52)."""
        return tuple(n for s in self.segments for n in s.dof_names)

    @cached_property
    def dof_names(self) -> tuple[str, ...]:
        """Names of the entries of ``q`` (53 for bat52: the quaternion has 4)."""
        joints = tuple(f"{side}_{n}" for side in self.sides for n in self.side_dof_names)
        return BODY_DOF_NAMES + joints

    @property
    def n_q(self) -> int:
        """Length of the pose vector ``q``."""
        return len(self.dof_names)

    @property
    def n_dof(self) -> int:
        """Degrees of freedom (the quaternion's 4 parameters count 3)."""
        return self.n_q - 1

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the joint angles (``dof_names`` without the body)."""
        return self.dof_names[len(BODY_DOF_NAMES):]

    @cached_property
    def angle_names(self) -> tuple[str, ...]:
        """Names of the exported angles: body roll, pitch, yaw, then every joint angle."""
        return BODY_ANGLE_NAMES + self.joint_names

    @cached_property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(p if s is None else f"{s}_{p}" for s, p in self.marker_spec) + tuple(
            c[0] for c in self.custom_markers)

    @property
    def n_marker(self) -> int:
        return len(self.marker_spec) + len(self.custom_markers)

    @cached_property
    def marker_segments(self) -> tuple[str, ...]:
        """The segment each marker rides on: ``"body"`` or side + segment (``"left_radius"``).

        A marker on a named skeleton point rides on the segment whose base or tip it is; its
        offset (:attr:`marker_offsets`) is written in that segment's frame.
        """
        owner = {}
        for k, seg in enumerate(self.segments):
            if seg.base_point:
                owner.setdefault(seg.base_point, k)
            owner[seg.tip_point] = k
        out = [("body" if s is None else f"{s}_{self.segments[owner[p]].name}")
               for s, p in self.marker_spec]
        out += ["body" if k < 0 else f"{side}_{self.segments[k].name}"
                for _, side, k, _ in self.custom_markers]
        return tuple(out)

    @cached_property
    def segment_labels(self) -> tuple[str, ...]:
        """Names a marker map may attach a marker to: ``body``, then side + segment name."""
        return ("body",) + tuple(f"{side}_{seg.name}" for side in self.sides
                                 for seg in self.segments)

    @cached_property
    def _marker_frame_index(self) -> np.ndarray:
        """Per marker, its segment as a flat index ``side * n_segment + segment``; -1 = body."""
        labels = {lab: i - 1 for i, lab in enumerate(self.segment_labels)}
        return np.array([labels[lab] for lab in self.marker_segments], dtype=int)

    @property
    def offsets(self) -> np.ndarray:
        """Skin-marker offsets ``(n_marker, 3)``, metres, segment frames (zeros by default)."""
        if self.marker_offsets is None:
            return np.zeros((self.n_marker, 3))
        return self.marker_offsets

    @cached_property
    def segment_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.segments)

    @cached_property
    def default_lengths(self) -> np.ndarray:
        """Default bone lengths of one side ``(n_segment,)``, metres, scale applied."""
        return np.array([s.length for s in self.segments]) * self.scale

    def dof_index(self, name: str) -> int:
        """Position of a named entry in ``q``; raises ModelError naming the valid choices."""
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise ModelError(f"model {self.name!r} has no dof {name!r}; "
                             f"valid names are {', '.join(self.dof_names)}") from None

    # The layout of ``q`` (contract: DESIGN.md), named so that code indexing it says what it
    # means and follows the model: the body's position, its quaternion, then the joints.
    @property
    def position_slice(self) -> slice:
        """Entries of ``q`` with the body's position ``body_x, body_y, body_z`` (m)."""
        return _POSITION

    @property
    def quaternion_slice(self) -> slice:
        """Entries of ``q`` with the body's unit quaternion ``body_qw .. body_qz``."""
        return _QUATERNION

    @property
    def joint_slice(self) -> slice:
        """Entries of ``q`` with the joint angles (rad), in :attr:`joint_names` order."""
        return slice(len(BODY_DOF_NAMES), self.n_q)

    @cached_property
    def limits(self) -> np.ndarray:
        """Lower and upper bounds of every entry of ``q`` ``(n_q, 2)``; position unbounded."""
        body = np.array([[-np.inf, np.inf]] * 3 + [[-1.0, 1.0]] * 4)
        side = np.concatenate([s.limits for s in self.segments], axis=0)
        return np.concatenate([body] + [side] * len(self.sides), axis=0)

    def neutral(self, position=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The reference posture ``(n_q,)``: wings spread flat, identity orientation."""
        q = np.zeros(self.n_q)
        q[:3] = position
        q[3] = 1.0
        return q

    # ------------------------------------------------------------------ kinematics
    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.n_q,):
            raise ModelError(f"pose vectors of model {self.name!r} have {self.n_q} entries "
                             f"(dof_names); got an array of shape {q.shape}")
        return q

    def _lengths(self, lengths, batch_shape) -> np.ndarray:
        if lengths is None:
            return np.broadcast_to(self.default_lengths, (*batch_shape, len(self.segments)))
        lengths = np.asarray(lengths, dtype=float)
        if lengths.shape[-1:] != (len(self.segments),):
            raise ModelError(f"bone lengths of model {self.name!r} are ({len(self.segments)},) "
                             f"in segment order {self.segment_names}; got shape {lengths.shape}")
        return lengths

    def segment_frames(self, q, *, lengths=None, scale=None):
        """Rotations and joint positions of every segment of every side, in the BODY frame.

        Parameters
        ----------
        q : (..., n_q) array_like
        lengths : (..., n_segment) array_like, optional
            Bone lengths in metres (both sides); default :attr:`default_lengths`.
        scale : (...) array_like, optional
            Overall size factor applied to every length and attachment point (an animal
            larger or smaller than the model); default 1.

        Returns
        -------
        rotations : (..., n_side, n_segment, 3, 3) ndarray
        origins : (..., n_side, n_segment, 3) ndarray
            Joint (base) position of each segment, metres.
        tips : (..., n_side, n_segment, 3) ndarray
            End point of each bone, metres.
        """
        return self._chain(q, lengths=lengths, scale=scale, rotations=True)

    @cached_property
    def _joint_terms(self) -> np.ndarray:
        """Constant parts of each joint's rotation, rest folded in, as one block matrix.

        Rodrigues: ``R(a, t) = cos t I + (1 - cos t) a a^T + sin t [a]x``, linear in
        ``(cos t, 1 - cos t, sin t)``; a segment's first joint is premultiplied by the
        segment's rest rotation, which saves a matrix product per segment in :meth:`_chain`.
        """
        terms = []
        for seg in self.segments:
            for j, axis in enumerate(seg.axes):
                x, y, z = axis
                cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
                before = seg.rest if j == 0 else np.eye(3)
                terms.append([(before @ m).reshape(9)
                              for m in (np.eye(3), np.outer(axis, axis), cross)])
        # block-diagonal (3 n_side_dof, 9 n_side_dof): all joints of a side in one matrix product
        n = len(terms)
        blocks = np.zeros((3 * n, 9 * n))
        for j, term in enumerate(terms):
            blocks[3 * j : 3 * j + 3, 9 * j : 9 * j + 9] = term
        return blocks

    def _chain(self, q, *, lengths=None, scale=None, rotations=True):
        """The kinematic chain; ``rotations=False`` skips what only frames need."""
        q = self._check_q(q)
        batch = q.shape[:-1]
        n_side, n_seg = len(self.sides), len(self.segments)
        L = self._lengths(lengths, batch)[..., None, :]                      # (..., 1, S)
        angles = q[..., len(BODY_DOF_NAMES):].reshape(*batch, n_side, -1)   # (..., side, 23)
        # every joint rotation of every side in one product: (..., side, 23, 3, 3)
        coefficients = np.empty((*angles.shape, 3))
        np.cos(angles, out=coefficients[..., 0])
        np.subtract(1.0, coefficients[..., 0], out=coefficients[..., 1])
        np.sin(angles, out=coefficients[..., 2])
        joints = (coefficients.reshape(-1, 3 * angles.shape[-1]) @ self._joint_terms).reshape(
            *angles.shape, 3, 3)
        rots = [None] * n_seg
        origins = np.empty((*batch, n_side, n_seg, 3))
        axes_x = np.empty((*batch, n_side, n_seg, 3))
        col = 0
        for i, seg in enumerate(self.segments):
            if seg.parent < 0:
                R_parent = None
                origins[..., i, :] = np.asarray(seg.attach) * self.scale
            else:
                R_parent = rots[seg.parent]
                if seg.attach == "tip":
                    np.multiply(axes_x[..., seg.parent, :], L[..., seg.parent, None],
                                out=origins[..., i, :])
                    origins[..., i, :] += origins[..., seg.parent, :]
                else:
                    origins[..., i, :] = origins[..., seg.parent, :]
            k = len(seg.dof_names)
            if k == 0:
                R = seg.rest if R_parent is None else R_parent @ seg.rest
            else:  # the first joint carries the rest rotation (_joint_terms)
                R = joints[..., col, :, :] if R_parent is None else (
                    R_parent @ joints[..., col, :, :])
                for j in range(1, k):
                    R = R @ joints[..., col + j, :, :]
            col += k
            rots[i] = R  # (..., side, 3, 3), or (3, 3) for a root without joints
            axes_x[..., i, :] = R[..., :, 0]
        tips = origins + axes_x * L[..., :, None]
        # right side (and any further side) = left description mirrored through x-z
        mirror_sign = np.ones((n_side, 1, 3))
        mirror_sign[1:] = [1.0, -1.0, 1.0]
        point_sign = mirror_sign if scale is None else (
            mirror_sign * np.asarray(scale, dtype=float)[..., None, None, None])
        origins *= point_sign
        tips *= point_sign
        if not rotations:
            return None, origins, tips
        frames = np.stack(np.broadcast_arrays(*rots), axis=-3)
        frames = frames * mirror_sign[..., None] * mirror_sign[..., None, :]
        return frames, origins, tips

    def body_pose(self, q):
        """Body rotation ``(..., 3, 3)`` (body -> world) and position ``(..., 3)`` (m)."""
        q = self._check_q(q)
        return quat_to_matrix(q[..., self.quaternion_slice]), q[..., self.position_slice]

    def points_body(self, q, *, lengths=None, scale=None) -> tuple[np.ndarray, tuple]:
        """Every named point in the body frame ``(..., n_point, 3)`` and the names ``(side, p)``."""
        _, origins, tips = self._chain(q, lengths=lengths, scale=scale, rotations=False)
        return self._points_from_chain(origins, tips, scale), self._point_names

    @cached_property
    def _point_names(self) -> tuple:
        names = [(None, name) for name in self.body_points]
        for side in self.sides:
            for seg in self.segments:
                if seg.base_point:
                    names.append((side, seg.base_point))
                names.append((side, seg.tip_point))
        return tuple(names)

    def _points_from_chain(self, origins, tips, scale) -> np.ndarray:
        """The named points ``(..., n_point, 3)`` (body frame) from :meth:`_chain`'s output."""
        batch = origins.shape[:-3]
        factor = 1.0 if scale is None else np.asarray(scale, dtype=float)[..., None]
        arrays = [np.broadcast_to(np.asarray(xyz) * self.scale * factor, (*batch, 3))
                  for xyz in self.body_points.values()]
        for si in range(len(self.sides)):
            for k, seg in enumerate(self.segments):
                if seg.base_point:
                    arrays.append(origins[..., si, k, :])
                arrays.append(tips[..., si, k, :])
        return np.stack(arrays, axis=-2)

    @cached_property
    def _marker_rows(self) -> np.ndarray:
        _, names = self.points_body(self.neutral())
        lookup = {n: i for i, n in enumerate(names)}
        return np.array([lookup[spec] for spec in self.marker_spec])

    def to_world(self, q, xyz_body):
        """Body-frame points ``(..., n, 3)`` to world coordinates with the body pose of ``q``."""
        R, p = self.body_pose(q)
        return np.matmul(xyz_body, np.swapaxes(R, -1, -2)) + p[..., None, :]

    def marker_positions(self, q, *, lengths=None, scale=None, offsets=None) -> np.ndarray:
        """World positions of the markers ``(..., n_marker, 3)``, metres.

        A marker sits on its skeleton point (a custom marker: on its segment's base, or the
        body frame's origin) moved by its offset (:attr:`marker_offsets`), written in the frame
        of its segment as :meth:`segment_frames` gives it (the body frame for body markers).
        The right side's frames are the mirror images of the left's, so a mirror-symmetric
        pair of offsets differs in the sign of y. Offsets scale with ``scale`` like lengths.

        Parameters
        ----------
        q : (..., n_q) array_like
            Poses; any leading batch axes.
        lengths : (..., n_segment) array_like, optional
            Bone lengths, metres (default :attr:`default_lengths`).
        scale : (...) array_like, optional
            Overall size factor (see :meth:`segment_frames`).
        offsets : (..., n_marker, 3) array_like, optional
            Marker offsets to use instead of :attr:`offsets` (metres, segment frames).
        """
        if self.marker_offsets is None and not self.custom_markers and offsets is None:
            pts, _ = self.points_body(q, lengths=lengths, scale=scale)   # the fast path
            return self.to_world(q, pts[..., self._marker_rows, :])
        return self.to_world(q, self._markers_body(q, lengths=lengths, scale=scale,
                                                   offsets=offsets))

    def _markers_body(self, q, *, lengths=None, scale=None, offsets=None) -> np.ndarray:
        """Markers in the body frame ``(..., n_marker, 3)`` with offsets and custom markers."""
        frames, origins, tips = self._chain(q, lengths=lengths, scale=scale, rotations=True)
        batch = origins.shape[:-3]
        n_seg = len(self.segments)
        named = self._points_from_chain(origins, tips, scale)[..., self._marker_rows, :]
        # a custom marker's anchor is its segment's base (the body frame's origin for the body)
        flat_origins = np.concatenate([origins.reshape(*batch, -1, 3),
                                       np.zeros((*batch, 1, 3))], axis=-2)
        custom = [self.sides.index(side) * n_seg + k if k >= 0 else -1
                  for _, side, k, _ in self.custom_markers]
        anchor = np.concatenate([named, flat_origins[..., custom, :]], axis=-2)
        rot = np.concatenate([frames.reshape(*batch, -1, 3, 3),
                              np.broadcast_to(np.eye(3), (*batch, 1, 3, 3))], axis=-3)
        R = rot[..., self._marker_frame_index, :, :]            # -1: the identity, last
        factor = self.scale if scale is None else (
            self.scale * np.asarray(scale, dtype=float)[..., None, None])
        d = self.offsets if offsets is None else np.asarray(offsets, dtype=float)
        return anchor + np.einsum("...ij,...j->...i", R, d * factor)

    def forward_kinematics(self, q, *, lengths=None, scale=None):
        """World frames of every segment: rotations ``(..., n_side, n_segment, 3, 3)``,
        joint positions and bone tips ``(..., n_side, n_segment, 3)`` (m)."""
        rot, origins, tips = self.segment_frames(q, lengths=lengths, scale=scale)
        R, p = self.body_pose(q)
        Rb = R[..., None, None, :, :]
        pb = p[..., None, None, :]
        world_rot = Rb @ rot
        world_origins = np.einsum("...ij,...j->...i", Rb, origins) + pb
        world_tips = np.einsum("...ij,...j->...i", Rb, tips) + pb
        return world_rot, world_origins, world_tips

    def marker_rotations(self, q, *, scale=None) -> np.ndarray:
        """World rotation ``(..., n_marker, 3, 3)`` of each marker's segment frame (the body
        frame for body markers): the frame its offset is written in, so a marker moves by
        ``R @ d`` for an offset change ``d``. Lengths do not turn frames."""
        rot, _, _ = self.forward_kinematics(q, scale=scale)        # (..., side, seg, 3, 3)
        R_body, _ = self.body_pose(q)
        frames = np.concatenate([rot.reshape(*rot.shape[:-4], -1, 3, 3),
                                 R_body[..., None, :, :]], axis=-3)
        return frames[..., self._marker_frame_index, :, :]         # -1: the body, last

    def joint_angles(self, q) -> np.ndarray:
        """Angles in :attr:`angle_names` order ``(..., n_angle)``, radians: body roll, pitch,
        yaw from the quaternion, then the joint angles as they are in ``q``."""
        q = self._check_q(q)
        return np.concatenate([quat_to_euler(q[..., self.quaternion_slice]),
                               q[..., self.joint_slice]], axis=-1)

    def normalize(self, q) -> np.ndarray:
        """A copy of ``q`` with its body quaternion scaled to unit norm."""
        q = np.array(self._check_q(q), dtype=float)
        q[..., self.quaternion_slice] = quat_normalize(q[..., self.quaternion_slice])
        return q

    # ------------------------------------------------------------------ the animal filmed
    def personalised(self, *, lengths=None, marker_offsets=None) -> ArticulatedModel:
        """This model with another animal's bone lengths and skin-marker offsets.

        Parameters
        ----------
        lengths : (n_segment,) array_like, optional
            Bone lengths in metres (both sides), in :attr:`segment_names` order, as
            :attr:`default_lengths` gives them; default: unchanged.
        marker_offsets : (n_marker, 3) array_like, optional
            Offsets of the markers from their skeleton points, metres, segment frames (see
            :meth:`marker_positions`); default: unchanged.

        Returns
        -------
        ArticulatedModel
            A new frozen model; this one is unchanged.
        """
        segments = self.segments
        if lengths is not None:
            lengths = np.asarray(lengths, dtype=float)
            if lengths.shape != (len(self.segments),) or not np.all(np.isfinite(lengths)) or \
                    not np.all(lengths > 0):
                raise ModelError(f"bone lengths of model {self.name!r} are "
                                 f"{len(self.segments)} positive metres in segment order "
                                 f"{self.segment_names}; got {lengths!r}")
            segments = tuple(replace(seg, length=float(L) / self.scale)
                             for seg, L in zip(self.segments, lengths, strict=True))
        offsets = self.marker_offsets
        if marker_offsets is not None:
            offsets = np.array(marker_offsets, dtype=float)
            if offsets.shape != (self.n_marker, 3) or not np.all(np.isfinite(offsets)):
                raise ModelError(f"marker offsets of model {self.name!r} are finite "
                                 f"({self.n_marker}, 3) metres; got shape {offsets.shape}")
            offsets.setflags(write=False)
        return replace(self, segments=segments, marker_offsets=offsets)

    def with_custom_markers(self, markers) -> ArticulatedModel:
        """This model with markers it lacks, each riding on a segment.

        Parameters
        ----------
        markers : iterable of (name, segment, offset)
            ``segment`` is ``"body"`` or a side and segment name (``"left_radius"``; see
            :attr:`segment_labels`); ``offset`` is the marker's position in that segment's frame
            from the segment's base (the body frame's origin for the body), metres, or None when
            unknown: it then starts at the bone's midpoint (the body's origin) and is left for
            personalisation to estimate.

        Returns
        -------
        ArticulatedModel
            The custom markers follow the model's own in :attr:`marker_names`.
        """
        custom, extra = list(self.custom_markers), []
        labels = self.segment_labels
        for name, segment, offset in markers:
            if name in self.marker_names or name in [c[0] for c in custom]:
                raise ModelError(f"custom marker {name!r}: model {self.name!r} already has a "
                                 "marker of that name; give it another name")
            if segment not in labels:
                raise ModelError(f"custom marker {name!r} is on segment {segment!r}, which "
                                 f"model {self.name!r} does not have; segments are "
                                 f"{', '.join(labels)}")
            index = labels.index(segment) - 1
            side = None if index < 0 else self.sides[index // len(self.segments)]
            k = -1 if index < 0 else index % len(self.segments)
            if offset is None:
                guess = np.zeros(3) if k < 0 else np.array([self.segments[k].length / 2, 0, 0])
            else:
                guess = np.asarray(offset, dtype=float)
                if guess.shape != (3,) or not np.all(np.isfinite(guess)):
                    raise ModelError(f"custom marker {name!r}: offset must be [x, y, z] in "
                                     f"metres, got {offset!r}")
                guess = guess / self.scale
            custom.append((str(name), side, k, offset is not None))
            extra.append(guess)
        offsets = np.concatenate([self.offsets, np.reshape(extra, (-1, 3))])
        offsets.setflags(write=False)
        return replace(self, custom_markers=tuple(custom), marker_offsets=offsets)

    @cached_property
    def offset_given(self) -> np.ndarray:
        """``(n_marker,)`` bool: the marker's position on its segment is known (model file or
        a custom marker with ``offset``), not to be estimated from scratch."""
        return np.array([True] * len(self.marker_spec) + [c[3] for c in self.custom_markers])

    # ------------------------------------------------------------------ mesh
    @cached_property
    def _body_sphere(self):
        """Unit-sphere vertices ``(n, 3)`` and triangles of the body ellipsoid (poles on x)."""
        n_around, n_along = self.body_mesh_resolution
        theta = np.linspace(0, np.pi, n_along + 2)[1:-1]          # from the head to the tail
        phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
        tt, pp = np.meshgrid(theta, phi, indexing="ij")
        ring = np.stack([np.cos(tt), np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp)], -1)
        verts = np.concatenate([[[1.0, 0, 0]], ring.reshape(-1, 3), [[-1.0, 0, 0]]])
        tris = []
        ring_index = np.arange(n_along * n_around).reshape(n_along, n_around) + 1
        nxt = np.roll(ring_index, -1, axis=1)
        tris += list(zip(np.zeros(n_around, int), nxt[0], ring_index[0], strict=True))
        for r in range(n_along - 1):
            a, b = ring_index[r], nxt[r]
            c, d = ring_index[r + 1], nxt[r + 1]
            tris += list(zip(a, b, d, strict=True)) + list(zip(a, d, c, strict=True))
        last = len(verts) - 1
        tris += list(zip(np.full(n_around, last), ring_index[-1], nxt[-1], strict=True))
        return verts, np.array(tris, dtype=int)

    @cached_property
    def _mesh_topology(self):
        _, names = self.points_body(self.neutral())
        lookup = {n: i for i, n in enumerate(names)}
        sphere, sphere_tris = self._body_sphere
        offset = len(names)

        def idx(side, point):
            key = (None, point) if (None, point) in lookup else (side, point)
            if key not in lookup:
                raise ModelError(f"membrane of model {self.name!r} names unknown point {point!r}")
            return lookup[key]

        tris, part = [], []
        for side in self.sides:
            for tri in self.side_triangles:
                tris.append([idx(side, p) for p in tri])
                part.append(2 if "tail" in tri else 1)
        for tri in self.between_triangles:
            tris.append([lookup[(p.split("_", 1)[0], p.split("_", 1)[1])] for p in tri])
            part.append(2)
        tris = np.array(tris, dtype=int).reshape(-1, 3)
        all_tris = np.concatenate([tris, sphere_tris + offset])
        all_part = np.concatenate([np.asarray(part, dtype=int), np.zeros(len(sphere_tris), int)])
        # markers on the body surface are not vertices (-1); joint markers are
        marker_vertex = np.array([lookup[s] if s[0] is not None else -1 for s in self.marker_spec]
                                 + [-1] * len(self.custom_markers), dtype=int)
        return all_tris, all_part, marker_vertex, sphere * self.body_semi_axes * self.scale

    def mesh(self, q, *, lengths=None, scale=None) -> Mesh:
        """Surface mesh of poses ``(..., n_q)``: body ellipsoid, wing and tail membranes.

        Vertices are the skeleton's named points followed by the body ellipsoid's vertices, so
        joint markers are mesh vertices (see :attr:`Mesh.marker_vertex`). Cheap enough to rebuild
        every frame (one FK pass plus a fixed topology).
        """
        tris, part, marker_vertex, body_verts = self._mesh_topology
        pts, _ = self.points_body(q, lengths=lengths, scale=scale)
        factor = 1.0 if scale is None else np.asarray(scale, dtype=float)[..., None, None]
        body = np.broadcast_to(body_verts * factor, (*pts.shape[:-2], *body_verts.shape))
        verts = self.to_world(q, np.concatenate([pts, body], axis=-2))
        return Mesh(vertices=verts, triangles=tris, part=part, marker_vertex=marker_vertex)


# ---------------------------------------------------------------------- loading
def _require(table: dict, key: str, where: str):
    if key not in table:
        raise ModelError(f"{where}: missing field {key!r}")
    return table[key]


def _parse(data: dict, source: str) -> ArticulatedModel:
    head = _require(data, "model", source)
    sides = tuple(head.get("sides", ["left", "right"]))
    if len(sides) != 2 or head.get("mirror_axis", "y") != "y":
        raise ModelError(f"{source}: only two sides mirrored through y are supported, got {sides}")
    body = _require(data, "body", source)
    segments, names = [], []
    for k, raw in enumerate(_require(data, "segment", source)):
        where = f"{source}: segment {k} ({raw.get('name', '?')})"
        name = _require(raw, "name", where)
        parent_name = _require(raw, "parent", where)
        if parent_name == "body":
            parent = -1
            attach = np.asarray(_require(raw, "attach", where), dtype=float)
            if attach.shape != (3,):
                raise ModelError(f"{where}: a body attachment is a point [x, y, z] in metres")
        else:
            if parent_name not in names:
                raise ModelError(f"{where}: parent {parent_name!r} must be defined before it")
            parent = names.index(parent_name)
            attach = raw.get("attach", "tip")
            if attach not in ("tip", "base"):
                raise ModelError(f"{where}: attach must be 'tip', 'base' or a body point")
        dofs = raw.get("dof", [])
        axes = np.array([_require(d, "axis", where) for d in dofs], dtype=float).reshape(-1, 3)
        norms = np.linalg.norm(axes, axis=1)
        if np.any(np.abs(norms - 1) > 1e-9):
            raise ModelError(f"{where}: joint axes must be unit vectors, got norms {norms}")
        limits = np.radians(np.array([d.get("limits", [-180, 180]) for d in dofs],
                                     dtype=float).reshape(-1, 2))
        length = float(_require(raw, "length", where))
        if not length > 0:
            raise ModelError(f"{where}: length must be positive metres, got {length}")
        rest = raw.get("rest", [0.0, 0.0])
        segments.append(Segment(
            name=name, parent=parent, attach=attach, base_point=raw.get("base_point"),
            tip_point=_require(raw, "tip_point", where), length=length,
            rest=_rest_matrix(*rest), axes=axes,
            dof_names=tuple(_require(d, "name", where) for d in dofs), limits=limits))
        names.append(name)
    markers = _require(data, "markers", source)
    spec = tuple((None, m) for m in markers.get("body", [])) + tuple(
        (side, m) for side in sides for m in markers.get("side", []))
    membranes = data.get("membranes", {})
    model = ArticulatedModel(
        name=head.get("name", Path(source).stem), description=head.get("description", ""),
        scale=float(head.get("scale", 1.0)), sides=sides, segments=tuple(segments),
        body_semi_axes=np.asarray(_require(body, "semi_axes", source), dtype=float),
        body_mesh_resolution=tuple(body.get("mesh_resolution", [12, 8])),
        body_points={k: np.asarray(v, dtype=float) for k, v in body.get("points", {}).items()},
        marker_spec=spec,
        side_triangles=tuple(tuple(t) for t in membranes.get("side", [])),
        between_triangles=tuple(tuple(t) for t in membranes.get("between_sides", [])),
        source=source)
    _, point_names = model.points_body(model.neutral())
    missing = [m for m, s in zip(model.marker_names, spec, strict=True) if s not in point_names]
    if missing:
        raise ModelError(f"{source}: markers {missing} are attached to no point of the skeleton")
    model._mesh_topology  # noqa: B018 - validates the membrane names at load time
    return model


def load(name_or_path: str | Path = "bat52") -> ArticulatedModel:
    """Load an articulated model by name (a file shipped in ``batbench/model``) or path.

    Examples
    --------
    >>> model = load("bat52")
    >>> model.n_dof, len(model.dof_names), len(model.marker_names)
    (52, 53, 32)
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.exists():
        text, source = path.read_text(), str(path)
    else:
        try:
            res = resources.files("batbench.model").joinpath(f"{name_or_path}.toml")
            text, source = res.read_text(), f"{name_or_path}.toml"
        except FileNotFoundError:
            shipped = sorted(p.name[:-5] for p in resources.files("batbench.model").iterdir()
                             if p.name.endswith(".toml"))
            raise ModelError(f"no model {name_or_path!r}: give a path to a .toml file or one of "
                             f"{shipped}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{source}: not valid TOML ({exc})") from None
    return _parse(data, source)
