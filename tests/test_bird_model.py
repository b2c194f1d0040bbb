"""The bird-wing model: another animal is another file (batbench/model/bird_wing.toml).

Invariants of the parsed file, checked through the same forward kinematics bat52 uses: names,
default lengths, mirror symmetry of the two sides, rigid bones, markers on the bone ends.
"""

from __future__ import annotations

import numpy as np
import pytest

from batbench.model import load
from batbench.model.rotations import quat_normalize


@pytest.fixture(scope="module")
def bird():
    return load("bird_wing")


def random_poses(model, n, rng):
    """Poses inside the joint limits with a random body pose, ``(n, n_q)``."""
    q = np.tile(model.neutral(), (n, 1))
    q[:, :3] = rng.normal(scale=0.2, size=(n, 3))
    q[:, 3:7] = quat_normalize(rng.normal(size=(n, 4)))
    lo, hi = model.limits[7:].T
    q[:, 7:] = rng.uniform(lo, hi, size=(n, len(lo)))
    return q


def test_names_and_sizes(bird):
    assert bird.name == "bird_wing"
    assert bird.segment_names == ("humerus", "forearm", "manus")
    assert bird.side_dof_names == ("shoulder_elevation", "shoulder_protraction",
                                   "shoulder_pronation", "elbow_flexion", "wrist_flexion",
                                   "wrist_abduction")
    assert bird.n_dof == 18 and bird.n_q == 19
    assert bird.marker_names == tuple(f"{s}_{p}" for s in ("left", "right")
                                      for p in ("shoulder", "elbow", "wrist", "manus_tip"))
    assert bird.segment_labels == ("body", "left_humerus", "left_forearm", "left_manus",
                                   "right_humerus", "right_forearm", "right_manus")
    # starling-sized bones, metres (the file cites the figures)
    np.testing.assert_allclose(bird.default_lengths, [0.027, 0.033, 0.035])


def test_bones_are_rigid_and_markers_sit_on_their_ends(bird):
    q = random_poses(bird, 50, np.random.default_rng(0))
    _, origins, tips = bird.forward_kinematics(q)                   # (50, side, seg, 3)
    np.testing.assert_allclose(np.linalg.norm(tips - origins, axis=-1),
                               np.broadcast_to(bird.default_lengths, (50, 2, 3)), atol=1e-12)
    # the chain is connected: each bone starts where its parent ends
    np.testing.assert_allclose(origins[..., 1:, :], tips[..., :-1, :], atol=1e-12)
    xyz = bird.marker_positions(q).reshape(50, 2, 4, 3)             # shoulder, elbow, wrist, tip
    np.testing.assert_allclose(xyz[:, :, 0], origins[:, :, 0], atol=1e-12)
    np.testing.assert_allclose(xyz[:, :, 1:], tips, atol=1e-12)


def test_sides_are_mirror_images(bird):
    rng = np.random.default_rng(1)
    q = random_poses(bird, 20, rng)
    n_side = len(bird.side_dof_names)
    q[:, 7 + n_side:] = q[:, 7:7 + n_side]                          # equal angles both sides
    q[:, :7] = bird.neutral()[:7]                                   # body frame = world
    xyz = bird.marker_positions(q).reshape(20, 2, 4, 3)
    np.testing.assert_allclose(xyz[:, 1], xyz[:, 0] * [1.0, -1.0, 1.0], atol=1e-12)
    # the neutral pose spreads the wings: left wing at +y, reaching beyond the trunk
    neutral = bird.marker_positions(bird.neutral())
    assert neutral[0, 1] > 0 and np.all(neutral[1:4, 1] > neutral[0, 1])
    assert neutral[3, 1] > 0.09                                     # half-span of the skeleton


def test_scale_and_personalised_lengths(bird):
    q = random_poses(bird, 5, np.random.default_rng(2))
    np.testing.assert_allclose(bird.marker_positions(q, scale=np.full(5, 1.1)) - q[:, None, :3],
                               1.1 * (bird.marker_positions(q) - q[:, None, :3]), atol=1e-12)
    other = bird.personalised(lengths=[0.025, 0.034, 0.030])
    _, origins, tips = other.forward_kinematics(q)
    np.testing.assert_allclose(np.linalg.norm(tips - origins, axis=-1)[0, 0],
                               [0.025, 0.034, 0.030], atol=1e-12)


def test_custom_marker_and_mesh_without_membranes(bird):
    # a trunk landmark a lab might add, on the body: the same marker-map mechanism as bat52's
    with_sternum = bird.with_custom_markers([("sternum", "body", [0.03, 0.0, -0.015])])
    assert with_sternum.marker_names[-1] == "sternum"
    np.testing.assert_allclose(with_sternum.marker_positions(with_sternum.neutral())[-1],
                               [0.03, 0.0, -0.015])
    mesh = bird.mesh(bird.neutral())               # no membranes: the trunk ellipsoid alone
    assert mesh.triangles.shape[1] == 3 and len(mesh.triangles) == len(mesh.part)
    assert np.all(mesh.part == 0)
    assert np.all(mesh.marker_vertex >= 0)         # every marker is a skeleton point
