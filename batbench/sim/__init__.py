"""Synthetic flights (DESIGN.md ``sim`` layer): independent truth for the tracker.

``wingbeat`` makes joint trajectories, ``corridor_rig`` a camera rig around the flight,
``render_frame(s)`` 8-bit camera frames with the truth of visibility, and ``simulate`` a whole
sequence folder. ``sim`` never imports ``batbench.tracker``.
"""

from batbench.sim.kinematics import DEFAULT_JOINT_WAVES as DEFAULT_JOINT_WAVES
from batbench.sim.kinematics import MANOEUVRES as MANOEUVRES
from batbench.sim.kinematics import Flight as Flight
from batbench.sim.kinematics import FlightConfig as FlightConfig
from batbench.sim.kinematics import JointWave as JointWave
from batbench.sim.kinematics import vary_config as vary_config
from batbench.sim.kinematics import wingbeat as wingbeat
from batbench.sim.kinematics import wingbeat_phase as wingbeat_phase
from batbench.sim.render import Appearance as Appearance
from batbench.sim.render import RenderConfig as RenderConfig
from batbench.sim.render import RenderedFrame as RenderedFrame
from batbench.sim.render import View as View
from batbench.sim.render import exposure_poses as exposure_poses
from batbench.sim.render import frame_generators as frame_generators
from batbench.sim.render import interpolate_poses as interpolate_poses
from batbench.sim.render import make_appearance as make_appearance
from batbench.sim.render import rasterize as rasterize
from batbench.sim.render import render_frame as render_frame
from batbench.sim.render import render_frames as render_frames
from batbench.sim.render import render_view as render_view
from batbench.sim.render import surface_depth_at as surface_depth_at
from batbench.sim.rig import CAMERA_DIRECTIONS as CAMERA_DIRECTIONS
from batbench.sim.rig import CalibrationPerturbation as CalibrationPerturbation
from batbench.sim.rig import corridor_rig as corridor_rig
from batbench.sim.rig import fit_focal as fit_focal
from batbench.sim.rig import perturb_rig as perturb_rig
from batbench.sim.sequence import SimulationConfig as SimulationConfig
from batbench.sim.sequence import SimulationConfigError as SimulationConfigError
from batbench.sim.sequence import SimulationPlan as SimulationPlan
from batbench.sim.sequence import TrueAnimal as TrueAnimal
from batbench.sim.sequence import add_outliers as add_outliers
from batbench.sim.sequence import draw_animal as draw_animal
from batbench.sim.sequence import prepare as prepare
from batbench.sim.sequence import simulate as simulate
from batbench.sim.sequence import simulate_observations as simulate_observations
