"""Personalisation: the filmed animal's bones and marker offsets from its recording (issue 11).

Synthetic truth: the bundled sample's true poses drawn with ANOTHER animal (bones and skin
markers off the model's), observed with 0.5 px noise; the estimate must find that animal
within its own stated uncertainty, and the overlay file must carry it to another flight.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import batbench
from batbench.errors import ModelError
from batbench.io import read_animal, write_animal
from batbench.model import load
from batbench.tracker import PosePrior, Tracker
from batbench.tracker.personalise import PersonalisationError, personalise

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"
MODEL = load("bat52")


def _prior():
    mean, std, _ = PosePrior.for_model("bat52").arrays(MODEL.joint_names)
    return np.where(np.isfinite(mean), mean, 0.0), np.where(np.isfinite(std), std, 1.0)


@pytest.fixture(scope="module")
def mismatched():
    seq = batbench.io.open_sequence(SAMPLE)
    rng = np.random.default_rng(21)
    lengths = MODEL.default_lengths * (1 + 0.06 * rng.normal(size=len(MODEL.segments)))
    offsets = rng.normal(0, 0.002, (MODEL.n_marker, 3))
    animal = MODEL.personalised(lengths=lengths, marker_offsets=offsets)
    q = seq.truth.q.values[::4]                                    # 60 frames
    uv = seq.rig.project(animal.marker_positions(q)) + rng.normal(0, 0.5, (len(q), 4, 32, 2))
    seen = seq.truth.visible.values[::4].astype(bool)
    uv[~seen] = np.nan
    sigma = np.where(seen, 1.0, np.nan)
    mean, std = _prior()
    p = personalise(MODEL, seq.rig, uv, sigma, joint_prior_mean=mean, joint_prior_std=std,
                    max_frames=30)
    return seq, animal, q, uv, p


def test_estimates_the_true_animal_within_its_uncertainty(mismatched):
    seq, animal, q, uv, p = mismatched
    z_len = (p.lengths - animal.default_lengths) / p.lengths_std
    assert np.mean(np.abs(z_len) < 3) >= 0.85, z_len
    z_off = (p.offsets - animal.offsets) / p.offsets_std
    assert np.mean(np.abs(z_off) < 3) >= 0.9
    # the noise each camera sees about the fitted animal is the 0.5 px that was added
    np.testing.assert_allclose(p.camera_sigma_px, 0.5, rtol=0.15)
    # the personalised model explains the markers better than the model file
    truth = animal.marker_positions(q)
    before = np.median(np.linalg.norm(MODEL.marker_positions(p.poses) - truth[
        np.searchsorted(np.arange(len(q)), p.frames)], axis=-1))
    after = np.median(np.linalg.norm(p.model.marker_positions(p.poses) - truth[p.frames],
                                     axis=-1))
    assert after < 0.5 * before
    assert set(p.determined) >= {"humerus", "radius"}


def test_few_markers_noise_is_the_noise_added(mismatched):
    """One wing's landmarks, an ankle and two body markers (a lab's kind of set): most of a
    frame's 45 joints are held by the prior, not fitted to the points, so they must not count
    as fitted parameters in the noise estimate (they once made it 70 times too large)."""
    seq, animal, q, _, _ = mismatched
    names = ["right_shoulder", "right_elbow", "right_wrist", "right_d3_tip", "right_d5_tip",
             "right_ankle", "body_front", "body_rear"]
    keep = [MODEL.marker_names.index(n) for n in names]
    rng = np.random.default_rng(5)
    uv = seq.rig.project(animal.marker_positions(q)) + rng.normal(0, 1.0, (len(q), 4, 32, 2))
    present = np.zeros(MODEL.n_marker, bool)
    present[keep] = True
    seen = seq.truth.visible.values[::4].astype(bool) & present
    uv[~seen] = np.nan
    mean, std = _prior()
    p = personalise(MODEL, seq.rig, uv, np.where(seen, 1.0, np.nan), joint_prior_mean=mean,
                    joint_prior_std=std, max_frames=30, available=present)
    np.testing.assert_allclose(p.camera_sigma_px, 1.0, rtol=0.2)


def test_animal_file_round_trip_and_reuse(mismatched, tmp_path):
    seq, animal, q, uv, p = mismatched
    path = write_animal(tmp_path / "bat.animal.toml", p.model, lengths_std=p.lengths_std,
                        offsets_std=p.offsets_std, note="test")
    again = read_animal(path, MODEL)
    np.testing.assert_allclose(again.marker_positions(q[:3]), p.model.marker_positions(q[:3]),
                               atol=1e-12)
    tracker = Tracker(seq, animal=path)
    np.testing.assert_allclose(tracker.ds["segment_length"].values, p.lengths, rtol=1e-12)
    assert tracker.ds.attrs["personalised"] == 0          # reused, not estimated here
    tracker = Tracker(seq, animal=p)
    np.testing.assert_allclose(tracker.ds["segment_length_std"].values, p.lengths_std)
    assert tracker.ds["marker_offset"].attrs["units"] == "m"
    with pytest.raises(ModelError, match="overlays model 'bat52'.*uses model 'bird_wing'"):
        read_animal(path, load("bird_wing"))
    (tmp_path / "x.toml").write_text('[model]\nname = "bat52"\n')
    with pytest.raises(ModelError, match="not a batbench animal file"):
        read_animal(tmp_path / "x.toml", MODEL)


def test_too_few_frames_is_a_named_error(mismatched):
    seq, animal, q, uv, p = mismatched
    mean, std = _prior()
    with pytest.raises(PersonalisationError, match="needs 10 frames.*has 5"):
        personalise(MODEL, seq.rig, uv[:5], np.ones(uv[:5].shape[:3]), joint_prior_mean=mean,
                    joint_prior_std=std)


def test_offset_jacobian_columns_equal_finite_differences():
    """The bundle adjustment's exact offset columns (a marker is affine in its own offset)
    against forward differences of its residuals, with views missing and a size off 1."""
    from batbench.tracker.personalise import _Problem

    seq = batbench.io.open_sequence(SAMPLE)
    rng = np.random.default_rng(1)
    animal = MODEL.personalised(marker_offsets=rng.normal(0, 0.002, (MODEL.n_marker, 3)))
    q = seq.truth.q.values[:4]
    uv = seq.rig.project(animal.marker_positions(q)) + rng.normal(0, 0.5, (4, 4, 32, 2))
    uv[rng.random(uv.shape[:3]) < 0.2] = np.nan
    free = np.flatnonzero(rng.random(MODEL.n_marker) < 0.7)        # a recording lacks some
    prob = _Problem(animal, seq.rig, uv, np.full(uv.shape[:3], 0.8), q, 1.03, free)
    P = np.concatenate([q[:, :3], np.zeros((4, 3)), q[:, 7:]], 1)
    g = rng.normal(0, 0.01, 1 + len(MODEL.segments) + 3 * free.size)
    r0 = prob.whitened(P, g)
    _, Jg = prob.jacobians(P, g, r0)
    step = 1e-6
    probes = np.repeat(g[None], g.size, 0) + step * np.eye(g.size)
    fd = ((prob.whitened(np.broadcast_to(P, (g.size, *P.shape)), probes) - r0).reshape(
        g.size, 4, -1) / step).transpose(1, 2, 0)
    n_fd = 1 + len(MODEL.segments)
    scale = np.abs(fd[..., n_fd:]).max()
    assert np.abs(Jg[..., n_fd:] - fd[..., n_fd:]).max() < 1e-5 * scale
    np.testing.assert_array_equal(Jg[..., :n_fd], fd[..., :n_fd])


def test_what_no_data_sees_keeps_its_prior(mismatched):
    """A marker the recording has but never observed is held by its prior alone: its offset's
    sd is the prior's, exactly (the data's variance factor must not scale the priors), and a
    bone that ends in a marker and carries nothing else (a digit tip, the thumb, the tibia) is
    never 'determined': its length trades exactly with that marker's along-bone offset, so its
    sd cannot fall below the two priors' split of their sum."""
    seq, animal, q, uv, p = mismatched
    uv = uv.copy()
    j = MODEL.marker_names.index("left_thumb")
    uv[:, :, j] = np.nan
    mean, std = _prior()
    p2 = personalise(MODEL, seq.rig, uv, np.ones(uv.shape[:3]), joint_prior_mean=mean,
                     joint_prior_std=std, max_frames=30, available=np.ones(MODEL.n_marker, bool))
    scale = p2.model.scale / MODEL.scale
    np.testing.assert_allclose(p2.offsets_std[j], 0.003 * scale, rtol=1e-3)
    tips = {"thumb", "d3_phalanx2", "d4_phalanx2", "d5_phalanx2", "tibia"}
    assert not tips & set(p.determined)
    assert {"humerus", "radius", "d3_metacarpal"} <= set(p.determined)
    for name in tips:
        i = MODEL.segment_names.index(name)
        rel_d = 0.003 / np.sqrt(2) / MODEL.default_lengths[i]      # both sides' tip markers
        floor = 0.15 * rel_d / np.hypot(0.15, rel_d)
        assert p.lengths_std[i] / p.lengths[i] > 0.95 * floor, name


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("segment, joint, marker", [
    ("tibia", "knee_flexion", "ankle"), ("d3_phalanx2", "d3_pip_flexion", "d3_tip")])
