"""Regenerate the pictures of the documentation: ``python docs/make_figures.py``.

Writes ``docs/neutral_pose.png``: the bat52 model in its neutral (reference) posture, seen
from above and from ahead, with the contract names of its 32 markers; and
``docs/motion_prior.png``: the bundled sample's least determined joints, filtered in marker mode
with the paper's motion model and with the shipped motion prior, against the truth.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from batbench.io import open_sequence
from batbench.model import load
from batbench.tracker import PosePrior, ProcessNoise, Tracker, TrackerConfig
from batbench.viz import plot_joint_angles, plot_skeleton_view

HERE = Path(__file__).resolve().parent

# in the front view of the flat posture most markers line up: name the ones that stand out
# (thumb and legs below the wing plane, the extremes)
FRONT_LABELS = ("body_front", "left_thumb", "left_knee", "left_ankle", "left_d3_tip",
                "right_shoulder", "right_wrist", "right_d3_tip")


def neutral_pose(path: Path = HERE / "neutral_pose.png") -> Path:
    """Top and front views of ``bat52.neutral()`` with marker names, saved as a PNG."""
    model = load("bat52")
    q = model.neutral()
    fig = Figure(figsize=(11.0, 7.0), layout="constrained")
    top, front = fig.subplots(2, 1, height_ratios=[2.4, 1.0])
    plot_skeleton_view(model, q, view="top", ax=top, labels=True, label_fontsize=7.5)
    plot_skeleton_view(model, q, view="front", ax=front, labels=FRONT_LABELS,
                       label_fontsize=7.5)
    fig.suptitle(f"{model.name} neutral posture: wings spread flat, identity orientation "
                 f"({model.n_dof} DOF, {model.n_marker} markers; left side blue, right "
                 "vermillion)\nworld axes = body axes here: x forward (head), y to the bat's "
                 "left, z dorsal (up); millimetres", fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def motion_prior(path: Path = HERE / "motion_prior.png") -> Path:
    """Hip rotation and knee flexion of the sample, paper's model against the shipped prior."""
    seq = open_sequence(HERE.parent / "data_samples" / "sample_flight")
    independent = replace(ProcessNoise.for_model("bat52"), correlation=())
    variants = {"paper's model (constant velocity, independent noise)":
                TrackerConfig(pose_prior=PosePrior(), process_noise=independent),
                "shipped motion prior (pose prior, within-limb correlation)": TrackerConfig()}
    angles = ["right_hip_rotation", "left_hip_rotation", "right_knee_flexion"]
    fig = Figure(figsize=(11.0, 6.2), layout="constrained")
    rows = fig.subfigures(len(variants), 1)
    columns = []
    for row, (label, config) in zip(rows, variants.items(), strict=True):
        tracker = Tracker(seq, config=config)
        tracker.initialize()
        tracker.run(progress=False)
        axes = row.subplots(1, len(angles), sharex=True)
        plot_joint_angles(tracker.ds, angles, truth=seq.truth, axes=axes)
        err = tracker.ds.joint_angle.sel(angle=angles) - seq.truth.joint_angle.sel(angle=angles)
        for ax, name in zip(axes, angles, strict=True):
            rms = float(np.sqrt((err.sel(angle=name) ** 2).mean()))
            ax.set_title(f"{ax.get_title()}: RMS {rms:.2f}°", fontsize=10)
            ax.set_xlabel("time (ms)")
        axes[0].set_ylabel("angle (°)")
        row.suptitle(label, fontsize=11)
        columns.append(axes)
    for column in zip(*columns, strict=True):         # one scale per joint, to compare rows
        low = min(ax.get_ylim()[0] for ax in column)
        high = max(ax.get_ylim()[1] for ax in column)
        for ax in column:
            ax.set_ylim(low, high)
    fig.savefig(path, dpi=100)
    return path


if __name__ == "__main__":
    print(neutral_pose())
    print(motion_prior())
