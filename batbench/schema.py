"""The one place that spells dimension names, variable names, units and attributes.

Every Dataset batbench writes or reads (observations, truth, track) is built here, so the names of
DESIGN.md's data contract live in exactly one file. Glossary of dimensions:

==============  ==========================================================================
``frame``       0-based frame index of the sequence (coordinate ``time`` in seconds beside it)
``camera``      camera names, in calibration file order (never sorted)
``marker``      model marker names (``body_front``, ``left_d3_tip`` ...)
``dof``         entries of the pose vector q (53 for bat52: the quaternion has 4)
``angle``       exported angle names (body roll, pitch, yaw, then every joint angle)
``state``       entries of the filter state (q, velocities, estimated constants);
                ``state_col`` is the same list, the column axis of a covariance factor
``xyz_axis``    ``["x", "y", "z"]`` world axes, metres
``uv_axis``     ``["u", "v"]`` OpenCV pixels (top-left origin, 0-based pixel centres)
``uv_axis_col`` second axis of a 2x2 pixel covariance
``segment``     bone names of the model (``humerus``, ``radius`` ...), shared by both sides
==============  ==========================================================================
"""

from __future__ import annotations

import datetime as _dt
from enum import IntEnum

import numpy as np
import xarray as xr

__all__ = [
    "FRAME", "TIME", "CAMERA", "MARKER", "DOF", "ANGLE", "STATE", "STATE_COL", "XYZ_AXIS",
    "UV_AXIS", "UV_AXIS_COL", "SEGMENT", "Source", "VARIABLES", "TRACK_FRAME_VARIABLES",
    "track_frame_layout", "observations_dataset",
    "truth_dataset",
    "annotate", "global_attrs", "coordinates", "PIXEL_CONVENTION",
]

FRAME, TIME, CAMERA, MARKER = "frame", "time", "camera", "marker"
DOF, ANGLE, STATE, STATE_COL = "dof", "angle", "state", "state_col"
XYZ_AXIS, UV_AXIS, UV_AXIS_COL = "xyz_axis", "uv_axis", "uv_axis_col"
SEGMENT = "segment"
PIXEL_CONVENTION = "opencv: origin top-left, u right, v down, pixel centres at integers, 0-based"

#: CF units of pixel quantities. UDUNITS (and so the CF checkers) know no "pixel": pixel
#: quantities are written with units "1" and a ``comment`` saying they are pixels
#: (:data:`PIXEL_COMMENT`, :data:`SQUARE_PIXEL_COMMENT`); ``long_name`` says so as well.
PIXEL_UNITS = "1"
PIXEL_COMMENT = "in pixels of the camera image (" + PIXEL_CONVENTION + ")"
SQUARE_PIXEL_COMMENT = "in square pixels of the camera image"


class Source(IntEnum):
    """Where a 2D measurement came from (``observed_source``, ``source`` variables, int8)."""

    NONE = 0
    CORNER = 1
    FLOW = 2
    USER = 3
    IMPORTED = 4
    SIMULATED = 5


SOURCE_MEANINGS = " ".join(s.name.lower() for s in Source)

