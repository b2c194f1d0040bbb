"""features: 2D evidence from images (paper §3.3.2, §3.3.3, §3.5).

- :mod:`~batbench.features.flow` — pyramidal Lucas–Kanade prediction of markers from frame
  ``n`` to ``n + 1`` with a forward–backward check, reusing each frame's pyramid.
- :mod:`~batbench.features.fusion` — the product of the Kalman and flow predictions (eq. 9).
- :mod:`~batbench.features.corners` — Harris refinement of predictions and user clicks.

Core layer: imports only numpy, scipy, OpenCV and :mod:`batbench.errors`. Pixels are OpenCV
pixels (origin top-left, u right, v down, centres at integers, 0-based); NaN = missing.
"""

from batbench.features.corners import (
    CornerConfig,
    CornerMeasurement,
    CornerReason,
    largest_eigenvalue_2x2,
    mahalanobis_squared_2x2,
    refine_click,
    refine_markers,
)
from batbench.features.flow import (
    FlowConfig,
    FlowPrediction,
    FlowReason,
    OpticalFlowTracker,
    PyramidCache,
    build_pyramid,
    predict_flow,
)
from batbench.features.fusion import FusedPrediction, FusionSource, fuse_predictions

__all__ = [
    "CornerConfig",
    "CornerMeasurement",
    "CornerReason",
    "FlowConfig",
    "FlowPrediction",
    "FlowReason",
    "FusedPrediction",
    "FusionSource",
    "OpticalFlowTracker",
    "PyramidCache",
    "build_pyramid",
    "fuse_predictions",
    "largest_eigenvalue_2x2",
    "mahalanobis_squared_2x2",
    "predict_flow",
    "refine_click",
    "refine_markers",
]
