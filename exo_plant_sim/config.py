"""The plant simulator's parameters, in one table, and the configs built from them."""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from exo_afoftsmc.base.dynamics import LegParams
from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.base.leg import JOINT_NAMES, LEG_PARAMS, leg_params
from exo_afoftsmc.base.param_spec import ParamSpec, resolve
from exo_afoftsmc.base.realtime import REALTIME_PARAMS
from exo_plant_sim.disturbance import DISTURBANCE_KINDS, DisturbanceConfig
from exo_plant_sim.opensim_plant import DEFAULT_MODEL, MUSCLE_MODES, OpenSimPlantConfig
from exo_plant_sim.plant import Plant, PlantConfig

#: Plant backends (parameter ``model``): the two-link RK4 plant, or the OpenSim leg.
PLANT_MODELS = ("two_link", "opensim")

#: Two-link-only parameters, which the OpenSim plant cannot honour: with model = opensim they
#: must keep their defaults (a changed value would otherwise be silently ignored).
TWO_LINK_ONLY = ("leg.height", "leg.mass", "leg.exo_thigh_mass", "leg.exo_shank_mass",
                 "substeps", "mass_scale", "inertia_scale", "com_scale")

PLANT_PARAMS = LEG_PARAMS + [
    ParamSpec("joint_names", list(JOINT_NAMES), "joint names (hip, knee), matched by name"),
    ParamSpec("dt", 0.001, "control period T [s]", 1e-5, 0.1),
    ParamSpec("substeps", 10, "RK4 sub-steps per period", 1, 1000),
    ParamSpec("duration", 3.0, "simulated seconds to run, then stop and exit 0", 0.001, 1e6),
    ParamSpec("mass_scale", 1.0, "plant masses / nominal (model mismatch)", 0.1, 10.0),
    ParamSpec("inertia_scale", 1.0, "plant COM inertias / nominal", 0.1, 10.0),
    ParamSpec("com_scale", 1.0, "plant COM distances / nominal", 0.1, 2.0),
    ParamSpec("damping", [0.0, 0.0], "unmodelled joint viscous damping [N·m·s/rad]"),
    ParamSpec("stiffness", [0.0, 0.0], "unmodelled passive joint stiffness [N·m/rad]"),
    ParamSpec("torque_limit", [math.inf, math.inf], "actuator saturation [N·m] (.inf = none)"),
    ParamSpec("joint_lower", [-0.70, -0.10], "hard stops, lower [rad]"),
    ParamSpec("joint_upper", [2.10, 2.40], "hard stops, upper [rad]"),
    ParamSpec("disturbance", "sin_k", "τ_d: sin_k (paper eq 53, k = step) | sin_t | constant | none",
              choices=DISTURBANCE_KINDS),
    ParamSpec("disturbance_amplitude", [5.0, -5.0], "τ_d amplitude per joint [N·m]"),
    ParamSpec("disturbance_omega", 1.0, "τ_d angular frequency for sin_t [rad/s]", 1e-6, 1e5),
    ParamSpec("start_on_reference", True,
              "start at the reference's first point (+ initial_offset) instead of initial_position"),
    ParamSpec("initial_offset", [0.0, 0.0], "added to the initial joint angles [rad]"),
    ParamSpec("initial_position", [0.0, 0.0], "initial joint angles if not start_on_reference [rad]"),
    ParamSpec("initial_velocity", [0.0, 0.0], "initial joint velocities if not start_on_reference [rad/s]"),
    ParamSpec("model", "two_link",
              "plant backend: two_link (RK4 of eq 3, Winter's segments) | opensim (the OpenSim "
              "musculoskeletal leg; needs the opensim extra, see docs/opensim.md)",
              choices=PLANT_MODELS),
    ParamSpec("opensim.model_file", "",
              "model = opensim: the .osim file (empty = the shipped Gait10dof18musc subject01 leg)"),
    ParamSpec("opensim.muscles", "remove",
              "model = opensim: remove (no muscles) | passive (right-leg muscles kept, zero excitation)",
              choices=MUSCLE_MODES),
    ParamSpec("opensim.accuracy", 1e-7,
              "model = opensim: integrator relative accuracy (Runge-Kutta-Merson, error-controlled)",
              1e-12, 1e-3),
]


#: Plant node time modes (parameter ``time_mode``).
TIME_MODES = ("lockstep", "realtime", "ros2_control")

