"""Invariants of the articulated model: forward kinematics, mesh, names (issue 2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from batbench.errors import ModelError
from batbench.model import load, rotations

MODEL = load("bat52")

CONTRACT_MARKERS = ["body_front", "body_rear"] + [
    f"{s}_{m}" for s in ("left", "right") for m in (
        "shoulder", "elbow", "wrist", "thumb", "d3_mcp", "d3_pip", "d3_tip", "d4_mcp", "d4_pip",
        "d4_tip", "d5_mcp", "d5_pip", "d5_tip", "knee", "ankle")]


def random_poses(rng, shape):
    """Poses with angles inside the joint limits and random orientation and position."""
    lo, hi = MODEL.limits[7:, 0], MODEL.limits[7:, 1]
    q = np.empty((*shape, MODEL.n_q))
    q[..., :3] = rng.uniform(-2, 2, (*shape, 3))
    quat = rng.normal(size=(*shape, 4))
    q[..., 3:7] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    q[..., 7:] = rng.uniform(lo, hi, (*shape, lo.size))
    return q


def test_contract_names_and_sizes():
    assert MODEL.n_dof == 52
    assert len(MODEL.dof_names) == 53
    assert MODEL.dof_names[:7] == ("body_x", "body_y", "body_z", "body_qw", "body_qx",
                                   "body_qy", "body_qz")
    assert list(MODEL.marker_names) == CONTRACT_MARKERS
    assert len(MODEL.side_dof_names) == 23
    assert len(MODEL.angle_names) == 3 + 46
    assert len(set(MODEL.dof_names)) == 53


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_segment_lengths_preserved(seed):
    q = random_poses(np.random.default_rng(seed), (7,))
    _, origins, tips = MODEL.forward_kinematics(q)
    lengths = np.linalg.norm(tips - origins, axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(MODEL.default_lengths, lengths.shape),
                               rtol=1e-12)
    # a child's joint sits at its parent's tip (or base) in every pose
    for k, seg in enumerate(MODEL.segments):
        if seg.parent >= 0:
            ref = tips if seg.attach == "tip" else origins
            np.testing.assert_allclose(origins[..., k, :], ref[..., seg.parent, :], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_body_markers_rigid(seed):
    names = ["body_front", "body_rear", "left_shoulder", "right_shoulder"]
    idx = [MODEL.marker_names.index(n) for n in names]
    q = random_poses(np.random.default_rng(seed), (9,))
    x = MODEL.marker_positions(q)[:, idx]
    x0 = MODEL.marker_positions(MODEL.neutral())[idx]
    d = np.linalg.norm(x[:, :, None] - x[:, None, :], axis=-1)
    d0 = np.linalg.norm(x0[:, None] - x0[None, :], axis=-1)
    np.testing.assert_allclose(d, np.broadcast_to(d0, d.shape), atol=1e-12)


def test_any_batch_shape_gives_identical_results():
    rng = np.random.default_rng(1)
    q = random_poses(rng, (2, 3, 4))
    full = MODEL.marker_positions(q)
    assert full.shape == (2, 3, 4, 32, 3)
    flat = MODEL.marker_positions(q.reshape(-1, MODEL.n_q)).reshape(full.shape)
    single = np.stack([MODEL.marker_positions(p) for p in q.reshape(-1, MODEL.n_q)])
    np.testing.assert_array_equal(full.reshape(-1, 32, 3), flat.reshape(-1, 32, 3))
    np.testing.assert_allclose(full.reshape(-1, 32, 3), single, rtol=0, atol=1e-15)
    mesh = MODEL.mesh(q)
    assert mesh.vertices.shape[:3] == (2, 3, 4)
    np.testing.assert_allclose(mesh.vertices[1, 2, 3], MODEL.mesh(q[1, 2, 3]).vertices, atol=1e-15)


def test_neutral_pose_is_the_documented_reference_posture():
    """Neutral = wings spread flat in the horizontal plane, mirror-symmetric, head along +x."""
    x = MODEL.marker_positions(MODEL.neutral())
    names = MODEL.marker_names
    left = [i for i, n in enumerate(names) if n.startswith("left_")]
    right = [names.index(names[i].replace("left_", "right_")) for i in left]
    np.testing.assert_allclose(x[right], x[left] * [1, -1, 1], atol=1e-15)
    # the wing bones (all but the thumb, which is pitched down) lie in the shoulder's plane
    shoulder_z = x[names.index("left_shoulder"), 2]
    flat = [names.index(f"left_{m}") for m in ("elbow", "wrist", "d3_mcp", "d3_pip", "d3_tip",
                                                "d4_mcp", "d4_pip", "d4_tip", "d5_mcp", "d5_pip",
                                                "d5_tip")]
    np.testing.assert_allclose(x[flat, 2], shoulder_z, atol=1e-15)
    # elbow = shoulder + humerus length along the rest direction (yaw 101 degrees)
    humerus = MODEL.segments[MODEL.segment_names.index("humerus")]
    yaw = np.radians(101.0)
    expected = x[names.index("left_shoulder")] + humerus.length * np.array(
        [np.cos(yaw), np.sin(yaw), 0])
    np.testing.assert_allclose(x[names.index("left_elbow")], expected, atol=1e-15)
    # the wing tip is the farthest point: half span between 0.18 and 0.26 m for this species
    span = x[:, 1].max()
    assert names[int(np.argmax(x[:, 1]))] == "left_d3_tip"
    assert 0.18 < span < 0.26
    # body axis along x
    front, rear = x[names.index("body_front")], x[names.index("body_rear")]
    assert front[0] > rear[0] and front[1] == rear[1] == 0


def test_sign_conventions():
    names = MODEL.marker_names
    q = MODEL.neutral()
    q_up = q.copy()
    for side in ("left", "right"):
        q_up[MODEL.dof_index(f"{side}_shoulder_elevation")] = 0.5
    x0, x1 = MODEL.marker_positions(q), MODEL.marker_positions(q_up)
    for side in ("left", "right"):
        assert x1[names.index(f"{side}_d3_tip"), 2] > x0[names.index(f"{side}_d3_tip"), 2] + 0.05
    q_fold = q.copy()
    q_fold[MODEL.dof_index("left_elbow_flexion")] = 1.8
    q_fold[MODEL.dof_index("left_wrist_flexion")] = 2.0
    span0 = x0[names.index("left_d3_tip"), 1]
    folded = MODEL.marker_positions(q_fold)
    assert folded[names.index("left_d3_tip"), 1] < 0.7 * span0
    # flexion folds in the wing plane, the right wing stays spread
    assert folded[names.index("left_d3_tip"), 2] == pytest.approx(x0[names.index("left_d3_tip"), 2])
    np.testing.assert_allclose(folded[17:], x0[17:])


def test_body_orientation_and_angles():
    rng = np.random.default_rng(3)
    q = random_poses(rng, (5,))
    R, p = MODEL.body_pose(q)
    ref = Rotation.from_quat(q[:, 3:7], scalar_first=True).as_matrix()
    np.testing.assert_allclose(R, ref, atol=1e-12)
    angles = MODEL.joint_angles(q)
    np.testing.assert_allclose(angles[:, 3:], q[:, 7:])
    rpy = Rotation.from_quat(q[:, 3:7], scalar_first=True).as_euler("ZYX")[:, ::-1]
    np.testing.assert_allclose(angles[:, :3], rpy, atol=1e-9)


def test_rotations_match_scipy():
    rng = np.random.default_rng(4)
    rv = rng.normal(size=(6, 3))
    ref = Rotation.from_rotvec(rv)
    np.testing.assert_allclose(rotations.rotvec_to_matrix(rv), ref.as_matrix(), atol=1e-12)
    quat = rotations.rotvec_to_quat(rv)
    np.testing.assert_allclose(rotations.quat_to_matrix(quat), ref.as_matrix(), atol=1e-12)
    back = rotations.matrix_to_quat(ref.as_matrix())
    np.testing.assert_allclose(np.abs(np.sum(back * quat, axis=-1)), 1, atol=1e-12)
    np.testing.assert_allclose(rotations.matrix_to_rotvec(ref.as_matrix()),
                               Rotation.from_matrix(ref.as_matrix()).as_rotvec(), atol=1e-9)
    a, b = rotations.rotvec_to_quat(rv[:3]), rotations.rotvec_to_quat(rv[3:])
    np.testing.assert_allclose(rotations.quat_to_matrix(rotations.quat_multiply(a, b)),
                               rotations.quat_to_matrix(a) @ rotations.quat_to_matrix(b),
                               atol=1e-12)
    rpy = rng.uniform(-1, 1, (5, 3))
    np.testing.assert_allclose(rotations.quat_to_euler(rotations.euler_to_quat(rpy)), rpy,
                               atol=1e-12)
    np.testing.assert_allclose(rotations.rotvec_to_matrix(np.zeros(3)), np.eye(3))


def test_custom_lengths_and_scale():
    q = MODEL.neutral()
    doubled = MODEL.marker_positions(q, lengths=2 * MODEL.default_lengths)
    base = MODEL.marker_positions(q)
    i, j = MODEL.marker_names.index("left_shoulder"), MODEL.marker_names.index("left_elbow")
    np.testing.assert_allclose(np.linalg.norm(doubled[j] - doubled[i]),
                               2 * np.linalg.norm(base[j] - base[i]))
    # an overall scale multiplies every body-frame distance, batched
    rng = np.random.default_rng(5)
    q = random_poses(rng, (3,))
    s = np.array([0.9, 1.0, 1.2])
    scaled = MODEL.marker_positions(q, scale=s)
    ref = MODEL.marker_positions(q)
    centre = q[:, None, :3]
    np.testing.assert_allclose(scaled - centre, (ref - centre) * s[:, None, None], atol=1e-14)
    mesh = MODEL.mesh(q, scale=s)
    np.testing.assert_allclose(mesh.vertices - centre,
                               (MODEL.mesh(q).vertices - centre) * s[:, None, None], atol=1e-14)


def test_mesh_topology():
    mesh = MODEL.mesh(MODEL.neutral())
    assert mesh.triangles.max() < mesh.vertices.shape[0]
    assert set(np.unique(mesh.part)) == {0, 1, 2}
    for m, v in zip(MODEL.marker_names, mesh.marker_vertex, strict=True):
        if v >= 0:
            np.testing.assert_allclose(mesh.vertices[v],
                                       MODEL.marker_positions(MODEL.neutral())[
                                           MODEL.marker_names.index(m)])
    # wing triangles are not degenerate at the neutral pose
    v = mesh.vertices[mesh.triangles[mesh.part == 1]]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=-1)
    assert area.min() > 1e-6


def test_bad_input_errors(tmp_path):
    with pytest.raises(ModelError, match="53 entries"):
        MODEL.marker_positions(np.zeros(52))
    with pytest.raises(ModelError, match="no dof 'left_pinky'"):
        MODEL.dof_index("left_pinky")
    with pytest.raises(ModelError, match="no model 'bat99'"):
        load("bat99")
    bad = tmp_path / "bad.toml"
    bad.write_text('[model]\nname="x"\n[body]\nsemi_axes=[1,1,1]\n[markers]\nbody=[]\n'
                   '[[segment]]\nname="a"\nparent="nothing"\ntip_point="p"\nlength=1\n')
    with pytest.raises(ModelError, match="parent 'nothing'"):
        load(bad)


def _segment_frame(model, q, label):
    """World rotation (3, 3) and base (3,) of a segment label ('body', 'left_radius')."""
    if label == "body":
        R, p = model.body_pose(q)
        return R, p
    side, name = label.split("_", 1)
    rot, origins, _ = model.forward_kinematics(q)
    si, k = model.sides.index(side), model.segment_names.index(name)
    return rot[si, k], origins[si, k]


def test_marker_offsets_move_markers_in_their_segment_frame():
    """Oracle: each marker = its point + R_segment @ offset, R from forward_kinematics."""
    rng = np.random.default_rng(3)
    q = random_poses(rng, (4,))
    offsets = rng.normal(0, 0.004, (MODEL.n_marker, 3))
    moved = MODEL.personalised(marker_offsets=offsets)
    base, xyz = MODEL.marker_positions(q), moved.marker_positions(q)
    for j, label in enumerate(MODEL.marker_segments):
        for b in range(q.shape[0]):
            R, _ = _segment_frame(MODEL, q[b], label)
            np.testing.assert_allclose(xyz[b, j], base[b, j] + R @ offsets[j], atol=1e-12)
    # batched evaluation equals one pose at a time; the original model is unchanged
    np.testing.assert_allclose(moved.marker_positions(q[2]), xyz[2], atol=1e-14)
    np.testing.assert_array_equal(MODEL.offsets, 0.0)
    # mirror-symmetric offsets (y negated on the right) give a mirror-symmetric animal
    sym = offsets.copy()
    for j, name in enumerate(MODEL.marker_names):
        if name.startswith("right_"):
            sym[j] = offsets[MODEL.marker_names.index("left_" + name[6:])] * [1, -1, 1]
        elif not name.startswith("left_"):
            sym[j, 1] = 0.0
    p = MODEL.personalised(marker_offsets=sym).marker_positions(MODEL.neutral())
    for j, name in enumerate(MODEL.marker_names):
        if name.startswith("left_"):
            np.testing.assert_allclose(p[MODEL.marker_names.index("right_" + name[5:])],
                                       p[j] * [1, -1, 1], atol=1e-12)


def test_personalised_lengths_equal_the_lengths_argument():
    rng = np.random.default_rng(4)
    q = random_poses(rng, (3,))
    lengths = MODEL.default_lengths * rng.uniform(0.9, 1.1, MODEL.default_lengths.size)
    animal = MODEL.personalised(lengths=lengths)
    np.testing.assert_allclose(animal.default_lengths, lengths)
    np.testing.assert_allclose(animal.marker_positions(q),
                               MODEL.marker_positions(q, lengths=lengths), atol=1e-14)
    with pytest.raises(ModelError, match="positive metres"):
        MODEL.personalised(lengths=-lengths)
    with pytest.raises(ModelError, match=r"\(32, 3\)"):
        MODEL.personalised(marker_offsets=np.zeros((31, 3)))


def test_custom_markers_ride_on_their_segment():
    rng = np.random.default_rng(6)
    q = random_poses(rng, (3,))
    model = MODEL.with_custom_markers([("sternum", "body", [0.02, 0.0, -0.014]),
                                       ("forearm_mid", "right_radius", None),
                                       ("shank", "left_tibia", [0.01, 0.002, 0.0])])
    assert model.marker_names[-3:] == ("sternum", "forearm_mid", "shank")
    assert model.offset_given.tolist() == [True] * 33 + [False, True]
    xyz = model.marker_positions(q)
    np.testing.assert_allclose(xyz[:, :32], MODEL.marker_positions(q), atol=1e-14)
    n = MODEL.marker_names
    base = MODEL.marker_positions(q)
    np.testing.assert_allclose(   # an unknown offset starts at the bone's midpoint
        xyz[:, 33], (base[:, n.index("right_elbow")] + base[:, n.index("right_wrist")]) / 2,
        atol=1e-12)
    for b in range(3):
        R, p = _segment_frame(MODEL, q[b], "body")
        np.testing.assert_allclose(xyz[b, 32], p + R @ [0.02, 0.0, -0.014], atol=1e-12)
        R, p = _segment_frame(MODEL, q[b], "left_tibia")
        np.testing.assert_allclose(xyz[b, 34], p + R @ [0.01, 0.002, 0.0], atol=1e-12)
    assert model.mesh(q[0]).marker_vertex.shape == (35,)
    with pytest.raises(ModelError, match="segment 'left_wing'.*segments are body, left_humerus"):
        MODEL.with_custom_markers([("x", "left_wing", None)])
    with pytest.raises(ModelError, match="already has a marker"):
        MODEL.with_custom_markers([("left_wrist", "body", None)])


def test_marker_rotations_are_the_frames_offsets_turn_with():
    """An offset change ``d`` moves every marker by ``R @ d`` (scaled with the model), for
    poses with any leading batch axes."""
    model = load("bat52")
    rng = np.random.default_rng(0)
    q = np.tile(model.neutral(), (3, 2, 1))
    q[..., model.joint_slice] += rng.normal(0.0, 0.3, q[..., model.joint_slice].shape)
    q[..., model.quaternion_slice] = [0.9, 0.1, 0.2, 0.3]
    R = model.marker_rotations(q)
    assert R.shape == (3, 2, model.n_marker, 3, 3)
    d = rng.normal(0.0, 1e-3, (model.n_marker, 3))
    moved = model.marker_positions(q, offsets=model.offsets + d) - model.marker_positions(q)
    np.testing.assert_allclose(moved, np.einsum("...mij,mj->...mi", R, d * model.scale),
                               atol=1e-12)
