"""What the track records of a filter state: the Track Dataset's per-frame estimates.

:func:`write_posterior` writes one frame's posterior (filtered or smoothed) into the track's
store: the state and its Cholesky factor, the pose ``q`` with its standard deviations, the joint
angles and 3D markers with theirs (unscented moments, :func:`posterior_moments`), and the
reprojection error of the measurements the update used.
"""

from __future__ import annotations

import numpy as np

from batbench.errors import InputError
from batbench.model.rotations import quat_to_euler

__all__ = ["posterior_moments", "write_posterior"]


def posterior_moments(model, layout, scheme, g):
    """Angles (deg) and marker positions (m) with standard deviations, unscented.

    Parameters
    ----------
    model : ArticulatedModel
    layout : StateLayout
    scheme : ScaledUnscentedTransform
    g : Gaussian
        A filter state.

    Returns
    -------
    angle, angle_std : (n_angle,) ndarray
        Degrees: body roll, pitch, yaw (the quaternion's Euler angles, unscented about the
        first sigma point), then the joints.
    xyz, xyz_std : (M, 3) ndarray
        Metres.
    """
    sp = scheme.sigma_points(g, n_leading=layout.n_measured)  # rates: no effect
    x = sp.points
    q = x[:, layout.q]
    wm, wc = sp.weights.mean, sp.weights.covariance
    joints = model.joint_slice
    euler = quat_to_euler(q[:, model.quaternion_slice])
    ref = euler[0]
    dev_e = (euler - ref + np.pi) % (2 * np.pi) - np.pi             # unwrap about point 0
    mean_e = ref + wm @ dev_e
    var_e = wc @ (dev_e - (mean_e - ref)) ** 2
    joint_var = np.sum(g.chol_cov[joints] ** 2, axis=1)
    angle = np.concatenate([(mean_e + np.pi) % (2 * np.pi) - np.pi, g.mean[joints]])
    angle_std = np.sqrt(np.concatenate([var_e, joint_var]))
    xyz = model.marker_positions(q, scale=layout.scale_of(x))
    mean_x = np.einsum("k,kmd->md", wm, xyz)
    var_x = np.einsum("k,kmd->md", wc, (xyz - mean_x) ** 2)
    if (var_e < -1e-12).any() or (var_x < -1e-18).any():
        raise InputError("negative unscented variance: use sigma_alpha=1 (the default) so "
                         "that every covariance weight is positive")
    return np.degrees(angle), np.degrees(angle_std), mean_x, np.sqrt(np.abs(var_x))


def write_posterior(store, i, g, uv_used, *, model, layout, scheme, rig, animal_var=None):
    """Write the estimates of state ``g`` at frame position ``i`` of ``store`` (a FrameStore).

    Parameters
    ----------
    uv_used : (C, M, 2) ndarray
        The measurements of the update, px (NaN = none): their reprojection error is kept.
    animal_var : tuple, optional
        ``(angles (n_angle,) deg², markers (M, 3) m²)``: the personalised animal's
        uncertainty, added to the angles' and markers' variances.
    """
    n_q = model.n_q
    store["state_mean"][i] = g.mean
    store["chol_cov"][i] = g.chol_cov
    store["q"][i] = g.mean[:n_q]
    store["q_std"][i] = np.sqrt(np.sum(g.chol_cov[:n_q] ** 2, axis=1))
    ang, ang_std, xyz, xyz_std = posterior_moments(model, layout, scheme, g)
    if animal_var is not None:       # the animal's uncertainty as well
        ang_std = np.sqrt(ang_std**2 + animal_var[0])
        xyz_std = np.sqrt(xyz_std**2 + animal_var[1])
    store["joint_angle"][i], store["joint_angle_std"][i] = ang, ang_std
    store["marker_xyz"][i], store["marker_xyz_std"][i] = xyz, xyz_std
    proj = rig.project(model.marker_positions(g.mean[:n_q], scale=layout.scale_of(g.mean)))
    store["reprojection_error"][i] = np.linalg.norm(proj - uv_used, axis=-1)
