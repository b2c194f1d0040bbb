"""Simulate a whole sequence folder: flight, rig, rendered videos, truth and observations.

``simulate(out, SimulationConfig(...))`` writes the folder of DESIGN.md's data contract:

* ``sequence.toml`` (with a ``[simulation]`` table: seed and every configuration used),
* ``calibration.toml`` (``batbench.io.write_calibration``),
* ``cam0/000000.png`` ... folders (default) or ``cam0.mkv`` ... lossless FFV1 videos,
* ``truth.nc`` (``q``, ``joint_angle`` in degrees, ``marker_xyz``, the true 2D ``uv`` of every
  marker, in or out of view, and ``visible`` as decided by the renderer's depth test),
* ``observations.nc``: the true 2D positions plus Gaussian noise (``observation_sigma`` px)
  where the marker is visible, with a fraction ``miss_rate`` of those views dropped at random
  (``source = Source.SIMULATED``, ``sigma`` per observation), and initialisation clicks
  ``click_uv(camera, marker, uv_axis)`` / ``click_sigma(camera, marker)`` at frame
  ``click_frame`` (noise ``click_sigma`` px, only for visible markers).

The folder is assembled in a temporary sibling and renamed into place at the end, so an
interrupted run never leaves a half-written sequence. The same seed gives the same sequence.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from batbench.errors import InputError, SequenceError
from batbench.io.calibration import write_calibration
from batbench.io.sequence import write_netcdf, write_sequence_toml
from batbench.io.video import VideoWriter, write_image_folder
from batbench.model import load
from batbench.schema import Source, annotate, observations_dataset, truth_dataset
from batbench.sim.kinematics import FlightConfig, wingbeat
from batbench.sim.render import RenderConfig, render_frames
from batbench.sim.rig import corridor_rig

__all__ = ["SimulationConfig", "SimulationPlan", "prepare", "simulate", "simulate_observations"]


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that defines a simulated sequence (frozen).

    Attributes
    ----------
    n_frames : int
    n_camera : int
    size : (int, int)
        Image (width, height), px.
    seed : int
        Root seed: flight variation, camera placement, sensor noise, observation noise and
        clicks each draw from their own child of ``numpy.random.SeedSequence(seed)``.
    model : str
        Articulated model name or path.
    distortion : bool
        Mild barrel + tangential lens distortion on every camera.
    camera_distance : float
        Distance of the cameras from the centre of the flight volume, m.
    vary : bool
        Vary the flight configuration with the seed (:func:`batbench.sim.vary_config`).
    flight : FlightConfig
        Flight parameters (frame rate and manoeuvres included).
    render : RenderConfig
    observation_sigma : float
        Standard deviation of the noise of the simulated 2D observations, px.
    miss_rate : float
        Fraction of visible marker views dropped at random from the observations.
    click_sigma : float
        Standard deviation of the initialisation clicks, px.
    click_frame : int
        Frame of the clicks.
    video : str
        ``"png"`` (one folder of PNG images per camera, the default: fast random access) or
        ``"mkv"`` (one lossless FFV1 video per camera, about 20% smaller); see
        :mod:`batbench.io.video` for the measurements.
    name : str
        Sequence name (default: the output folder's name).
    animal_scale : float
        Size of the simulated animal relative to the model's default (1 = the model's bone
        lengths); the tracker must estimate it.
    """

    n_frames: int = 240
    n_camera: int = 4
    size: tuple[int, int] = (1024, 1024)
    seed: int = 7
    model: str = "bat52"
    distortion: bool = False
    camera_distance: float = 1.6
    vary: bool = True
    flight: FlightConfig = field(default_factory=FlightConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    observation_sigma: float = 0.5
    miss_rate: float = 0.1
    click_sigma: float = 1.5
    click_frame: int = 0
    video: str = "png"
    name: str = ""
    animal_scale: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        if self.n_frames < 1:
            raise InputError(f"n_frames must be at least 1; got {self.n_frames}")
        if self.video not in ("mkv", "png"):
            raise InputError(f"video must be 'mkv' or 'png'; got {self.video!r}")
        if not 0 <= self.miss_rate < 1:
            raise InputError(f"miss_rate must lie in [0, 1); got {self.miss_rate}")
        if not 0 <= self.click_frame < self.n_frames:
            raise InputError(f"click_frame {self.click_frame} is not a frame of a "
                             f"{self.n_frames}-frame sequence")


def _config_toml(config: SimulationConfig, realised_flight: FlightConfig) -> dict:
    """The [simulation] table: TOML-safe description of every setting used."""

    def plain(obj):
        out = {}
        for f in dataclasses.fields(obj):
            if f.name == "joint_waves":
                continue
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                continue
            if isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    table = plain(config)
    table["flight"] = plain(realised_flight)
    table["flight"]["joint_waves"] = {
        name: {"mean_deg": w.mean, "amplitude_deg": list(w.amplitude), "peak_rad": list(w.peak)}
        for name, w in realised_flight.joint_waves}
    table["render"] = plain(config.render)
    return table


def simulate_observations(uv, visible, *, sigma: float, miss_rate: float, rng):
    """Noisy 2D observations of the true ``uv (F, C, M, 2)`` where ``visible (F, C, M)``.

    Returns
    -------
    observed_uv : (F, C, M, 2) ndarray
        NaN where not observed (hidden, out of view or missed).
    observed_sigma : (F, C, M) ndarray
        ``sigma`` where observed, NaN elsewhere.
    source : (F, C, M) int8 ndarray
        ``Source.SIMULATED`` where observed, ``Source.NONE`` elsewhere.
    """
    rng = np.random.default_rng(rng)
    uv = np.asarray(uv, dtype=float)
    keep = np.asarray(visible, dtype=bool) & (rng.random(uv.shape[:-1]) >= miss_rate)
    noisy = uv + rng.normal(0.0, sigma, size=uv.shape)
    observed = np.where(keep[..., None], noisy, np.nan)
    obs_sigma = np.where(keep, float(sigma), np.nan)
    source = np.where(keep, int(Source.SIMULATED), int(Source.NONE)).astype(np.int8)
    return observed, obs_sigma, source


@dataclass(frozen=True)
class SimulationPlan:
    """What :func:`simulate` renders, before rendering: model, flight, rig and noise seeds.

    Attributes
    ----------
    config : SimulationConfig
    model : ArticulatedModel
    flight : Flight
        Poses ``q (n_frames, n_q)`` and the realised flight configuration.
    rig : CameraRig
    render_seed, observation_seed, click_seed : numpy.random.SeedSequence
        Seeds of the sensor noise (per frame: ``render_frames(..., rng=render_seed)``), of the
        observation noise and misses, and of the clicks.
    """

    config: SimulationConfig
    model: object
    flight: object
    rig: object
    render_seed: np.random.SeedSequence
    observation_seed: np.random.SeedSequence
    click_seed: np.random.SeedSequence


def prepare(config: SimulationConfig | None = None) -> SimulationPlan:
    """Flight and rig of a simulation, deterministic in ``config.seed`` (no rendering).

    ``SeedSequence(config.seed)`` has five children: flight variation, camera placement, sensor
    noise, observation noise and clicks. The rig frames every marker of every frame.
    """
    config = SimulationConfig() if config is None else config
    model = load(config.model)
    s_flight, s_rig, s_render, s_obs, s_click = np.random.SeedSequence(config.seed).spawn(5)
    flight = wingbeat(model, config.n_frames, config=config.flight,
                      rng=np.random.default_rng(s_flight) if config.vary else None)
    rig = corridor_rig(model.marker_positions(flight.q, scale=config.animal_scale),
                       n_camera=config.n_camera,
                       size=config.size, distance=config.camera_distance,
                       distortion=config.distortion, rng=np.random.default_rng(s_rig))
    return SimulationPlan(config=config, model=model, flight=flight, rig=rig,
                          render_seed=s_render, observation_seed=s_obs, click_seed=s_click)


def simulate(out, config: SimulationConfig | None = None, *, overwrite: bool = False,
             progress: bool = False) -> Path:
    """Simulate a flight and write it as a sequence folder.

    Parameters
    ----------
    out : str or Path
        Folder to create.
    config : SimulationConfig, optional
    overwrite : bool, keyword-only
        Replace an existing folder (otherwise an existing non-empty ``out`` is an error).
    progress : bool, keyword-only
        Show a tqdm progress bar over the frames.

    Returns
    -------
    Path
        ``out``; open it with :func:`batbench.io.open_sequence`.
    """
    from tqdm.auto import tqdm

    config = SimulationConfig() if config is None else config
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise SequenceError(f"{out}: folder exists and is not empty (remove it or pass "
                            "overwrite=True / --overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    plan = prepare(config)
    model, flight, rig = plan.model, plan.flight, plan.rig
    fps = flight.config.fps
    marker_xyz = model.marker_positions(flight.q, scale=config.animal_scale)
    gen_obs = np.random.default_rng(plan.observation_seed)
    gen_click = np.random.default_rng(plan.click_seed)
    n_frames, n_cam, n_marker = config.n_frames, len(rig), model.n_marker
    names = list(rig.names)
    video_names = [f"{c}.mkv" if config.video == "mkv" else c for c in names]

    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        visible = np.zeros((n_frames, n_cam, n_marker), dtype=bool)
        uv = np.zeros((n_frames, n_cam, n_marker, 2))
        frames = render_frames(model, flight.q, rig, config=config.render,
                               rng=plan.render_seed, scale=config.animal_scale)
        bar = tqdm(frames, total=n_frames, desc=f"simulate {out.name}", unit="frame",
                   disable=not progress)
        if config.video == "mkv":
            writers = [VideoWriter(tmp / v, fps=fps) for v in video_names]
            try:
                for f, rendered in enumerate(bar):
                    for k, w in enumerate(writers):
                        w.write(rendered.images[k])
                    visible[f], uv[f] = rendered.visible, rendered.uv
                for w in writers:
                    w.close()
            except BaseException:
                for w in writers:
                    w.abort()
                raise
        else:
            # PNG encoding releases the GIL: one thread per camera
            with ThreadPoolExecutor(max_workers=n_cam) as pool:
                for f, rendered in enumerate(bar):
                    jobs = [pool.submit(write_image_folder, tmp / v, [rendered.images[k]],
                                        start=f) for k, v in enumerate(video_names)]
                    visible[f], uv[f] = rendered.visible, rendered.uv
                    for job in jobs:
                        job.result()
        bar.close()

        frame_index = np.arange(n_frames)
        sim_table = _config_toml(config, flight.config)
        config_text = tomli_w.dumps({"simulation": sim_table})
        common = dict(frames=frame_index, fps=fps, cameras=names, markers=model.marker_names,
                      model=model.name, seed=int(config.seed), config=config_text)
        truth = truth_dataset(flight.q, np.degrees(model.joint_angles(flight.q)), marker_xyz,
                              uv, visible, dof_names=model.dof_names,
                              angle_names=model.angle_names, **common)
        observed, obs_sigma, source = simulate_observations(
            uv, visible, sigma=config.observation_sigma, miss_rate=config.miss_rate,
            rng=gen_obs)
        obs = observations_dataset(observed, obs_sigma, source, click_frame=config.click_frame,
                                   **common)
        cf = config.click_frame
        click_vis = visible[cf]
        clicks = uv[cf] + gen_click.normal(0.0, config.click_sigma, size=uv[cf].shape)
        obs["click_uv"] = (("camera", "marker", "uv_axis"),
                           np.where(click_vis[..., None], clicks, np.nan))
        obs["click_sigma"] = (("camera", "marker"),
                              np.where(click_vis, float(config.click_sigma), np.nan))
        obs = annotate(obs)

        write_calibration(rig, tmp / "calibration.toml",
                          metadata={"source": "batbench simulate", "seed": int(config.seed)})
        write_netcdf(truth, tmp / "truth.nc")
        write_netcdf(obs, tmp / "observations.nc")
        write_sequence_toml(tmp, name=config.name or out.name, fps=fps, model=model.name,
                            n_frames=n_frames, cameras=names, videos=video_names,
                            markers=model.marker_names, observations="observations.nc",
                            truth="truth.nc", extra={"simulation": sim_table})
        if out.exists():
            if not overwrite and any(out.iterdir()):
                raise SequenceError(f"{out}: folder appeared while simulating; not replaced")
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        tmp.chmod(0o755)
        for item in tmp.iterdir():
            if item.is_file():
                item.chmod(0o644)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
