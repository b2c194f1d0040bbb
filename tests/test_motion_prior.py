"""The motion prior: mean-reverting joints, correlated acceleration noise, the pose prior.

Oracles: the closed forms of the constant-velocity/acceleration discretisation and of the
critically damped oscillator, its stationary moments, and estimators run on samples of known
law.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from batbench.errors import InputError
from batbench.filtering import LinearTransition
from batbench.io import open_sequence
from batbench.model import load
from batbench.tracker import (
    PosePrior,
    ProcessNoise,
    StateLayout,
    Tracker,
    TrackerConfig,
    estimate_noise_correlation,
    estimate_pose_prior,
)
from batbench.tracker.dynamics import (
    _discretize,
    chol_process_noise,
    reversion_frequency,
    transition_matrix,
)

MODEL = load("bat52")
SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"


@pytest.mark.parametrize("order", [1, 2])
def test_van_loan_discretisation_equals_the_closed_forms(order):
    layout = StateLayout(3, order=order, has_scale=True)
    dt, s = 1e-3, np.array([2.0, 50.0, 300.0])
    F, Q = _discretize(layout, dt, s, 1e-4, None, None)
    np.testing.assert_allclose(F, transition_matrix(layout, dt), rtol=0, atol=1e-13)
    L = chol_process_noise(layout, dt, s, 1e-4)
    np.testing.assert_allclose(Q, L @ L.T, rtol=1e-9, atol=1e-22)


def test_critically_damped_joint_matches_its_closed_form_and_stationary_law():
    layout = StateLayout(1, order=1, has_scale=False)
    s, w, dt = 30.0, 25.0, 1e-3
    F = transition_matrix(layout, dt, reversion=[w])
    exact = np.exp(-w * dt) * np.array([[1 + w * dt, dt], [-w**2 * dt, 1 - w * dt]])
    np.testing.assert_allclose(F, exact, rtol=1e-12)
    # the noise of a step is what keeps the stationary law stationary: Q = P - F P F^T
    for w_, h in ((w, dt), (w, 0.05), (reversion_frequency(s, np.radians(5.0)), dt)):
        P = np.diag([s**2 / (4 * w_**3), s**2 / (4 * w_)])
        F = transition_matrix(layout, h, reversion=[w_])
        L = chol_process_noise(layout, h, [s], reversion=[w_])
        np.testing.assert_allclose(L @ L.T, P - F @ P @ F.T, rtol=1e-7, atol=1e-14 * P.max())
    sd = np.radians(5.0)
    w2 = reversion_frequency(s, sd)
    assert s**2 / (4 * w2**3) == pytest.approx(sd**2, rel=1e-12)


def test_correlated_noise_has_the_kronecker_structure():
    """Constant velocity, correlation C: cov(q_i, q_j) = s_i s_j C_ij dt^3 / 3, and so on."""
    layout = StateLayout(2, order=1, has_scale=False)
    dt, s, r = 1e-3, np.array([40.0, 90.0]), 0.6
    C = np.array([[1.0, r], [r, 1.0]])
    L = chol_process_noise(layout, dt, s, correlation=C)
    block = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    expected = np.zeros((4, 4))
    idx = {("q", 0): 0, ("q", 1): 1, ("v", 0): 2, ("v", 1): 3}    # the layout's order
    for (ka, i), ra in idx.items():
        for (kb, j), rb in idx.items():
            expected[ra, rb] = s[i] * s[j] * C[i, j] * block["qv".index(ka), "qv".index(kb)]
    np.testing.assert_allclose(L @ L.T, expected, rtol=1e-9)


def test_bad_dynamics_inputs_are_errors():
    layout = StateLayout(2, order=2, has_scale=False)
    with pytest.raises(InputError, match="constant-velocity model only"):
        transition_matrix(layout, 1e-3, reversion=[1.0, 0.0])
    cv = StateLayout(2, order=1, has_scale=False)
    with pytest.raises(InputError, match="one finite frequency"):
        transition_matrix(cv, 1e-3, reversion=[1.0])
    with pytest.raises(InputError, match="not positive definite"):
        chol_process_noise(cv, 1e-3, [1.0, 1.0], correlation=[[1.0, 1.2], [1.2, 1.0]])
    with pytest.raises(InputError, match="unit diagonal"):
        chol_process_noise(cv, 1e-3, [1.0, 1.0], correlation=[[2.0, 0.0], [0.0, 1.0]])


def test_pose_prior_estimate_recovers_mean_spread_and_rate():
    fps, n = 1000.0, 20000
    t = np.arange(n) / fps
    amp, freq = np.radians(10.0), 10.0
    q = np.zeros((n, MODEL.n_q))
    q[:, 3] = 1.0
    i = MODEL.dof_index("left_knee_flexion")
    q[:, i] = np.radians(20.0) + amp * np.sin(2 * np.pi * freq * t)
    prior = estimate_pose_prior([q], MODEL.dof_names, fps, margin=2.0, floor_deg=3.0)
    mean, std, rate = prior["left_knee_flexion"]
    assert mean == pytest.approx(20.0, abs=1e-3)
    assert std == pytest.approx(2 * 10.0 / np.sqrt(2), rel=1e-3)
    assert rate == pytest.approx(2 * np.degrees(amp) * 2 * np.pi * freq / np.sqrt(2), rel=1e-3)
    assert prior["left_hip_rotation"][1] == 3.0     # the floor, for a joint that does not move


def test_noise_correlation_estimate_recovers_a_known_correlation():
    """Second differences with correlation 0.8 within a leg, none with the wing: pooled sides."""
    rng = np.random.default_rng(4)
    n, r = 40000, 0.8
    names = MODEL.dof_names
    d2 = rng.normal(size=(n, MODEL.n_q))
    for side in ("left", "right"):
        a, b = names.index(f"{side}_hip_flexion"), names.index(f"{side}_knee_flexion")
        d2[:, b] = r * d2[:, a] + np.sqrt(1 - r**2) * d2[:, b]
    q = np.cumsum(np.cumsum(d2, axis=0), axis=0)
    pairs = {(a, b): v for a, b, v in estimate_noise_correlation([q], names, shrinkage=0.25)}
    assert pairs[("hip_flexion", "knee_flexion")] == pytest.approx(0.75 * r, abs=0.01)
    assert abs(pairs[("hip_flexion", "hip_rotation")]) < 0.02
    assert not any("shoulder" in a and "knee" in b for a, b in pairs)   # never across limbs
    assert not any(a.startswith("body") for a, _ in pairs)
    with pytest.raises(InputError, match="shrinkage"):
        estimate_noise_correlation([q], names, shrinkage=0.0)


def test_correlation_matrix_and_pose_prior_name_what_is_wrong():
    names = MODEL.dof_names
    noise = ProcessNoise(correlation=(("hip_flexion", "knee_flexion", 0.5),
                                      ("left_elbow_flexion", "left_wrist_flexion", -0.2)))
    C = noise.correlation_matrix(names)
    for side in ("left", "right"):
        i, j = names.index(f"{side}_hip_flexion"), names.index(f"{side}_knee_flexion")
        assert C[i, j] == C[j, i] == 0.5
    i, j = names.index("left_elbow_flexion"), names.index("left_wrist_flexion")
    assert C[i, j] == C[j, i] == -0.2
    k = names.index("right_elbow_flexion")
    assert C[k, names.index("right_wrist_flexion")] == 0.0
    assert np.count_nonzero(C - np.eye(len(names))) == 6
    with pytest.raises(InputError, match="hip_flexion with tail_wag"):
        ProcessNoise(correlation=(("hip_flexion", "tail_wag", 0.1),)).correlation_matrix(names)
    with pytest.raises(InputError, match=r"must lie in \(-1, 1\)"):
        ProcessNoise(correlation=(("hip_flexion", "knee_flexion", 1.0),)).correlation_matrix(
            names)
    with pytest.raises(InputError, match="tail_wag"):
        PosePrior((("tail_wag", 0.0, 5.0, 100.0),)).arrays(MODEL.joint_names)
    with pytest.raises(InputError, match="positive spreads"):
        PosePrior((("hip_rotation", 0.0, -5.0, 100.0),))
    mean, std, rate = PosePrior((("hip_rotation", 4.0, 5.0, 100.0),)).arrays(MODEL.joint_names)
    both = [MODEL.joint_names.index(f"{s}_hip_rotation") for s in ("left", "right")]
    np.testing.assert_allclose(np.degrees(mean[both]), 4.0)
    np.testing.assert_allclose(np.degrees(rate[both]), 100.0)
    assert np.isnan(std).sum() == len(MODEL.joint_names) - 2


def test_shipped_prior_is_used_recorded_and_can_be_switched_off():
    rig_seq = open_sequence(SAMPLE)
    tracker = Tracker(rig_seq)
    shipped = PosePrior.for_model("bat52")
    assert tracker.config.pose_prior == shipped and len(shipped.per_dof) == 23
    assert TrackerConfig.from_toml(tracker.config.to_toml()) == tracker.config
    noise = tracker.config.process_noise
    assert len(noise.correlation) > 0
    # the paper's model: no prior, independent noise -> constant velocity, closed-form noise
    paper = Tracker(rig_seq, config=TrackerConfig(
        pose_prior=PosePrior(), process_noise=replace(noise, correlation=())))
    assert isinstance(paper.transition, LinearTransition) and paper.transition.offset is None
    np.testing.assert_array_equal(paper.transition.matrix,
                                  transition_matrix(paper.layout, paper.dt))
    sig = [noise.for_dof(n) for n in MODEL.dof_names]
    np.testing.assert_allclose(paper.chol_process_noise,
                               chol_process_noise(paper.layout, paper.dt, sig, noise.scale))
    # the prior's pull: a state at the typical posture with zero rates stays there
    m = np.zeros(tracker.layout.n_state)
    mean, _, _ = shipped.arrays(MODEL.joint_names)
    m[7:MODEL.n_q] = mean
    m[3] = 1.0
    np.testing.assert_allclose(tracker.transition(m)[7:MODEL.n_q], mean, atol=1e-15)
    with pytest.raises(InputError, match="does not have"):
        Tracker(rig_seq, config=TrackerConfig(pose_prior=PosePrior(
            (("tail_wag", 0.0, 5.0, 100.0),))))