def test_a_tip_markers_bending_offset_is_a_constant_hinge_angle(side, segment, joint, marker):
    """Why no recording tells a hinge's constant part at a bone that ends in a marker: moving
    that marker in its bone's bending plane is the same, in every pose, as turning the hinge
    by a constant angle (and changing the bone's length). Every marker lands on the same
    point in every frame, so personalisation's prior on the offset is all that splits them;
    with 3 mm offsets on bat52's 24 mm tibia that is about 7 degrees of knee (README,
    "What a recording can tell about the animal")."""
    from batbench.model.rotations import axis_angle_to_matrix

    model = load("bat52")
    rng = np.random.default_rng(5)
    seg = model.segment_names.index(segment)
    hinge = model.segments[seg].axes[0]
    length = model.default_lengths[seg] * model.scale
    m = model.marker_names.index(f"{side}_{marker}")
    offsets = np.zeros((model.n_marker, 3))
    offsets[m] = [0.001, 0.0, -0.002]
    delta = np.radians(6.0)
    moved = offsets.copy()
    bone = np.array([length, 0.0, 0.0])
    moved[m] = axis_angle_to_matrix(hinge, -delta) @ (bone + offsets[m]) - bone
    q = np.zeros((20, model.n_q))
    q[:, model.quaternion_slice] = [1.0, 0.0, 0.0, 0.0]        # scalar first
    q[:, model.joint_slice] = np.radians(rng.uniform(-15, 15, (20, model.n_q - 7)))
    turned = q.copy()
    turned[:, model.dof_names.index(f"{side}_{joint}")] += delta
    np.testing.assert_allclose(model.marker_positions(turned, offsets=moved),
                               model.marker_positions(q, offsets=offsets), atol=1e-12)
    # the offset moved in the plane only, and by a millimetre or more: a real difference
    assert abs(moved[m] @ hinge - offsets[m] @ hinge) < 1e-12
    assert np.linalg.norm(moved[m] - offsets[m]) > 1e-3