#: The exo_plant_sim node's full table: the core parameters plus the node-only ones.
PLANT_NODE_PARAMS = PLANT_PARAMS + [
    ParamSpec("time_mode", "lockstep",
              "lockstep (simulated time) | realtime (1 kHz wall timer) | ros2_control (a "
              "ros2_control robot: controller_manager + joint_state_broadcaster + "
              "JointGroupEffortController on the wall clock)", choices=TIME_MODES),
    ParamSpec("min_subscribers", 1, "start once /joint_states has this many subscribers", 0, 1000),
    ParamSpec("clock_period", 0.01,
              "lockstep and realtime: simulated time between /clock messages [s], a multiple of "
              "dt (0 = every step); the suite's sim-time nodes need none finer: the controller's "
              "time is the state stamps, the reference publishes samples at 100 Hz", 0.0, 10.0),
    ParamSpec("clock_subscribers", 0,
              "... and /clock this many (recorder and sim-time nodes); ros2_control: ignored",
              0, 1000),
    ParamSpec("autostart", True, "start when matched; false: wait for the ~/start service"),
    ParamSpec("resend_period", 1.0, "lockstep: re-send the state if no command after this [s wall]",
              0.01, 3600.0),
    ParamSpec("lockstep_timeout", 10.0,
              "lockstep: fail the run (exit 1) after this long without a command [s wall]",
              0.001, 3600.0),
    ParamSpec("command_timeout", 0.02,
              "realtime: apply safe_torque while the held command is older than this [s]",
              0.0005, 3600.0),
    ParamSpec("safe_torque", "zero", "torque when commands are stale or unusable: zero | damping",
              choices=("zero", "damping")),
    ParamSpec("safe_damping", [2.0, 1.0], "damping gains for safe_torque = damping [N·m·s/rad]"),
    ParamSpec("ros2_control.joints", list(JOINT_NAMES),
              "ros2_control: every joint /joint_states reports, in this order (the robot's joints "
              "in URDF order, any number); must hold joint_names, the others report 0",
              length=None),
    ParamSpec("ros2_control.command_joints", list(JOINT_NAMES),
              "ros2_control: the JointGroupEffortController's joints, the order of the values on "
              "/effort_controller/commands; exactly the joints of joint_names, in any order"),
    ParamSpec("ros2_control.command_timeout", 0.0,
              "ros2_control: robot-side watchdog, apply safe_torque while the newest accepted "
              "command is older than this [s]; 0 = off, as in ros2_control (ros2_controllers#95)",
              0.0, 3600.0),
    *REALTIME_PARAMS,
]


def plant_config(overrides: Mapping[str, Any] | None = None) -> PlantConfig:
    """PlantConfig from plant parameters (defaults + overrides, unknown names refused)."""
    p = resolve(PLANT_PARAMS, overrides)
    truth = leg_params(p).scaled(p["mass_scale"], p["inertia_scale"], p["com_scale"])
    truth = LegParams(**{**truth.__dict__, "damping": tuple(p["damping"]),
                         "stiffness": tuple(p["stiffness"])})
    return PlantConfig(params=truth, dt=p["dt"], substeps=p["substeps"],
                       torque_limit=tuple(p["torque_limit"]),
                       joint_lower=tuple(p["joint_lower"]), joint_upper=tuple(p["joint_upper"]),
                       disturbance=DisturbanceConfig(p["disturbance"],
                                                     tuple(p["disturbance_amplitude"]),
                                                     p["disturbance_omega"]))


def opensim_config(overrides: Mapping[str, Any] | None = None) -> OpenSimPlantConfig:
    """OpenSimPlantConfig from plant parameters (defaults + overrides, unknown names refused).
    Refuses a two-link-only parameter (:data:`TWO_LINK_ONLY`) set away from its default."""
    p = resolve(PLANT_PARAMS, overrides)
    defaults = resolve(PLANT_PARAMS)
    for name in TWO_LINK_ONLY:
        if p[name] != defaults[name]:
            raise ParameterError(name, f"its default {defaults[name]!r} with model = opensim "
                                 "(a two-link plant parameter; the OpenSim model has its own "
                                 "segments and integrator)", p[name])
    return OpenSimPlantConfig(
        model_file=p["opensim.model_file"] or str(DEFAULT_MODEL),
        muscles=p["opensim.muscles"], accuracy=p["opensim.accuracy"], dt=p["dt"],
        torque_limit=tuple(p["torque_limit"]),
        joint_lower=tuple(p["joint_lower"]), joint_upper=tuple(p["joint_upper"]),
        disturbance=DisturbanceConfig(p["disturbance"], tuple(p["disturbance_amplitude"]),
                                      p["disturbance_omega"]),
        damping=tuple(p["damping"]), stiffness=tuple(p["stiffness"]))


def make_plant(overrides: Mapping[str, Any] | None, x0: np.ndarray | None = None):
    """The plant that parameter ``model`` names, started at ``x0``: a two-link
    :class:`~exo_plant_sim.plant.Plant` or an
    :class:`~exo_plant_sim.opensim_plant.OpenSimPlant` (same interface). The OpenSim one needs
    the ``opensim`` package (InputError with the install command otherwise)."""
    p = resolve(PLANT_PARAMS, overrides)
    if p["model"] == "opensim":
        from exo_plant_sim.opensim_plant import OpenSimPlant
        return OpenSimPlant(opensim_config(overrides), x0)
    return Plant(plant_config(overrides), x0)


def initial_state(overrides: Mapping[str, Any] | None, reference_x0: np.ndarray | None) -> np.ndarray:
    """x(0): the reference's first state plus ``initial_offset``, or the explicit one."""
    p = resolve(PLANT_PARAMS, overrides)
    if p["start_on_reference"]:
        if reference_x0 is None:
            raise InputError("initial_state", "start_on_reference needs the reference's first state")
        x0 = np.array(reference_x0, dtype=float)
        x0[:2] += p["initial_offset"]
        return x0
    return np.array(p["initial_position"] + p["initial_velocity"], dtype=float)
