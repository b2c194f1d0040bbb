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

The reprojection residuals at the solution also give each camera's 2D noise (a robust,
degrees-of-freedom-corrected RMS), which the tracker uses instead of an assumed 0.5 px: it
holds what the rigid model cannot follow (skin sliding) as well as the digitising noise, which
is what the filter's innovations will see.
"""

from __future__ import annotations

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
                max_epipolar_sigma=8.0, progress=False) -> Personalisation:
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
    return _bundle_adjust(model, rig, U, S, frames, q_ref, size, prior_mean, ba_std,
                          available, offset_prior_std, free_offset_std, length_prior_rel_std,
                          loss_scale, tuple(messages))


class _Problem:
    """The bundle adjustment's residuals, batched over frames and finite-difference probes.

    Parameters per frame ``p (K, 6 + n_joint)``: body position, rotation vector about the
    frame's starting orientation, joint angles. Shared ``g (n_glob,)``: log overall size, log
    ratio of each bone to the model's, offsets of the markers the recording has (metres at the
    model's scale).
    """

    def __init__(self, model, rig, U, S, q_ref, size, free):
        self.model, self.rig, self.U, self.q_ref, self.size, self.free = (
            model, rig, U, q_ref, size, free)
        self.w = np.where(np.isfinite(U).all(-1), 1.0 / S, 0.0)             # (K, C, M)
        self.U0 = np.nan_to_num(U)
        self.n_seg = len(model.segments)
        self.L0 = model.default_lengths
        self.base_offsets = model.offsets

    def unpack_global(self, g):
        """``g (..., n_glob)`` -> scale (...), lengths (..., n_seg), offsets (..., M, 3)."""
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
        scale, lengths, offsets = self.unpack_global(g)
        q = self.poses(P)
        xyz = self.model.marker_positions(q, lengths=lengths[..., None, :],
                                          scale=scale[..., None], offsets=offsets[..., None, :,
                                                                                  :])
        return (self.rig.project(xyz) - self.U0) * self.w[..., None]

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
        if self.free.size:
            scale, lengths, offsets = self.unpack_global(g)
            q = self.poses(P)
            xyz = self.model.marker_positions(q, lengths=lengths, scale=scale,
                                              offsets=offsets)                 # (K, M, 3)
            f = self.free
            rot = self.model.marker_rotations(q, scale=scale)[:, f]           # (K, F, 3, 3)
            Jp = projection_jacobian(self.rig, xyz[:, f])                     # (K, C, F, 2, 3)
            d = np.einsum("kcfai,kfij->kcfaj", Jp, rot) * (
                scale * self.model.scale * self.w[:, :, f])[..., None, None]
            block = np.zeros((K, r0.shape[1], self.model.n_marker, 2, f.size, 3))
            block[:, :, f, :, np.arange(f.size), :] = np.moveaxis(d, 2, 0)
            Jg[..., n_fd:] = block.reshape(K, -1, f.size * 3)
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
                   messages, max_iterations=40) -> Personalisation:
    K, C, M = U.shape[:3]
    n_j, n_seg = model.n_q - 7, len(model.segments)
    n_pose = 6 + n_j
    free = np.flatnonzero(available)
    prob = _Problem(model, rig, U, S, q_ref, size, free)
    # Gaussian priors on the shared parameters (information, diagonal): size free in practice
    offset_std = np.where(model.offset_given[free], offset_prior_std, free_offset_std)
    g_prior_std = np.concatenate([[0.5], np.full(n_seg, length_prior_rel_std),
                                  np.repeat(offset_std, 3)])
    n_glob = g_prior_std.size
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
                + ((g / g_prior_std) ** 2).sum()) / 2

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
        Cg = JgW.reshape(-1, n_glob).T @ Jg.reshape(-1, n_glob) + np.diag(1 / g_prior_std**2)
        bl = -(JlW @ rf)[..., 0] - (P - p_prior_mean) / p_prior_std**2
        bg = -JgW.reshape(-1, n_glob).T @ rf.reshape(-1) - g / g_prior_std**2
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
        prob = _Problem(model, rig, U, S, q_ref, size, free)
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
    Cg = (Cg - np.diag(g_info)) / variance_factor + np.diag(g_info)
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
    offsets_std[free] = std_g[1 + n_seg:].reshape(-1, 3) * scale * model.scale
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
    skin = _skin_sigma(model, rig, U, q, scale, lengths, offsets, camera_sigma)
    animal = replace(model, scale=model.scale * float(scale)).personalised(
        lengths=phys_lengths, marker_offsets=offsets)
    return Personalisation(model=animal, lengths=phys_lengths, lengths_std=lengths_std,
                           offsets=offsets * animal.scale, offsets_std=offsets_std,
                           camera_sigma_px=camera_sigma, frames=frames, poses=q,
                           pose_std=np.sqrt(np.clip(pose_var, 0, None)),
                           marker_sigma_3d=skin,
                           rms_whitened=rms, determined=determined, messages=messages)