def test_hinge_floor_reads_the_turn_a_bending_offset_stands_for(benchmarks):
    """``marker_accuracy.hinge_floor`` on a true animal whose left ankle sits where a 6 degree
    turn of the knee would put it (the construction of the test above): an estimator keeping
    the offset at zero reads the knee 6 degrees low there, and exactly right elsewhere."""
    import xarray as xr

    from batbench.model.rotations import axis_angle_to_matrix

    ma = benchmarks("marker_accuracy")
    model = load("bat52")
    seg = model.segment_names.index("tibia")
    lengths = model.default_lengths * model.scale
    offsets = np.zeros((model.n_marker, 3))
    bone = np.array([lengths[seg], 0.0, 0.0])
    offsets[model.marker_names.index("left_ankle")] = (
        axis_angle_to_matrix(model.segments[seg].axes[0], -np.radians(6.0)) @ bone - bone)
    truth = xr.Dataset({
        "segment_length": ("segment", lengths),
        "marker_offset": (("marker", "xyz_axis"), offsets)},
        coords={"segment": list(model.segment_names), "marker": list(model.marker_names)})
    floor = ma.hinge_floor(truth)
    assert set(floor) == {f"{s}_{j}" for s in ("left", "right")
                          for j in ("knee_flexion", "d3_pip_flexion", "d4_pip_flexion",
                                    "d5_pip_flexion")}
    assert floor.pop("left_knee_flexion") == pytest.approx(-6.0, abs=1e-9)
    assert np.allclose(list(floor.values()), 0.0)


