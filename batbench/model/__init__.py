"""The articulated model: skeleton as data, batched forward kinematics, surface mesh."""

from batbench.model import rotations
from batbench.model.skeleton import BODY_DOF_NAMES, ArticulatedModel, Mesh, Segment, load

__all__ = ["ArticulatedModel", "Mesh", "Segment", "load", "rotations", "BODY_DOF_NAMES"]
