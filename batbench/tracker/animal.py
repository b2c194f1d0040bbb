"""The animal a Tracker follows: given (a personalisation, a model, an animal TOML) or learnt.

:func:`given_animal` reads what ``Tracker(animal=...)`` was given; :func:`learn_animal` is
``Tracker(personalise=...)``: the bone lengths and marker offsets estimated from the recording
(:func:`batbench.tracker.personalise.personalise`), and with them each camera's 2D noise;
:func:`animal_variances` is what the personalised animal's own uncertainty adds to the track's
angles and 3D markers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from batbench.tracker.noise_calibration import DATA_SOURCES

__all__ = ["Animal", "animal_variances", "given_animal", "learn_animal"]


class Animal(NamedTuple):
    """The animal of a tracker.

    Attributes
    ----------
    model : ArticulatedModel
        Its model (personalised, or as given).
    personalisation : Personalisation or None
        How it was estimated, when it was.
    skin_var : (n_marker,) ndarray or None
        3D variance of each marker's skin sliding, m² (shared by the marker's cameras).
    messages : list of str
        What to tell the user.
    rig : CameraRig or None
        The calibration refined from this recording, to track through (None: the one given).
    """

    model: object
    personalisation: object
    skin_var: np.ndarray | None
    messages: list
    rig: object = None


def given_animal(animal, model) -> Animal:
    """The animal filmed, from a Personalisation, a personalised model or an animal TOML.

    Parameters
    ----------
    animal : Personalisation, ArticulatedModel, str or Path
    model : ArticulatedModel
        The tracker's model (an animal TOML personalises it).
    """
    from batbench.tracker.personalise import Personalisation

    if isinstance(animal, Personalisation):
        return Animal(animal.model, animal, animal.marker_sigma_3d ** 2, [])
    if hasattr(animal, "marker_positions"):
        return Animal(animal, None, None, [])
    from batbench.io.animal import read_animal

    return Animal(read_animal(animal, model), None, None,
                  [f"bone lengths and marker offsets from {animal}"])


def learn_animal(model, rig, observations, available, joint_prior, *, required: bool,
                 noise_from_data: bool, refine_calibration: bool = False) -> Animal | None:
    """Estimate the animal's bones and markers from the observations (see personalise).

    Parameters
    ----------
    model : ArticulatedModel
    rig : CameraRig
    observations : tuple
        ``(frames, uv (F, C, M, 2), sigma (F, C, M), source (F, C, M))`` in model marker
        order (``Tracker._obs``). With ``noise_from_data`` the imported points' ``sigma``
        becomes their camera's estimated noise, in place (clicks keep theirs).
    available : (M,) bool ndarray
        Markers the recording has.
    joint_prior : (mean, std)
        The pose prior of the joints.
    required : bool
        Raise :class:`PersonalisationError` when the recording cannot personalise the model;
        otherwise return an unchanged animal that says why.
    noise_from_data : bool
    refine_calibration : bool
        Also refine the cameras (the returned animal's ``rig``).

    Returns
    -------
    Animal
        ``personalisation`` None when it was not personalised.
    """
    from batbench.tracker.personalise import PersonalisationError, personalise

    _, uv, sigma, source = observations
    try:
        p = personalise(model, rig, uv, sigma, available=available,
                        joint_prior_mean=joint_prior[0], joint_prior_std=joint_prior[1],
                        min_markers=min(6, int(available.sum())),
                        refine_cameras=refine_calibration)
    except PersonalisationError as exc:
        if required:
            raise
        return Animal(model, None, None, [f"not personalised: {exc}"])
    messages = [
        f"personalised on {p.frames.size} frames: bone lengths of "
        f"{', '.join(p.determined) or 'no bone'} determined by the recording (the others "
        f"lean on the priors: a bone ending in a marker only has its sum with that marker's "
        f"offset); residual {p.rms_whitened:.2f} sigma", *p.messages]
    if noise_from_data:
        # imported observations take their camera's estimated noise (clicks keep theirs)
        cam = np.where(np.isfinite(p.camera_sigma_px), p.camera_sigma_px, np.nan)
        imported = np.isin(source, DATA_SOURCES)
        sigma[imported] = np.broadcast_to(cam[None, :, None], sigma.shape)[imported]
        messages.append("2D noise per camera from the recording: " + ", ".join(
            f"{n} {s:.2f} px" for n, s in zip(rig.names, cam, strict=True)))
    if p.rig is not None:
        messages.append("calibration refined from the recording: each camera's image of the "
                        "animal moved by " + ", ".join(
                            f"{n} {s:.2f} px" for n, s in zip(rig.names, p.camera_shift_px,
                                                             strict=True)) + " (RMS)")
    return Animal(p.model, p, p.marker_sigma_3d ** 2, messages, p.rig)


def animal_variances(personalisation):
    """Variances the personalised animal's uncertainty adds to a track.

    Parameters
    ----------
    personalisation : Personalisation

    Returns
    -------
    angles : (n_angle,) ndarray
        deg²: body roll, pitch, yaw (from the rotation vector's), then the joints.
    markers : (n_marker, 3) ndarray
        m²: each offset's variance, spread evenly over the world axes.
    """
    p = personalisation
    pose = np.degrees(p.pose_std) ** 2
    angles = np.concatenate([pose[3:6], pose[6:]])
    offsets = np.nan_to_num(p.offsets_std) ** 2
    return angles, np.broadcast_to(offsets.mean(-1, keepdims=True), offsets.shape)