@pytest.fixture(scope="module")
def miscalibrated(mismatched):
    """The mismatched recording, its calibration written 1.5 px RMS off the rig that rendered
    it (rotations, translations, focal lengths, principal points, as real calibrations err)."""
    from batbench.sim.rig import perturb_rig

    seq, animal, q, uv, _ = mismatched
    points = animal.marker_positions(q)
    given = perturb_rig(seq.rig, points, 1.5, rng=3)
    mean, std = _prior()
    fits = {refine: personalise(MODEL, given.rig, uv, np.where(np.isfinite(uv[..., 0]), 1.0,
                                                                np.nan),
                                joint_prior_mean=mean, joint_prior_std=std, max_frames=30,
                                refine_cameras=refine)
            for refine in (False, True)}
    return seq, points, given, fits


def test_refines_a_calibration_that_is_off(miscalibrated):
    """Refined, the cameras image the animal where the rig that rendered does, and each
    camera's noise is the 0.5 px that was added; not refined, the calibration's error passes
    for noise of the worse cameras."""
    seq, points, given, fits = miscalibrated
    kept, refined = fits[False], fits[True]
    assert kept.rig is None and kept.camera_shift_px is None
    true_uv = seq.rig.project(points)

    def rms(rig):
        return float(np.sqrt(np.mean(np.sum((rig.project(points) - true_uv) ** 2, -1))))

    assert rms(given.rig) == pytest.approx(1.5, rel=1e-6)
    assert rms(refined.rig) < 0.5 * rms(given.rig)
    np.testing.assert_allclose(refined.camera_sigma_px, 0.5, rtol=0.2)
    assert kept.camera_sigma_px.max() > 0.8
    # what the refinement moved is what was wrong, camera by camera
    wrong = np.sqrt(np.mean(np.sum((given.rig.project(points) - true_uv) ** 2, -1), axis=(0, 2)))
    assert np.corrcoef(refined.camera_shift_px, wrong)[0, 1] > 0.8
    # the rig keeps the lab's world frame: the cameras' centres come nearer the true ones
    off = np.linalg.norm(given.rig.centers - seq.rig.centers, axis=-1)
    moved = np.linalg.norm(refined.rig.centers - seq.rig.centers, axis=-1)
    assert np.mean(moved) < np.mean(off), (moved, off)


def test_refining_a_right_calibration_costs_nothing(mismatched):
    """Refining the rig that rendered leaves the fit as good as without (each camera's noise,
    the markers' 3D error against the true animal). The cameras do move, by up to half a
    pixel of the animal's image on this short flight: the data barely tell some of their
    corrections from the animal's poses; what matters is that nothing gets worse."""
    seq, animal, q, uv, kept = mismatched
    mean, std = _prior()
    p = personalise(MODEL, seq.rig, uv, np.where(np.isfinite(uv[..., 0]), 1.0, np.nan),
                    joint_prior_mean=mean, joint_prior_std=std, max_frames=30,
                    refine_cameras=True)
    np.testing.assert_allclose(p.camera_sigma_px, kept.camera_sigma_px, rtol=0.03)
    truth = animal.marker_positions(q)

    def error(fit):
        return np.median(np.linalg.norm(fit.model.marker_positions(fit.poses)
                                        - truth[fit.frames], axis=-1))

    assert error(p) <= 1.1 * error(kept) + 5e-5
    assert p.camera_shift_px.max() < 0.6
