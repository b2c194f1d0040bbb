"""Personalisation (anatomical calibration): the filmed animal's bones and skin markers.

The model file describes a typical animal; the one filmed has its own proportions, and its
skin markers sit millimetres off the joint centres they stand for. Both are estimated here from
the recording itself by a sparse **bundle adjustment over the sequence**: the poses of up to
``max_frames`` well-observed frames, spread over the flight, are fitted jointly with

* one length per bone (left and right shared, as the model shares them), as log-ratios to the
  model's, with a Gaussian prior of ``length_prior_rel_std`` about the model;
* one offset per skin marker (metres, in its segment's frame), with a Gaussian prior of
  ``offset_prior_std`` about zero that keeps offsets small: a few millimetres are what skin and
  marker placement give, and a bone length and its end marker's along-bone offset trade off
  against each other, so the prior is what splits them. A custom marker whose position on its
  segment is unknown has a wide prior (``free_offset_std``) about its starting guess;

minimising whitened 2D reprojection errors under a robust (soft-L1) loss, so gross digitising
errors and swapped markers do not drag the estimate, plus the pose prior on every joint of
every frame (it holds joints that no marker sees).

Why a bundle adjustment and not an EM in the manner of ACM (Monsees et al. 2022): marker mode
already has the 2D points, the problem is a plain sparse least-squares problem whose Jacobian
has one dense block per frame plus the shared columns, and Levenberg–Marquardt on the Schur
complement over the frames solves it in seconds (SciPy's sparse trust-region solver took
minutes on the same problem); the same Schur complement of the Gauss–Newton Hessian then gives
the standard deviations of the shared parameters directly.

With ``refine_cameras`` (``TrackerConfig.refine_calibration``, ``batbench track
--refine-calibration``; off by default) the fit also refines each camera of the
calibration: its rotation about its own centre, its translation, its focal length and its
principal point (nine numbers, each in units that move the points by about a pixel, with a
Gaussian prior of ``camera_prior_px`` about the calibration given). Real wand and DLT
calibrations are 1-5 px off; a rigid animal fitted through such a rig bends its joints to make
the views agree (measured on a simulated flight whose calibration is 1 px RMS off: the legs'
angles 4-6 degrees off, against 1.7 with the rig that rendered; refined, every camera's noise
estimate came back to the simulator's 0.5 px from 0.5-1.5 px and the track matched the one
through the true rig). The world frame stays the lab's: a rotation, shift or scaling of every
camera together (with the animal) changes no residual, so the rig's mean rotation, shift and
stretch are held to the calibration given (:func:`_gauge`).

The reprojection residuals at the solution also give each camera's 2D noise (a robust,
degrees-of-freedom-corrected RMS), which the tracker uses instead of an assumed 0.5 px: it
holds what the rigid model cannot follow (skin sliding) as well as the digitising noise, which
is what the filter's innovations will see.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
from tqdm.auto import tqdm

from batbench.cameras import projection_jacobian, triangulate
from batbench.errors import InputError
from batbench.model.rotations import quat_multiply, rotvec_to_quat
from batbench.tracker.initialize import (
    InitializationError,
    drop_inconsistent_clicks,
    fit_initial_pose,
)

__all__ = ["Personalisation", "personalise", "PersonalisationError", "length_redundant_markers"]


class PersonalisationError(InputError):
    """A recording that cannot support personalisation (too few well-observed frames)."""


@dataclass(frozen=True)
class Personalisation:
    """The filmed animal, as estimated by :func:`personalise`.

    Attributes
    ----------
    model : ArticulatedModel
        The model with the estimated bone lengths and marker offsets.
    lengths, lengths_std : (n_segment,) ndarray
        Bone lengths and their standard deviations, metres (segment order of the model).
    offsets, offsets_std : (n_marker, 3) ndarray
        Marker offsets and standard deviations, metres, segment frames; markers the recording
        lacks keep the model's offset with NaN standard deviation.
    camera_sigma_px : (n_camera,) ndarray
        Each camera's 2D noise about the personalised model, pixels.
    frames : (n_used,) ndarray
        Indices (into the observations' frames) of the frames fitted.
    poses : (n_used, n_q) ndarray
        Their fitted poses.
    pose_std : (6 + n_q - 7,) ndarray
        Standard deviation of a frame's pose due to the animal's own uncertainty, averaged
        over the frames fitted: body position (m), body rotation vector (rad), joint angles
        (rad). The tracker adds it to the angles' uncertainty.
    marker_sigma_3d : (n_marker,) ndarray
        How far (m, sd per axis) each marker strays in 3D from the rigid personalised model
        from frame to frame (skin sliding), beyond its triangulation's own noise; 0 where not
        measurable. The tracker adds it as noise shared by all cameras of the marker.
    rms_whitened : float
        RMS whitened reprojection residual at the solution (per coordinate).
    determined : tuple of str
        Segments whose length the recording determines (std below half the prior's); the rest
        stay close to the model's.
    messages : tuple of str
        What was dropped or left to the prior, for the user.
    rig : CameraRig or None
        The calibration refined by the fit (None: the cameras were not refined).
    camera_shift_px : (n_camera,) ndarray or None
        How far the refinement moved each camera's image of the fitted markers, px RMS.
    """

    model: object
    lengths: np.ndarray
    lengths_std: np.ndarray
    offsets: np.ndarray
    offsets_std: np.ndarray
    camera_sigma_px: np.ndarray
    frames: np.ndarray
    poses: np.ndarray
    pose_std: np.ndarray
    marker_sigma_3d: np.ndarray
    rms_whitened: float
    determined: tuple[str, ...]
    messages: tuple[str, ...] = ()
    rig: object = None
    camera_shift_px: np.ndarray | None = None


def _select_frames(uv, max_frames, min_markers):
    """Well-observed frames spread over the flight: ``(k,)`` indices, best-observed first out."""
    count = (np.isfinite(uv).all(-1).sum(1) >= 2).sum(1)                    # (F,)
    good = np.flatnonzero(count >= max(min_markers, int(np.ceil(0.6 * count.max()))))
    if good.size > max_frames:
        good = good[np.unique(np.linspace(0, good.size - 1, max_frames).round().astype(int))]
    return good


def personalise(model, rig, uv, sigma, *, joint_prior_mean, joint_prior_std, available=None,
                max_frames=120, min_frames=10, min_markers=6, offset_prior_std=0.003,
                free_offset_std=0.05, length_prior_rel_std=0.15, loss_scale=3.0,
                max_epipolar_sigma=8.0, refine_cameras=False, camera_prior_px=1.0,
                progress=False) -> Personalisation:
    """Estimate the filmed animal's bone lengths and marker offsets from its recording.

    Parameters
    ----------
    model : ArticulatedModel
        The model (with any custom markers); its lengths and offsets are the prior's centre.
    rig : CameraRig
    uv : (n_frame, n_camera, n_marker, 2) array_like
        Observations, OpenCV pixels, NaN = none; markers in ``model.marker_names`` order.
    sigma : (n_frame, n_camera, n_marker) array_like
        Their standard deviations, pixels (the starting guess of the noise).
    joint_prior_mean, joint_prior_std : (n_q - 7,) array_like
        The pose prior (rad), e.g. :class:`PosePrior`'s typical posture and spread.
    available : (n_marker,) array_like of bool, optional
        The markers the recording has (default: those observed anywhere).
    max_frames, min_frames : int
        At most / at least this many frames are fitted.
    min_markers : int
        A frame is used when at least this many markers are seen in two or more cameras.
    offset_prior_std : float
        Prior spread of a marker's offset, metres (per axis).
    free_offset_std : float
        Prior spread of a custom marker's position when the marker map gives none, metres.
    length_prior_rel_std : float
        Prior spread of each bone length, relative to the model's.
    loss_scale : float
        Whitened residual beyond which the soft-L1 loss stops growing quadratically.
    refine_cameras : bool
        Also refine the calibration (see the module's docstring); the result's ``rig``.
    camera_prior_px : float
        Prior spread of each of a camera's nine corrections, in pixels of image motion. One
        pixel each is about 3 px of reprojection RMS in all (real calibrations: 1-5 px).
    progress : bool
        Show a progress bar over the frames' starting fits.

    Returns
    -------
    Personalisation

    Raises
    ------
    PersonalisationError
        Fewer than ``min_frames`` frames with ``min_markers`` markers seen twice.
    """
    uv = np.asarray(uv, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    F, C, M = uv.shape[:3]
    if (C, M) != (len(rig), model.n_marker):
        raise InputError(f"observations must be (frame, {len(rig)} cameras, {model.n_marker} "
                         f"markers, 2); got {uv.shape}")
    if available is None:
        available = np.isfinite(uv).all(-1).any((0, 1))
    available = np.asarray(available, bool)
    prior_mean = np.broadcast_to(np.asarray(joint_prior_mean, float), (model.n_q - 7,))
    prior_std = np.broadcast_to(np.asarray(joint_prior_std, float), (model.n_q - 7,))
    # the pose prior only regularises here: at its own spread it pulled barely seen joints
    # towards the typical posture and the bones stretched to make up for it (measured: bone
    # errors of 4-7 sigma on digits, growing with the frames used); three times wider does not
    ba_std = np.maximum(3 * prior_std, 0.5)
    chosen = _select_frames(uv, max_frames, min_markers)
    if chosen.size < min_frames:
        raise PersonalisationError(
            f"personalisation needs {min_frames} frames with {min_markers} or more markers seen "
            f"in two or more cameras; this recording has {chosen.size}: the model's own bone "
            "lengths and marker positions are used")

    # ---- per frame: views that disagree dropped, then a start by the initial fit. What
    # "disagree" means is the recording's own epipolar scatter, not the sigma a points file
    # happens to carry: a real calibration is pixels off (median DLT residuals of 1-4 px)
    floor = _epipolar_sigma(rig, uv[chosen])
    messages, frames, starts, clean = [], [], [], []
    for f in tqdm(chosen, disable=not progress, desc="personalising: starting poses",
                  unit="frame"):
        s = np.fmax(np.where(np.isfinite(sigma[f]), sigma[f], 1.0), floor)
        u, dropped = drop_inconsistent_clicks(rig, uv[f], s, model.marker_names,
                                              max_epipolar_sigma=max_epipolar_sigma)
        # the first frame tries six postures; the next ones two: the typical posture and the
        # last frame's (the flight moves on smoothly). Not a warm start from the last frame's
        # pose alone: it carried a leg's mirror solution (hip rotated the other way) from frame
        # to frame (measured on a mismatched flight, seed 41: hip flexion biased 7 degrees)
        postures = [prior_mean, starts[-1][0][model.joint_slice]] if starts else None
        try:
            fit = fit_initial_pose(model, rig, u, s, joint_prior_mean=prior_mean,
                                   joint_prior_std=prior_std, allow_unobserved=True,
                                   available=available, start_postures=postures)
        except InitializationError as exc:
            messages.append(f"frame {f}: not used ({exc})")
            continue
        messages += [f"frame {f}: dropped the view of {d}" for d in dropped]
        frames.append(f)
        starts.append((fit.q, fit.scale))
        clean.append(u)
    if len(frames) < min_frames:
        raise PersonalisationError(
            f"personalisation needs {min_frames} frames whose pose can be fitted; "
            f"{len(frames)} could: the model's own bone lengths and marker positions are used")
    frames = np.array(frames)
    U = np.stack(clean)                                                # (K, C, M, 2)
    S = np.where(np.isfinite(sigma[frames]), sigma[frames], 1.0)
    size = float(np.median([s for _, s in starts]))
    q_ref = np.stack([q for q, _ in starts])
    fit = functools.partial(_bundle_adjust, model, U=U, S=S, frames=frames, q_ref=q_ref,
                            size=size, prior_mean=prior_mean, prior_std=ba_std,
                            available=available, offset_prior_std=offset_prior_std,
                            free_offset_std=free_offset_std,
                            length_prior_rel_std=length_prior_rel_std, loss_scale=loss_scale,
                            messages=tuple(messages))
    if not refine_cameras:
        return fit(rig)
    # the cameras first, jointly with the animal; then the whole personalisation again through
    # the refined rig: the views that the calibration's error made disagree (dropped above)
    # and the starting poses it bent come back right only through the refined cameras
    cameras = fit(rig, cam_units=_camera_units(rig, U), camera_prior_px=camera_prior_px)
    again = personalise(model, cameras.rig, uv, sigma, joint_prior_mean=joint_prior_mean,
                        joint_prior_std=joint_prior_std, available=available,
                        max_frames=max_frames, min_frames=min_frames, min_markers=min_markers,
                        offset_prior_std=offset_prior_std, free_offset_std=free_offset_std,
                        length_prior_rel_std=length_prior_rel_std, loss_scale=loss_scale,
                        max_epipolar_sigma=max_epipolar_sigma, progress=progress)
    return replace(again, rig=cameras.rig, camera_shift_px=cameras.camera_shift_px)


#: a camera's corrections: rotation about its centre (3), translation (3), focal length, principal
#: point (2)
N_CAMERA_PARAMETERS = 9


def _camera_units(rig, U):
    """Per camera, the size of each correction that moves its points by about one pixel
    ``(C, 9)`` (as :func:`batbench.sim.rig.perturb_rig` draws them): rotation about the image
    axes ``1/f`` rad, about the optical axis ``1/r``; lateral translation ``Z/f`` m, along the
    axis ``Z/r``; focal length ``1/r`` (relative); principal point 1 px. ``f`` the focal
    length, ``r`` the RMS radius of the camera's points about its principal point, ``Z`` the
    depth of the triangulated points' median."""
    pts = triangulate(rig, U).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    centre = np.median(pts, 0) if pts.size else np.zeros(3)
    units = np.empty((len(rig), N_CAMERA_PARAMETERS))
    for c, cam in enumerate(rig):
        f = float(cam.K[0, 0])
        uv = U[:, c][np.isfinite(U[:, c]).all(-1)]
        r = float(np.sqrt(np.mean(np.sum((uv - cam.K[:2, 2]) ** 2, -1)))) if uv.size else 0.0
        r = max(r, 0.05 * max(cam.size))          # a camera with its points near its centre
        Z = max(float(cam.depth(centre[None])[0]), 1e-3)
        units[c] = [1 / f, 1 / f, 1 / r, Z / f, Z / f, Z / r, 1 / r, 1.0, 1.0]
    return units


def _refined_camera(cam, p):
    """``cam`` corrected by ``p (9,)`` in physical units (rad, m, relative, px): rotated about
    its centre, its centre moved in its own frame, focal length scaled, principal point
    shifted."""
    from batbench.model.rotations import rotvec_to_matrix

    R = rotvec_to_matrix(p[:3]) @ cam.R
    t = R @ (cam.R.T @ cam.t) + p[3:6]             # the centre kept, then moved by p[3:6]
    K = cam.K.copy()
    K[0, 0] *= 1 + p[6]
    K[1, 1] *= 1 + p[6]
    K[0, 2] += p[7]
    K[1, 2] += p[8]
    return cam.replace(R=R, t=t, K=K)


def refined_rig(rig, corrections, units):
    """The rig with each camera corrected: ``corrections (C, 9)`` in the units of
    :func:`_camera_units` (rotation about the camera's centre, translation in its own frame,
    relative focal length, principal point)."""
    from batbench.cameras import CameraRig

    d = np.asarray(corrections, float).reshape(len(rig), N_CAMERA_PARAMETERS) * units
    return CameraRig(tuple(_refined_camera(cam, p) for cam, p in zip(rig, d, strict=True)))


def _gauge(rig, units):
    """Seven combinations ``(7, C * 9)`` of the cameras' corrections that a rotation, shift or
    scaling of the whole rig (with the animal) would make, and no residual sees: the mean
    rotation of the cameras (world axes), the mean shift of their centres, and the mean
    stretch of the centres about their centroid. Held at zero they keep the world frame the
    lab's calibration gave (first order), each row in pixels of image motion."""
    C = len(rig)
    G = np.zeros((7, C, N_CAMERA_PARAMETERS))
    centres = rig.centers
    spread = centres - centres.mean(0)
    spread /= np.maximum(np.linalg.norm(spread, axis=1, keepdims=True), 1e-9)
    for c, cam in enumerate(rig):
        u = units[c]
        G[:3, c, :3] = cam.R.T * u[:3] / u[0]           # camera-frame turn, in world axes
        shift = -cam.R.T * u[3:6] / u[3]                # the centre's shift, world axes
        G[3:6, c, 3:6] = shift
        G[6, c, 3:6] = spread[c] @ shift
    return G.reshape(7, -1) / C


class _Problem:
    """The bundle adjustment's residuals, batched over frames and finite-difference probes.

    Parameters per frame ``p (K, 6 + n_joint)``: body position, rotation vector about the
    frame's starting orientation, joint angles. Shared ``g (n_glob,)``: log overall size, log
    ratio of each bone to the model's, offsets of the markers the recording has (metres at the
    model's scale), then with ``cam_units`` each camera's nine corrections
    (:func:`refined_rig`).
    """

    def __init__(self, model, rig, U, S, q_ref, size, free, cam_units=None):
        self.model, self.given_rig, self.U, self.q_ref, self.size, self.free = (
            model, rig, U, q_ref, size, free)
        self.cam_units = cam_units
        self.n_cam = 0 if cam_units is None else cam_units.size
        self.rig, self._rig_key = rig, None
        self.w = np.where(np.isfinite(U).all(-1), 1.0 / S, 0.0)             # (K, C, M)
        self.U0 = np.nan_to_num(U)
        self.n_seg = len(model.segments)
        self.L0 = model.default_lengths
        self.base_offsets = model.offsets

    def rig_for(self, g):
        """The rig of the shared parameters ``g`` (their camera part, the same across a batch
        of probes); sets ``self.rig``."""
        if self.n_cam:
            cams = np.asarray(g)[..., g.shape[-1] - self.n_cam:].reshape(-1, self.n_cam)[0]
            key = cams.tobytes()
            if key != self._rig_key:
                self.rig = refined_rig(self.given_rig, cams, self.cam_units)
                self._rig_key = key
        return self.rig

    def unpack_global(self, g):
        """``g (..., n_glob)`` -> scale (...), lengths (..., n_seg), offsets (..., M, 3)."""
        g = np.asarray(g)[..., :g.shape[-1] - self.n_cam]
        n = self.n_seg
        offsets = np.broadcast_to(self.base_offsets, (*g.shape[:-1], *self.base_offsets.shape))
        offsets = offsets.copy()
        offsets[..., self.free, :] += g[..., 1 + n:].reshape(*g.shape[:-1], -1, 3)
        return np.exp(g[..., 0]) * self.size, self.L0 * np.exp(g[..., 1:1 + n]), offsets

    def poses(self, P):
        """``P (..., K, n_pose)`` -> ``q (..., K, n_q)``."""
        q = np.empty((*P.shape[:-1], self.model.n_q))
        q[..., :3] = P[..., :3]
        quat = self.model.quaternion_slice
        q[..., quat] = quat_multiply(self.q_ref[:, quat], rotvec_to_quat(P[..., 3:6]))
        q[..., self.model.joint_slice] = P[..., 6:]
        return q

    def whitened(self, P, g):
        """Whitened reprojection residuals ``(..., K, C, M, 2)`` (0 where not observed)."""
        rig = self.rig_for(g)
        scale, lengths, offsets = self.unpack_global(g)
        q = self.poses(P)
        xyz = self.model.marker_positions(q, lengths=lengths[..., None, :],
                                          scale=scale[..., None], offsets=offsets[..., None, :,
                                                                                  :])
        return (rig.project(xyz) - self.U0) * self.w[..., None]

    def jacobians(self, P, g, r0, step=1e-6):
        """Forward-difference Jacobians: per frame ``(K, C*M*2, n_pose)``, shared
        ``(K, C*M*2, n_glob)``; every probe of one kind in one batched evaluation."""
        K, n_pose = P.shape
        probes = np.repeat(P[None], n_pose, 0)
        probes[np.arange(n_pose), :, np.arange(n_pose)] += step
        rl = self.whitened(probes, np.broadcast_to(g, (n_pose, g.size)))     # (n_pose, K, ...)
        Jl = ((rl - r0).reshape(n_pose, K, -1) / step).transpose(1, 2, 0)
        # size and bone lengths by differences; the offsets exactly: a marker is affine in its
        # own offset (anchor + R_segment d size), so its columns are w * J_projection R size
        # (two thirds of the probes, and all of them evaluated every frame, before)
        n_glob, n_fd = g.size, 1 + self.n_seg
        gp = np.repeat(g[None, :], n_fd, 0)
        gp[np.arange(n_fd), np.arange(n_fd)] += step
        rg = self.whitened(np.broadcast_to(P, (n_fd, *P.shape)), gp)
        Jg = np.zeros((K, r0[0].size, n_glob))
        Jg[..., :n_fd] = ((rg - r0).reshape(n_fd, K, -1) / step).transpose(1, 2, 0)
        rig = self.rig_for(g)
        scale, lengths, offsets = self.unpack_global(g)
        q = self.poses(P)
        xyz = self.model.marker_positions(q, lengths=lengths, scale=scale,
                                          offsets=offsets)                     # (K, M, 3)
        if self.free.size:
            f = self.free
            rot = self.model.marker_rotations(q, scale=scale)[:, f]           # (K, F, 3, 3)
            Jp = projection_jacobian(rig, xyz[:, f])                          # (K, C, F, 2, 3)
            d = np.einsum("kcfai,kfij->kcfaj", Jp, rot) * (
                scale * self.model.scale * self.w[:, :, f])[..., None, None]
            block = np.zeros((K, r0.shape[1], self.model.n_marker, 2, f.size, 3))
            block[:, :, f, :, np.arange(f.size), :] = np.moveaxis(d, 2, 0)
            Jg[..., n_fd:n_glob - self.n_cam] = block.reshape(K, -1, f.size * 3)
        if self.n_cam:
            # a camera's corrections move only its own points: differences of its projection
            uv = rig.project(xyz)                                              # (K, C, M, 2)
            cams = g[n_glob - self.n_cam:].reshape(len(rig), -1)
            M = xyz.shape[1]
            h = step * 100                                   # corrections are O(1) in pixels
            for c, given in enumerate(self.given_rig):
                for i in range(cams.shape[1]):
                    probe = cams[c].copy()
                    probe[i] += h
                    cam = _refined_camera(given, probe * self.cam_units[c])
                    d = (cam.project(xyz) - uv[:, c]) / h * self.w[:, c, :, None]
                    col = n_glob - self.n_cam + c * cams.shape[1] + i
                    Jg[:, c * M * 2:(c + 1) * M * 2, col] = d.reshape(K, -1)
        return Jl, Jg


def length_redundant_markers(model):
    """Per segment index, the markers whose along-bone offset trades EXACTLY with its length:
    the markers on the tip of a bone that nothing else is attached to (no segment hangs on
    its tip). ``{segment index: [marker indices]}``; bones with such markers only."""
    carries = {seg.parent for seg in model.segments if isinstance(seg.attach, str)
               and seg.attach == "tip"}
    out = {}
    for i, seg in enumerate(model.segments):
        if i in carries:
            continue
        m = [j for j, (side, point) in enumerate(model.marker_spec)
             if side is not None and point == seg.tip_point]
        if m:
            out[i] = m
    return out


def _epipolar_sigma(rig, uv):
    """Per-point noise ``(px)`` the recording's own epipolar distances imply: a robust scale of
    the distances between each point and the epipolar lines of its other views, whose sd is
    about sqrt(2) times a point's (both views err)."""
    from batbench.tracker.initialize import _epipolar_excess

    d = []
    for frame_uv in uv:
        _, dist = _epipolar_excess(rig, frame_uv, np.ones(frame_uv.shape[:2]), 0.0)
        d.append(dist[np.isfinite(dist)])
    d = np.concatenate(d) if d else np.zeros(0)
    if d.size < 20:
        return 0.0
    return float(np.median(d) / 0.6745 / np.sqrt(2))      # |N(0, 2 s^2)| has median 0.6745 s√2


def _skin_sigma(model, rig, U, q, scale, lengths, offsets, camera_sigma):
    """Per marker, the 3D scatter (m, per axis) about the fitted rigid animal beyond what its
    triangulation's noise explains: ``E|tri - model|² = 3 s² + tr(C_tri)``, robust."""
    xyz = model.marker_positions(q, lengths=lengths, scale=scale, offsets=offsets)  # (K, M, 3)
    tri = triangulate(rig, U)
    J = projection_jacobian(rig, xyz)                                 # (K, C, M, 2, 3)
    seen = np.isfinite(U).all(-1)                                      # (K, C, M)
    w = np.where(seen, 1.0 / np.nan_to_num(camera_sigma, nan=1.0)[None, :, None] ** 2, 0.0)
    two = seen.sum(1) >= 2                                             # (K, M) triangulated
    info = np.einsum("kcm,kcmai,kcmaj->kmij", w, np.nan_to_num(J), np.nan_to_num(J))
    tri_var = np.full(two.shape, np.nan)                               # (K, M) m²
    tri_var[two] = np.trace(np.linalg.inv(info[two]), axis1=-2, axis2=-1)
    e2 = np.sum((tri - xyz) ** 2, -1)                                  # (K, M)
    out = np.zeros(xyz.shape[1])
    for j in range(xyz.shape[1]):
        ok = np.isfinite(e2[:, j]) & np.isfinite(tri_var[:, j])
        if ok.sum() < 10:
            continue
        e, v = e2[ok, j], tri_var[ok, j]
        keep = e < 16 * np.median(e)                                   # gross ones out
        out[j] = np.sqrt(max(np.mean(e[keep] - v[keep]) / 3, 0.0))
    return out


def _camera_noise(res_px, seen, keep_dof):
    """Per-camera 2D noise ``(C,)`` px from residual lengths ``(K, C, M)``: robust (residuals
    beyond four sigma left out), corrected for the parameters fitted (``keep_dof``)."""
    sigma = np.full(res_px.shape[1], np.nan)
    for c in range(res_px.shape[1]):
        rc = res_px[:, c][seen[:, c]]
        if rc.size < 10:
            continue
        s = np.median(rc) / np.sqrt(2 * np.log(2))      # |r| is Rayleigh(sigma) per axis
        inl = rc[rc < 4 * s]
        sigma[c] = np.sqrt(np.mean(inl**2) / (2 * keep_dof))
    return sigma


def _kept_fraction(A, p_prior_std, n_glob, n_obs):
    """The fraction of the residuals' degrees of freedom the fit leaves (residuals are smaller
    than the noise by its square root): ``1 - fitted / n_obs``.

    A frame's pose parameter held by its prior rather than by the points (a joint no marker
    sees: most of bat52's 45 when a lab digitises one wing's eight landmarks) is not fitted
    to the data and costs it no degree of freedom. So each frame counts the data's share of
    its parameters, ``tr(A^-1 A_data) = n_pose - tr(A^-1 Lambda)`` (``A (K, n_pose, n_pose)``
    the Gauss-Newton information with the prior's diagonal ``Lambda``): the effective number
    of parameters of a ridge fit (Hastie, Tibshirani & Friedman 2009, eq. 3.50). Counting all
    ``n_pose`` instead overstated the noise 70-fold with eight markers (120 frames x 51 pose
    parameters against 5000 residuals). The shared parameters count in full; the fraction is
    kept above 0.1.
    """
    prior = np.where(np.isfinite(p_prior_std), 1.0 / p_prior_std**2, 0.0)       # (n_pose,)
    inv_diag = np.diagonal(np.linalg.inv(A), axis1=1, axis2=2)                  # (K, n_pose)
    fitted = A.shape[0] * A.shape[1] - float(np.sum(inv_diag * prior)) + n_glob
    return max(1.0 - fitted / max(n_obs, 1), 0.1)


def _bundle_adjust(model, rig, U, S, frames, q_ref, size, prior_mean, prior_std, available,
                   offset_prior_std, free_offset_std, length_prior_rel_std, loss_scale,
                   messages, max_iterations=40, cam_units=None,
                   camera_prior_px=1.0) -> Personalisation:
    K, C, M = U.shape[:3]
    n_j, n_seg = model.n_q - 7, len(model.segments)
    n_pose = 6 + n_j
    free = np.flatnonzero(available)
    prob = _Problem(model, rig, U, S, q_ref, size, free, cam_units)
    # Gaussian priors on the shared parameters (information, diagonal): size free in practice
    offset_std = np.where(model.offset_given[free], offset_prior_std, free_offset_std)
    g_prior_std = np.concatenate([[0.5], np.full(n_seg, length_prior_rel_std),
                                  np.repeat(offset_std, 3), np.full(prob.n_cam, camera_prior_px)])
    n_glob = g_prior_std.size
    # the world frame: the rig's rotation, shift and scale as a whole held (1e-3 px)
    gauge_info = np.zeros((n_glob, n_glob))
    if prob.n_cam:
        G = np.zeros((7, n_glob))
        G[:, n_glob - prob.n_cam:] = _gauge(rig, cam_units)
        gauge_info = G.T @ G / 1e-3**2
    p_prior_std = np.concatenate([np.full(6, np.inf), prior_std])     # poses: joints only
    p_prior_mean = np.concatenate([np.zeros(6), prior_mean])
    lo = np.concatenate([[-np.inf] * 6, model.limits[model.joint_slice, 0]])
    hi = np.concatenate([[np.inf] * 6, model.limits[model.joint_slice, 1]])
    P = np.concatenate([q_ref[:, model.position_slice], np.zeros((K, 3)),
                        q_ref[:, model.joint_slice]], 1)
    P = np.clip(P, lo, hi)
    g = np.zeros(n_glob)

    def robust(r):
        """Soft-L1 cost and IRLS weights per 2D point (a point is an outlier as a whole)."""
        z = (r**2).sum(-1) / loss_scale**2                             # (K, C, M)
        return loss_scale**2 * 2 * (np.sqrt(1 + z) - 1), 1 / np.sqrt(1 + z)

    def total_cost(P, g, r):
        rho, _ = robust(r)
        return (rho.sum() + (((P - p_prior_mean) / p_prior_std) ** 2).sum()
                + ((g / g_prior_std) ** 2).sum() + g @ gauge_info @ g) / 2

    def normal_equations(P, g, r):
        """IRLS Gauss-Newton blocks: per frame ``A (K, n_pose, n_pose)``, coupling
        ``B (K, n_pose, n_glob)``, shared ``Cg``, and the right-hand sides ``bl``, ``bg``."""
        Jl, Jg = prob.jacobians(P, g, r)
        _, wt = robust(r)
        W = np.repeat(wt, 2, axis=-1).reshape(K, -1, 1)                    # (K, C*M*2, 1)
        rf = r.reshape(K, -1, 1)
        # batched matrix products, not three-operand einsums (those loop naively: they were
        # 40% of a personalisation's time)
        JlW = np.swapaxes(Jl * W, 1, 2)                                    # (K, n_pose, R)
        A = JlW @ Jl
        A[:, np.arange(n_pose), np.arange(n_pose)] += 1 / p_prior_std**2
        B = JlW @ Jg
        JgW = Jg * W
        Cg = (JgW.reshape(-1, n_glob).T @ Jg.reshape(-1, n_glob) + np.diag(1 / g_prior_std**2)
              + gauge_info)
        bl = -(JlW @ rf)[..., 0] - (P - p_prior_mean) / p_prior_std**2
        bg = -JgW.reshape(-1, n_glob).T @ rf.reshape(-1) - g / g_prior_std**2 - gauge_info @ g
        return A, B, Cg, bl, bg

    def solve(P, g):
        r = prob.whitened(P, g)
        cost = total_cost(P, g, r)
        lam = 1e-3
        for _ in range(max_iterations):
            A, B, Cg, bl, bg = normal_equations(P, g, r)
            improved = False
            for _ in range(8):
                Ad = A.copy()                       # Levenberg-Marquardt: damp the diagonal
                Ad[:, np.arange(n_pose), np.arange(n_pose)] *= 1 + lam
                Cd = Cg + lam * np.diag(np.diag(Cg))
                AiB = np.linalg.solve(Ad, B)                           # (K, n_pose, n_glob)
                Aib = np.linalg.solve(Ad, bl[..., None])[..., 0]
                schur = Cd - B.reshape(-1, n_glob).T @ AiB.reshape(-1, n_glob)
                dg = np.linalg.solve(schur, bg - np.einsum("kij,ki->j", B, Aib))
                dP = Aib - np.einsum("kij,j->ki", AiB, dg)
                P_new, g_new = np.clip(P + dP, lo, hi), g + dg
                r_new = prob.whitened(P_new, g_new)
                c_new = total_cost(P_new, g_new, r_new)
                if c_new < cost:
                    improved = True
                    break
                lam *= 10
            if not improved:
                break
            done = (cost - c_new) < 1e-7 * cost
            P, g, r, cost, lam = P_new, g_new, r_new, c_new, max(lam / 10, 1e-7)
            if done:
                break
        return P, g, r, cost

    # two passes: the second whitens by each camera's noise as the first pass found it, so
    # that the answer does not depend on the sigma the points file happened to carry
    P, g, r, cost = solve(P, g)
    seen = np.isfinite(U).all(-1)
    n_obs = 2 * int(seen.sum())
    keep_dof = _kept_fraction(normal_equations(P, g, r)[0], p_prior_std, n_glob, n_obs)
    camera_sigma = _camera_noise(np.linalg.norm(r, axis=-1) * S, seen, keep_dof)
    if np.isfinite(camera_sigma).all():
        S = np.broadcast_to(camera_sigma[None, :, None], S.shape)
        prob = _Problem(model, rig, U, S, q_ref, size, free, cam_units)
        P, g, r, cost = solve(P, g)

    # ---- standard deviations of the shared parameters: the Schur complement at the solution,
    # with the DATA's information divided by their variance factor and the priors' left as
    # they are. The factor is the data's chi-square over the data's degrees of freedom, counted
    # as the camera noise counts them (``_kept_fraction``: the ridge fit's effective
    # parameters), so that the two agree. Scaling the priors too (as once, by the total cost
    # over n_obs - 6 K) gave a direction that only the prior holds (a body marker's offset,
    # which the body pose absorbs) 0.91 of its prior's spread, on a mismatched flight
    A, B, Cg, _, _ = normal_equations(P, g, r)
    keep_dof = _kept_fraction(A, p_prior_std, n_glob, n_obs)
    variance_factor = float(robust(r)[0].sum() / max(n_obs * keep_dof, 1.0))
    p_info, g_info = 1 / p_prior_std**2, 1 / g_prior_std**2
    A = (A - p_info * np.eye(n_pose)) / variance_factor + p_info * np.eye(n_pose)
    B = B / variance_factor
    g_info = np.diag(g_info) + gauge_info
    Cg = (Cg - g_info) / variance_factor + g_info
    AiB = np.linalg.solve(A, B)                                       # d pose / d shared
    schur = Cg - B.reshape(-1, n_glob).T @ AiB.reshape(-1, n_glob)
    cov_g = np.linalg.inv(schur)
    std_g = np.sqrt(np.clip(np.diag(cov_g), 0, None))
    scale, lengths, offsets = prob.unpack_global(g)
    q = prob.poses(P)
    # a bone's length is scale * L0 * exp(g): its log has the variance of log s + g
    idx = np.arange(1, 1 + n_seg)
    var_log = cov_g[0, 0] + np.diag(cov_g)[idx] + 2 * cov_g[0, idx]
    phys_lengths = scale * lengths
    lengths_std = phys_lengths * np.sqrt(np.clip(var_log, 0, None))
    offsets_std = np.full((M, 3), np.nan)
    offsets_std[free] = std_g[1 + n_seg:n_glob - prob.n_cam].reshape(-1, 3) * scale * model.scale
    # a length is determined by the recording when its sd is well below what the priors alone
    # leave: the length prior's, or for a bone that ends in a marker and carries nothing else
    # (d3-d5 tips, thumb, tibia) the split of the one sum the data see (length + that marker's
    # along-bone offset: exactly redundant) by the two priors. Against the length prior alone
    # those bones counted as determined (sd 5-6% < 7.5%) while they were the prior's guess
    floor = np.full(n_seg, length_prior_rel_std)
    for i, markers in length_redundant_markers(model).items():
        d = np.array([offset_std[np.searchsorted(free, m)] for m in markers if m in free])
        if d.size:      # left and right share the length: the offsets' mean is what trades
            rel_d = np.sum(d**-2) ** -0.5 / (model.scale * size * model.default_lengths[i])
            floor[i] = length_prior_rel_std * rel_d / np.hypot(length_prior_rel_std, rel_d)
    determined = tuple(model.segment_names[i] for i in range(n_seg)
                       if std_g[1 + i] < 0.5 * floor[i])
    # what the animal's own uncertainty does to a frame's pose: a pose fitted with the shared
    # parameters off by dg moves by -A^-1 B dg, so its covariance gains A^-1 B cov_g B^T A^-T;
    # averaged over the frames fitted (it is nearly a constant bias over a flight, which the
    # filter's own covariance cannot know)
    pose_var = np.einsum("kig,gh,kih->ki", AiB, cov_g, AiB).mean(0)          # (n_pose,)

    # ---- each camera's noise about the fitted animal (keep_dof as above)
    res_px = np.linalg.norm(r, axis=-1) * S                           # (K, C, M) px
    camera_sigma = _camera_noise(res_px, seen, keep_dof)
    rms = float(np.sqrt(np.mean(r[seen] ** 2)))
    new_rig = prob.rig_for(g)
    skin = _skin_sigma(model, new_rig, U, q, scale, lengths, offsets, camera_sigma)
    shift = None
    if prob.n_cam:
        xyz = model.marker_positions(q, lengths=lengths, scale=scale, offsets=offsets)
        moved = np.linalg.norm(new_rig.project(xyz) - rig.project(xyz), axis=-1)   # (K, C, M)
        moved = np.where(seen, moved, np.nan)
        shift = np.sqrt(np.nanmean(moved**2, axis=(0, 2)))
    animal = replace(model, scale=model.scale * float(scale)).personalised(
        lengths=phys_lengths, marker_offsets=offsets)
    return Personalisation(model=animal, lengths=phys_lengths, lengths_std=lengths_std,
                           offsets=offsets * animal.scale, offsets_std=offsets_std,
                           camera_sigma_px=camera_sigma, frames=frames, poses=q,
                           pose_std=np.sqrt(np.clip(pose_var, 0, None)),
                           marker_sigma_3d=skin,
                           rms_whitened=rms, determined=determined, messages=messages,
                           rig=new_rig if prob.n_cam else None, camera_shift_px=shift)
