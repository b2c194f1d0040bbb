"""The Track Dataset of a Tracker (DESIGN.md's contract) over its per-frame store.

:func:`new_track` allocates the store of a flight's frames (:class:`~batbench.tracker.record.
FrameStore`) and the Dataset whose per-frame variables read it (:func:`store_variables`), with
the coordinates and attributes ``schema`` spells; :func:`write_animal` adds the animal's bone
lengths and marker offsets, :func:`with_skin_drift` the markers' skin drift.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from batbench import schema
from batbench.tracker.record import FrameStore, VariableSpec

__all__ = ["new_track", "store_variables", "with_skin_drift", "write_animal"]


def new_track(frames, *, model, rig, layout, fps: float, title: str, config, evidence,
              personalisation=None) -> tuple[FrameStore, xr.Dataset]:
    """An empty track of ``frames``: its store and its Dataset (frames not tracked are NaN).

    Parameters
    ----------
    frames : (n_frame,) int ndarray
        Frame numbers.
    model : ArticulatedModel
    rig : CameraRig
    layout : StateLayout
        The filter state's layout (the ``state`` coordinate and the ``state_layout`` attribute).
    fps : float
    title : str
    config : TrackerConfig
        Stored as TOML in the ``config`` attribute.
    evidence : MarkerEvidence or ImageEvidence
        Its ``name`` and ``to_toml()`` are the ``mode`` and ``evidence_config`` attributes.
    personalisation : Personalisation, optional
        The animal's estimate (:func:`write_animal`).

    Returns
    -------
    store : FrameStore
    track : xarray.Dataset
    """
    F, C, M = frames.size, len(rig), model.n_marker
    n_x, n_q, n_a = layout.n_state, model.n_q, len(model.angle_names)
    shapes = schema.track_frame_layout({
        schema.DOF: n_q, schema.STATE: n_x, schema.STATE_COL: n_x, schema.ANGLE: n_a,
        schema.CAMERA: C, schema.MARKER: M, schema.XYZ_AXIS: 3, schema.UV_AXIS: 2,
        schema.UV_AXIS_COL: 2})
    # frames are stored as they are tracked, in chunks (see tracker.record): a long flight
    # costs memory for the frames tracked, and chol_cov is kept as its lower triangle
    store = FrameStore(F, {k: VariableSpec(shape, dtype, k == "chol_cov")
                           for k, (shape, dtype) in shapes.items()})
    coords = schema.coordinates(frames, fps, rig.names, model.marker_names)
    coords[schema.DOF] = np.asarray(model.dof_names, dtype=str)
    coords[schema.ANGLE] = np.asarray(model.angle_names, dtype=str)
    coords[schema.XYZ_AXIS] = np.array(["x", "y", "z"], dtype=str)
    names = np.asarray(layout.names(model.dof_names), dtype=str)
    coords[schema.STATE] = names
    coords[schema.STATE_COL] = names
    coords[schema.UV_AXIS_COL] = np.array(["u", "v"], dtype=str)
    attrs = schema.global_attrs(title=title, model=model.name, fps=fps,
                                config=config.to_toml(), smoothed=0,
                                mode=getattr(evidence, "name", "markers"),
                                evidence_config=getattr(evidence, "to_toml", str)(),
                                state_layout=f"order={layout.order} "
                                             f"scale={int(layout.has_scale)} "
                                             "entries=pose,scale,rates")
    track = schema.annotate(xr.Dataset(store_variables(store), coords=coords, attrs=attrs))
    write_animal(track, model, personalisation)
    return store, track


def store_variables(store: FrameStore) -> dict:
    """The store's variables as Dataset variables that read it when read."""
    return {k: store.variable(k, schema.VARIABLES[k][0]) for k in store}


