"""Regenerate the pictures of the documentation: ``python docs/make_figures.py``.

Writes ``docs/neutral_pose.png``: the bat52 model in its neutral (reference) posture, seen
from above and from ahead, with the contract names of its 32 markers.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from batbench.model import load
from batbench.viz import plot_skeleton_view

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


if __name__ == "__main__":
    print(neutral_pose())