# name: (dims, units, long_name)
VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    # observations
    "uv": ((FRAME, CAMERA, MARKER, UV_AXIS), PIXEL_UNITS,
           "2D marker position (OpenCV pixels)"),
    "sigma": ((FRAME, CAMERA, MARKER), PIXEL_UNITS,
              "standard deviation of a 2D marker position (pixels)"),
    "source": ((FRAME, CAMERA, MARKER), "1", "origin of a 2D marker position"),
    # truth and track
    "q": ((FRAME, DOF), "", "pose parameters (m for body position, 1 for the quaternion, "
                            "rad for joint angles)"),
    "q_std": ((FRAME, DOF), "", "posterior standard deviation of the pose parameters"),
    "joint_angle": ((FRAME, ANGLE), "degree", "joint and body angles"),
    "joint_angle_std": ((FRAME, ANGLE), "degree", "posterior standard deviation of the angles"),
    "marker_xyz": ((FRAME, MARKER, XYZ_AXIS), "m", "3D marker position (world frame)"),
    "marker_xyz_std": ((FRAME, MARKER, XYZ_AXIS), "m", "posterior standard deviation of the "
                                                      "3D marker position"),
    "visible": ((FRAME, CAMERA, MARKER), "1", "marker visible in the camera (1) or not (0)"),
    "chol_cov": ((FRAME, STATE, STATE_COL), "", "lower Cholesky factor of the filter state "
                                               "covariance (units of the state entries)"),
    "state_mean": ((FRAME, STATE), "", "filter state mean"),
    "observed_uv": ((FRAME, CAMERA, MARKER, UV_AXIS), PIXEL_UNITS, "2D measurement used in the "
                                                               "update (NaN = none)"),
    "observed_sigma": ((FRAME, CAMERA, MARKER), PIXEL_UNITS, "standard deviation of the 2D "
                                                          "measurement used in the update"),
    "observed_source": ((FRAME, CAMERA, MARKER), "1", "origin of the 2D measurement"),
    "predicted_uv": ((FRAME, CAMERA, MARKER, UV_AXIS), PIXEL_UNITS,
                     "predicted 2D marker position (pixels)"),
    "predicted_uv_cov": ((FRAME, CAMERA, MARKER, UV_AXIS, UV_AXIS_COL), PIXEL_UNITS,
                         "covariance of the predicted 2D marker position"),
    "reprojection_error": ((FRAME, CAMERA, MARKER), PIXEL_UNITS,
                           "distance between the measurement and the posterior projection "
                           "(pixels)"),
    "nis": ((FRAME,), "1", "normalised innovation squared of the update"),
    "n_measurements": ((FRAME,), "1", "number of scalar measurements in the update"),
    "log_likelihood": ((FRAME,), "1", "log-likelihood of the measurements of the frame"),
    "diverged": ((FRAME,), "1", "innovation failed the consistency gate (1) or not (0)"),
    "n_rejected": ((FRAME,), "1", "measurements rejected by the outlier gate"),
    "noise_scale": ((FRAME,), "1", "factor on the data's 2D sigmas that holds the NIS per "
                                   "measurement near 1 (TrackerConfig.noise_level_frames)"),
    "n_limited": ((FRAME,), "1", "pose entries clipped to the joint limits"),
    "update_iterations": ((FRAME,), "1", "linearisations of an iterated update (0: one "
                                         "unscented update)"),
    "restarted": ((FRAME,), "1", "filter re-initialised from the frame's observations after "
                                 "diverging"),
    "bone_length": ((FRAME, "segment"), "m", "estimated bone length"),
    # the animal filmed (truth: the simulated animal; track: personalisation's estimate)
    "segment_length": ((SEGMENT,), "m", "bone length of the animal (both sides)"),
    "segment_length_std": ((SEGMENT,), "m", "standard deviation of the estimated bone length"),
    "marker_offset": ((MARKER, XYZ_AXIS), "m", "skin-marker offset from its skeleton point, "
                                               "in its segment's frame"),
    "marker_offset_std": ((MARKER, XYZ_AXIS), "m", "standard deviation of the estimated "
                                                   "skin-marker offset"),
    "camera_sigma": ((CAMERA,), PIXEL_UNITS, "2D noise of the camera's measurements about the "
                                         "model, estimated from the recording"),
    "calibration_shift": ((CAMERA,), PIXEL_UNITS, "RMS image motion of the animal's markers by "
                                              "the camera's refinement from the recording "
                                              "(the track is through the refined rig)"),
    # markerless 2D imports (DeepLabCut, SLEAP): the likelihood and the likelihood -> sigma
    # mapping estimated from the recording (batbench.io.markerless)
    "likelihood": ((FRAME, CAMERA, MARKER), "1", "the 2D tracker's likelihood of the point "
                                                 "(also below the threshold, where uv is "
                                                 "missing)"),
    "sigma_map_likelihood": (("likelihood_bin",), "1", "median likelihood of the bin"),
    "sigma_map_sigma": (("likelihood_bin",), "pixel", "2D standard deviation per axis "
                                                      "estimated from reprojection residuals "
                                                      "in the likelihood bin"),
    "sigma_map_count": (("likelihood_bin",), "1", "views behind the bin's estimate"),
    # initialisation clicks (observations.nc; the frame clicked is the attribute click_frame)
    "click_uv": ((CAMERA, MARKER, UV_AXIS), PIXEL_UNITS, "2D marker position clicked for the "
                                                    "initialisation (NaN = not clicked)"),
    "click_sigma": ((CAMERA, MARKER), PIXEL_UNITS, "standard deviation of a click"),
}


#: variables whose values are pixels / square pixels (units "1" and a comment, see PIXEL_UNITS)
PIXEL_VARIABLES = (
    "uv", "sigma", "observed_uv", "observed_sigma", "predicted_uv", "reprojection_error",
    "camera_sigma", "calibration_shift", "click_uv", "click_sigma", "correction_uv",
    "correction_sigma",
)
SQUARE_PIXEL_VARIABLES = ("predicted_uv_cov",)


