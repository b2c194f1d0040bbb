"""Plots of tracks, images and the model: a Dataset (or a pose) in, a matplotlib artist out.

Importing this package imports matplotlib (pyvista only inside
:func:`render_skeleton_pyvista`); ``import batbench`` does not import it. Every function uses
matplotlib's object-oriented API and changes no global state: it draws into the ``ax=``/``fig=``
given, or into a new :class:`matplotlib.figure.Figure` not registered with pyplot (shown inline
by Jupyter, saved with ``fig.savefig``). For interactive figures pass ``fig=plt.figure()`` or
``ax=plt.gca()``.

================================  ==============================================================
:func:`plot_joint_angles`         angle traces against time, ±2σ bands, truth, diverged frames
:func:`plot_frame_overlay`        a camera image with 2σ prediction ellipses, measurements, truth
:func:`plot_skeleton_3d`          the model in one pose on matplotlib 3D axes
:func:`plot_skeleton_view`        orthographic top / front / side view of one pose
:func:`render_skeleton_pyvista`   shaded pyvista (VTK) rendering, off-screen through EGL
:func:`plot_accuracy`             per-joint RMS error against truth and σ calibration
:func:`plot_nis`                  NIS per frame against its chi-square band
:func:`plot_wingbeat_table`       wingbeat parameters per wing: mean, SD, propagated σ
:func:`plot_wingtip_path`         wingtip path in the body's sagittal plane, ±2σ band
:func:`plot_phase_average`        phase-averaged joint angles with between-wingbeat and σ bands
================================  ==============================================================

Updatable artists, for interactive views (the workbench): :class:`CameraOverlay` (one camera
view's layers), :class:`AngleTraces` (traces, bands, cursor) and :class:`Skeleton3D` keep their
artists and change their data for a new frame instead of drawing a new figure;
:class:`ScreenImage` shows a camera frame resampled once per view, not on every draw, and
paints the camera view's overlay layers into it with OpenCV (:mod:`batbench.viz.raster`).
"""

from batbench.viz.angles import DEFAULT_ANGLES, AngleTraces, plot_joint_angles
from batbench.viz.diagnostics import angle_errors, coverage, plot_accuracy, plot_nis
from batbench.viz.overlay import (
    CameraOverlay,
    ScreenImage,
    ellipse_polygons,
    marker_links,
    plot_frame_overlay,
)
from batbench.viz.skeleton3d import (
    RenderError,
    Skeleton3D,
    plot_skeleton_3d,
    plot_skeleton_view,
    render_skeleton_pyvista,
)
from batbench.viz.wingbeats import (
    plot_phase_average,
    plot_wingbeat_table,
    plot_wingtip_path,
    wingbeat_table,
)

__all__ = [
    "AngleTraces",
    "CameraOverlay",
    "DEFAULT_ANGLES",
    "RenderError",
    "ScreenImage",
    "angle_errors",
    "coverage",
    "ellipse_polygons",
    "marker_links",
    "plot_accuracy",
    "plot_frame_overlay",
    "plot_joint_angles",
    "plot_nis",
    "plot_skeleton_3d",
    "plot_skeleton_view",
    "render_skeleton_pyvista",
    "Skeleton3D",
    "plot_phase_average",
    "plot_wingbeat_table",
    "plot_wingtip_path",
    "wingbeat_table",
]