def write_animal(ds: xr.Dataset, model, personalisation=None) -> None:
    """The animal's bone lengths and marker offsets into ``ds`` (NaN std: the model's, not
    estimated), with each camera's 2D noise when ``personalisation`` estimated it."""
    p, m = personalisation, model
    ds.coords[schema.SEGMENT] = np.asarray(m.segment_names, dtype=str)
    n_seg, M = len(m.segment_names), m.n_marker
    ds["segment_length"] = (schema.SEGMENT, np.array(m.default_lengths, dtype=float))
    ds["segment_length_std"] = (schema.SEGMENT, np.full(n_seg, np.nan) if p is None
                                else p.lengths_std)
    ds["marker_offset"] = ((schema.MARKER, schema.XYZ_AXIS), m.offsets * m.scale)
    ds["marker_offset_std"] = ((schema.MARKER, schema.XYZ_AXIS),
                               np.full((M, 3), np.nan) if p is None else p.offsets_std)
    if p is not None:
        ds["camera_sigma"] = (schema.CAMERA, p.camera_sigma_px)
    refined = p is not None and p.camera_shift_px is not None
    if refined:
        ds["calibration_shift"] = (schema.CAMERA, p.camera_shift_px)
    ds.attrs["personalised"] = int(p is not None)
    ds.attrs["calibration_refined"] = int(refined)
    ds.attrs["marker_segments"] = " ".join(m.marker_segments)
    schema.annotate(ds)


def with_skin_drift(ds: xr.Dataset, drift) -> xr.Dataset:
    """A shallow copy of the track ``ds`` with each marker's skin drift added to its 3D.

    Parameters
    ----------
    ds : xarray.Dataset
        A track (filtered or smoothed).
    drift : SkinDrift
        :func:`batbench.tracker.skin.estimate_skin_drift` of that track: ``world (F, M, 3)``
        m, ``world_var (F, M, 3)`` m², ``rate_std (M,)`` m, ``rescued (F, M)``,
        ``fused (F, M)``.

    Returns
    -------
    xarray.Dataset
        ``marker_xyz`` moved by the drift, ``marker_xyz_std`` with its variance (where a
        lost marker was replaced by the other markers' prediction, that prediction's alone;
        where it was fused with it, the fusion's), the drift as ``skin_drift`` and
        ``skin_drift_rate``, the other markers' part as ``skin_rescued`` (1 where the
        prediction replaced the point, 2 where it was fused with it), and the attributes
        ``skin_drift = 1``, ``skin_rescued`` and ``skin_fused`` (how many of each).
    """
    # a shallow copy: only the 3D markers change (a long flight's chol_cov is not copied)
    ds = ds.copy(deep=False)
    ds["marker_xyz"] = ds["marker_xyz"] + drift.world
    kept = xr.DataArray(~(drift.rescued | drift.fused), dims=(schema.FRAME, schema.MARKER))
    ds["marker_xyz_std"] = np.sqrt((ds["marker_xyz_std"] ** 2).where(kept, 0.0)
                                   + drift.world_var)
    ds["skin_rescued"] = ((schema.FRAME, schema.MARKER),
                          np.where(drift.rescued, 1, np.where(drift.fused, 2, 0)).astype(np.int8),
                          {"long_name": "1 where the model had lost the untriangulated "
                                        "marker and the other markers' prediction replaced it, "
                                        "2 where that prediction was much surer and was fused "
                                        "with the carried point"})
    ds.attrs["skin_rescued"] = int(drift.rescued.sum())
    ds.attrs["skin_fused"] = int(drift.fused.sum())
    ds["skin_drift"] = ((schema.FRAME, schema.MARKER, schema.XYZ_AXIS), drift.world,
                        {"long_name": "slow skin sliding of the marker about its "
                                      "personalised offset (world axes)", "units": "m"})
    ds["skin_drift_rate"] = (schema.MARKER, drift.rate_std,
                             {"long_name": "random-walk standard deviation of the skin "
                                           "drift per frame (NaN: not estimated)",
                              "units": "m"})
    ds.attrs["skin_drift"] = 1
    return ds