def pixel_attrs(name: str) -> dict:
    """``units`` and ``comment`` of a pixel variable (empty dict for others)."""
    if name in SQUARE_PIXEL_VARIABLES:
        return {"units": PIXEL_UNITS, "comment": SQUARE_PIXEL_COMMENT}
    if name in PIXEL_VARIABLES:
        return {"units": PIXEL_UNITS, "comment": PIXEL_COMMENT}
    return {}


#: the track's per-frame variables (the Tracker's storage), with their dtypes; dims, units and
#: long names are those of VARIABLES
TRACK_FRAME_VARIABLES: dict[str, np.dtype] = {
    **dict.fromkeys(("q", "q_std", "state_mean", "chol_cov", "joint_angle", "joint_angle_std",
                     "marker_xyz", "marker_xyz_std", "observed_uv", "observed_sigma"),
                    np.dtype(float)),
    "observed_source": np.dtype(np.int8),
    "predicted_uv": np.dtype(float), "predicted_uv_cov": np.dtype(float),
    "visible": np.dtype(np.int8), "reprojection_error": np.dtype(float),
    "nis": np.dtype(float), "n_measurements": np.dtype(np.int32),
    "log_likelihood": np.dtype(float), "diverged": np.dtype(np.int8),
    "n_rejected": np.dtype(np.int32), "n_limited": np.dtype(np.int32),
    "update_iterations": np.dtype(np.int32), "restarted": np.dtype(np.int8),
    "noise_scale": np.dtype(float),
}


def track_frame_layout(sizes: dict[str, int]) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape of one frame and dtype of every per-frame track variable.

    Parameters
    ----------
    sizes : dict of str to int
        Size of every dimension but ``frame``: ``dof``, ``state``, ``state_col``, ``angle``,
        ``camera``, ``marker``, ``xyz_axis``, ``uv_axis``, ``uv_axis_col``.

    Returns
    -------
    dict
        ``name -> (shape without the frame axis, dtype)``, in the track's variable order.
    """
    out = {}
    for name, dtype in TRACK_FRAME_VARIABLES.items():
        dims = VARIABLES[name][0]
        if dims[0] != FRAME:
            raise ValueError(f"{name} is not per frame")
        out[name] = (tuple(int(sizes[d]) for d in dims[1:]), dtype)
    return out


def annotate(ds: xr.Dataset) -> xr.Dataset:
    """Attach ``units`` and ``long_name`` (CF) to every known variable and coordinate of ``ds``."""
    for name, var in ds.data_vars.items():
        if name in VARIABLES:
            _, units, long_name = VARIABLES[name]
            var.attrs.setdefault("long_name", long_name)
            if units:
                var.attrs.setdefault("units", units)
            for key, value in pixel_attrs(name).items():
                var.attrs.setdefault(key, value)
            if name in ("source", "observed_source"):
                var.attrs.setdefault("flag_values", np.array([int(s) for s in Source], np.int8))
                var.attrs.setdefault("flag_meanings", SOURCE_MEANINGS)
    if TIME in ds.coords:
        ds[TIME].attrs.update(units="s", long_name="time since the first frame")
    if FRAME in ds.coords:
        ds[FRAME].attrs.update(long_name="0-based frame index")
    if XYZ_AXIS in ds.coords:
        ds[XYZ_AXIS].attrs.update(long_name="world axis (right-handed, z up)")
    if UV_AXIS in ds.coords:
        ds[UV_AXIS].attrs.update(long_name="pixel axis: " + PIXEL_CONVENTION)
    return ds


def global_attrs(*, title: str, model: str, fps: float, **extra) -> dict:
    """CF global attributes shared by every file batbench writes (NetCDF-safe types only)."""
    from batbench import __version__

    attrs = {
        "Conventions": "CF-1.10",
        "title": title,
        "model": model,
        "batbench_version": __version__,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "fps": float(fps),
        "pixel_convention": PIXEL_CONVENTION,
    }
    # CF 2.6.2: an audit trail of the programs that made the data. The time is the created
    # attribute's, not repeated here: files of the same inputs differ in created only
    attrs["history"] = f"batbench {__version__}: {title} (at the time in 'created')"
    for key, value in extra.items():
        if isinstance(value, bool):
            value = int(value)
        if value is None or isinstance(value, dict):
            raise TypeError(f"attribute {key!r}: NetCDF attributes cannot be None or dict")
        attrs[key] = value
    return attrs


def coordinates(frames, fps, cameras=None, markers=None):
    """Coordinates ``frame``, ``time`` (s), ``camera``, ``marker`` and ``uv_axis`` of a Dataset."""
    frames = np.asarray(frames, dtype=np.int64)
    coords = {FRAME: frames, TIME: (FRAME, frames / float(fps))}
    if cameras is not None:
        coords[CAMERA] = np.asarray(list(cameras), dtype=str)
    if markers is not None:
        coords[MARKER] = np.asarray(list(markers), dtype=str)
    coords[UV_AXIS] = np.array(["u", "v"], dtype=str)
    return coords


def observations_dataset(uv, sigma, source, *, frames, fps, cameras, markers, title="",
                         model="bat52", **attrs) -> xr.Dataset:
    """The Observations Dataset of the data contract.

    Parameters
    ----------
    uv : (n_frame, n_camera, n_marker, 2) array_like
        OpenCV pixels, NaN = not observed.
    sigma : (n_frame, n_camera, n_marker) array_like
        Pixel standard deviation of each observation (NaN where not observed).
    source : (n_frame, n_camera, n_marker) array_like of int
        :class:`Source` flags.
    frames : (n_frame,) array_like of int
    fps : float
        Frames per second; ``time = frame / fps``.
    cameras, markers : sequence of str
    """
    ds = xr.Dataset(
        {
            "uv": (VARIABLES["uv"][0], np.asarray(uv, dtype=float)),
            "sigma": (VARIABLES["sigma"][0], np.asarray(sigma, dtype=float)),
            "source": (VARIABLES["source"][0], np.asarray(source, dtype=np.int8)),
        },
        coords=coordinates(frames, fps, cameras, markers),
        attrs=global_attrs(title=title or "batbench 2D marker observations", model=model,
                           fps=fps, **attrs),
    )
    return annotate(ds)


def truth_dataset(q, joint_angle_deg, marker_xyz, uv, visible, *, frames, fps, cameras, markers,
                  dof_names, angle_names, title="", model="bat52", **attrs) -> xr.Dataset:
    """The truth Dataset of a simulated sequence (track names plus ``uv`` and ``visible``).

    Shapes: ``q (F, n_q)``, ``joint_angle_deg (F, n_angle)`` degrees, ``marker_xyz (F, M, 3)`` m,
    ``uv (F, C, M, 2)`` px, ``visible (F, C, M)`` bool.
    """
    coords = coordinates(frames, fps, cameras, markers)
    coords[DOF] = np.asarray(list(dof_names), dtype=str)
    coords[ANGLE] = np.asarray(list(angle_names), dtype=str)
    coords[XYZ_AXIS] = np.array(["x", "y", "z"], dtype=str)
    ds = xr.Dataset(
        {
            "q": (VARIABLES["q"][0], np.asarray(q, dtype=float)),
            "joint_angle": (VARIABLES["joint_angle"][0], np.asarray(joint_angle_deg, dtype=float)),
            "marker_xyz": (VARIABLES["marker_xyz"][0], np.asarray(marker_xyz, dtype=float)),
            "uv": (VARIABLES["uv"][0], np.asarray(uv, dtype=float)),
            "visible": (VARIABLES["visible"][0], np.asarray(visible, dtype=np.int8)),
        },
        coords=coords,
        attrs=global_attrs(title=title or "batbench simulated ground truth", model=model,
                           fps=fps, **attrs),
    )
    return annotate(ds)


# ---------------------------------------------------------------- the simulated animal's truth
# (truth.nc of ``batbench simulate``: the true animal differs from the model the tracker uses;
# its segment_length and marker_offset are declared with the track's, above)


class Outlier(IntEnum):
    """Gross errors of simulated 2D observations (truth variable ``outlier``, int8)."""

    NONE = 0
    DISPLACED = 1     # moved by a few to tens of pixels
    SWAPPED = 2       # placed on a neighbouring marker's position


OUTLIER_MEANINGS = " ".join(s.name.lower() for s in Outlier)

VARIABLES.update({
    "marker_drift": ((FRAME, MARKER, XYZ_AXIS), "m", "slow skin sliding: change of the marker "
                                                     "offset over the flight, segment frame"),
    "outlier": ((FRAME, CAMERA, MARKER), "1", "gross error of the 2D observation"),
})

__all__ += ["Outlier", "OUTLIER_MEANINGS"]
