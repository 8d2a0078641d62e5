"""The controller's parameters, in one table, and the law and nominal model built from them.

Defaults are the paper's section 3.4; the values the paper leaves open (GL memory L, the
baselines' q_c) have documented defaults (README, "Choices the paper leaves open")."""
from __future__ import annotations

import math
from typing import Any, Mapping

from exo_afoftsmc.control.delay import DELAY_COMPENSATIONS, StatePredictor
from exo_afoftsmc.control.disturbance_observer import DISTURBANCE_OBSERVERS, DisturbanceObserver, DobConfig
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.param_spec import ParamSpec, resolve
from exo_afoftsmc.base.realtime import REALTIME_PARAMS
from exo_afoftsmc.control.safety import SAFE_TORQUES, SafeController, SafetyConfig, SafetyFilter
from exo_afoftsmc.control.sliding_mode import (CONTROLLER_TYPES, AfoftsmcConfig, ControlLaw, CsmcConfig,
                                       FtsmcConfig, LawConfigs, make_law)
from exo_afoftsmc.base.leg import JOINT_NAMES, LEG_PARAMS, leg_params
from exo_afoftsmc.base.dynamics import DISCRETIZATIONS, DiscreteModel, DiscreteModelConfig

SAFETY_PARAMS = [
    ParamSpec("torque_limit", [120.0, 80.0], "torque saturation per joint [N·m] (.inf = none)"),
    ParamSpec("torque_rate_limit", [math.inf, math.inf], "torque rate limit per joint [N·m/s] (.inf = none)"),
    ParamSpec("soft_lower", [-0.60, -0.08], "range-of-motion guard, lower soft limits [rad]"),
    ParamSpec("soft_upper", [2.00, 2.30], "range-of-motion guard, upper soft limits [rad]"),
    ParamSpec("guard_horizon", 0.05, "the guard acts on q + q̇·horizon [s]", 0.0, 1.0),
    ParamSpec("guard_stiffness", [200.0, 100.0], "guard spring back into range [N·m/rad]"),
    ParamSpec("guard_damping", [10.0, 5.0], "guard damping [N·m·s/rad]"),
    ParamSpec("velocity_limit", [8.0, 12.0], "velocity guard threshold [rad/s] (.inf = none)"),
    ParamSpec("velocity_damping", [5.0, 3.0], "velocity guard damping above the threshold [N·m·s/rad]"),
    ParamSpec("safe_torque", "zero", "safe torque: zero | damping (−safe_damping·q̇)", choices=SAFE_TORQUES),
    ParamSpec("safe_damping", [2.0, 1.0], "damping of the safe torque [N·m·s/rad]"),
]

_MODEL = [ParamSpec("model." + s.name.split(".", 1)[1], s.default,
                    "nominal model: " + s.description, s.low, s.high) for s in LEG_PARAMS]

CONTROLLER_PARAMS = [
    ParamSpec("controller_type", "afoftsmc", "control law", choices=CONTROLLER_TYPES),
    ParamSpec("joint_names", list(JOINT_NAMES), "joint names (hip, knee), matched by name"),
    ParamSpec("dt", 0.001, "control period T [s]", 1e-5, 0.1),
    ParamSpec("model.discretization", "euler", "nominal discrete model (math.md §2)",
              choices=DISCRETIZATIONS),
    *_MODEL,
    ParamSpec("afoftsmc.c1", [15.0, 10.0], "linear surface gain c1 (eq 15)"),
    ParamSpec("afoftsmc.c2", [100.0, 100.0], "fractional surface gain c2 (eq 15)"),
    ParamSpec("afoftsmc.lambda", -1.7, "GL order λ (< 0: fractional integral)", -5.0, 5.0),
    ParamSpec("afoftsmc.beta_q", 3, "β = beta_q / beta_p, both odd, p > q > 0", 1, 99),
    ParamSpec("afoftsmc.beta_p", 5, "β = beta_q / beta_p, both odd, p > q > 0", 1, 99),
    ParamSpec("afoftsmc.epsilon", 500.0, "ε of the adaptive gain P (eq 19)", 1e-9, 1e9),
    ParamSpec("afoftsmc.m", 2.0, "m of the adaptive gain P (eq 19)", 1e-9, 100.0),
    ParamSpec("afoftsmc.delta", 160.0, "δ of Φ = δ|s| (eq 19)", 1e-9, 1e9),
    ParamSpec("afoftsmc.sigma", [0.6, 0.6], "σ of Q = 1 − σT (eq 19)"),
    ParamSpec("afoftsmc.alpha", 0.5, "α of the reaching law, 0 < α < 1 (eq 19)", 0.0, 1.0),
    ParamSpec("afoftsmc.memory", 100, "GL memory L in steps (not given in the paper)", 1, 1_000_000),
    ParamSpec("afoftsmc.predict_fractional", False,
              "use D^λ at k+1 (predicted e1(k+1)) in u_eq instead of the paper's D^λ(k) (eq 18)"),
    ParamSpec("afoftsmc.epsilon_scale", 0.0,
              "0 = the paper's fixed ε; > 0: ε(k) = epsilon_scale · RMS of s per joint over "
              "epsilon_window (so that P = 1 − exp(−(s/ε)^2m) moves in (0, 1) during a run)",
              0.0, 1e6),
    ParamSpec("afoftsmc.epsilon_window", 0.05,
              "epsilon_scale > 0: time constant of the exponential moving average of s² "
              "whose root is the RMS of s [s]", 1e-6, 3600.0),
    ParamSpec("csmc.c", [15.0, 10.0], "surface gain c (eq 50)"),
    ParamSpec("csmc.eps_c", [0.01, 0.01], "switching gain ε_c (eq 49)"),
    ParamSpec("csmc.q_c", 50.0, "Gao reaching-law rate q_c, 0 < 1 − q_c T < 1 (not given)", 0.0, 1e6),
    ParamSpec("ftsmc.c1", [15.0, 10.0], "linear surface gain c_fc1 (eq 52)"),
    ParamSpec("ftsmc.c2", [0.05, 0.05], "terminal surface gain c_fc2 (eq 52)"),
    ParamSpec("ftsmc.alpha", 0.5, "terminal power α (eq 52)", 0.0, 1.0),
    ParamSpec("ftsmc.eps_c", [0.01, 0.01], "switching gain ε_c (eq 51)"),
    ParamSpec("ftsmc.q_c", 50.0, "Gao reaching-law rate q_c (not given)", 0.0, 1e6),
    ParamSpec("ftsmc.literal_eq51", False, "use eq (51) as printed (unstable) instead of the corrected form"),
    *SAFETY_PARAMS,
    ParamSpec("delay_compensation", "none", "none | predict | adaptive: compute the law on the "
              "state predicted over the delay with the nominal model and the commands sent (for "
              "the one-sample delay of real hardware; the paper's configs use none); predict: "
              "delay_steps periods for every state; adaptive (node in real time): per state, the "
              "update that follows the command's expected arrival (at least delay_steps; offline "
              "and in simulated time = predict)",
              choices=DELAY_COMPENSATIONS),
    ParamSpec("delay_steps", 1, "delay_compensation predict: control periods of delay to "
              "predict over (1 = a command applied from the next update); adaptive: the least",
              1, 20),
    ParamSpec("delay_margin", 0.0002, "delay_compensation adaptive: a command must be published "
              "this long [s] before the robot's update to act from it (delivery and the robot's "
              "own latency)", 0.0, 0.1),
    ParamSpec("disturbance_observer", "none", "none | dob: subtract the one-step-delayed "
              "estimate of the torque disturbance (nominal model, low-passed at dob_bandwidth) "
              "from the law's command, before the safety filter; with delay_compensation predict "
              "it takes the command sent delay_steps + 1 periods ago as the one applied, and the "
              "prediction includes the estimate (the paper's configs use none)",
              choices=DISTURBANCE_OBSERVERS),
    ParamSpec("dob_bandwidth", 20.0, "disturbance_observer dob: cut-off f_c of its first-order "
              "low-pass [Hz], a = exp(−2π f_c dt); at most 1/(2 dt)", 0.001, 1e5),
]

#: The exo_controller node's full table: the core parameters plus the node-only ones.
CONTROLLER_NODE_PARAMS = CONTROLLER_PARAMS + [
    ParamSpec("trigger", "state", "state: answer every joint state | timer: own 1 kHz timer on the latest state",
              choices=("state", "timer")),
    ParamSpec("publish_internals", True, "publish the law's internals every step"),
    ParamSpec("autostart", True, "configure and activate at start (false: wait for the "
              "lifecycle transitions, e.g. ros2 lifecycle set /exo_controller configure)"),
    ParamSpec("recorders", 0, "answer states only once this many recorders (nodes subscribed to "
              "the internals) are matched on every output, so they miss nothing (0 = don't wait)",
              0, 100),
    ParamSpec("state_timeout", 0.05, "real time (use_sim_time false): joint states older than "
              "this [s] make the controller command the safe torque", 0.0005, 60.0),
    ParamSpec("recovery", "auto", "after a stale-state or e-stop fault: auto (resume when data "
              "returns / e-stop clears) | manual (only after ~/enable true)", choices=("auto", "manual")),
    ParamSpec("start_enabled", True, "start enabled (else wait for ~/enable true)"),
    ParamSpec("time_jump_threshold", 0.1, "a state stamped this much [s] before the last one is "
              "a time reset (memory cleared), a smaller step back is rejected as out of order",
              0.0, 3600.0),
    *REALTIME_PARAMS,
]


_ROS_NAME = {"beta": "beta_q/beta_p", "beta_q": "beta_q", "beta_p": "beta_p"}


def _named(prefix: str, cls, **kwargs):
    """Build a law config; a rule it breaks is reported under the ROS parameter name."""
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        if exc.name == "dt":
            raise
        raise ParameterError(f"{prefix}.{_ROS_NAME.get(exc.name, exc.name)}", exc.rule,
                             exc.value) from None


def law_configs(p: Mapping[str, Any]) -> LawConfigs:
    dt = p["dt"]
    return LawConfigs(
        afoftsmc=_named(
            "afoftsmc", AfoftsmcConfig,
            c1=tuple(p["afoftsmc.c1"]), c2=tuple(p["afoftsmc.c2"]), lam=p["afoftsmc.lambda"],
            beta_q=p["afoftsmc.beta_q"], beta_p=p["afoftsmc.beta_p"],
            epsilon=p["afoftsmc.epsilon"], m=p["afoftsmc.m"], delta=p["afoftsmc.delta"],
            sigma=tuple(p["afoftsmc.sigma"]), alpha=p["afoftsmc.alpha"],
            memory=p["afoftsmc.memory"], predict_fractional=p["afoftsmc.predict_fractional"],
            epsilon_scale=p["afoftsmc.epsilon_scale"], epsilon_window=p["afoftsmc.epsilon_window"],
            dt=dt),
        csmc=_named("csmc", CsmcConfig, c=tuple(p["csmc.c"]), eps_c=tuple(p["csmc.eps_c"]),
                    q_c=p["csmc.q_c"], dt=dt),
        ftsmc=_named("ftsmc", FtsmcConfig, c1=tuple(p["ftsmc.c1"]), c2=tuple(p["ftsmc.c2"]),
                     alpha=p["ftsmc.alpha"], eps_c=tuple(p["ftsmc.eps_c"]), q_c=p["ftsmc.q_c"],
                     literal_eq51=p["ftsmc.literal_eq51"], dt=dt))


def nominal_model(p: Mapping[str, Any]) -> DiscreteModel:
    legs = {"leg." + k.split(".", 1)[1]: v for k, v in p.items() if k.startswith("model.")}
    params = leg_params({**legs})
    return DiscreteModel(DiscreteModelConfig(dt=p["dt"], method=p["model.discretization"],
                                             params=params))


def safety_config(p: Mapping[str, Any]) -> SafetyConfig:
    names = [s.name for s in SAFETY_PARAMS]
    return SafetyConfig(**{n: tuple(p[n]) if isinstance(p[n], list) else p[n] for n in names},
                        dt=p["dt"])


def observer_config(p: Mapping[str, Any]) -> DobConfig:
    """The disturbance observer's config: it takes the command sent ``delay_steps`` + 1
    periods ago as applied when the delay is compensated, the previous one otherwise."""
    delay = p["delay_steps"] if p["delay_compensation"] != "none" else 0
    return DobConfig(bandwidth=p["dob_bandwidth"], delay_steps=delay, dt=p["dt"])


def build_controller(overrides: Mapping[str, Any] | None = None,
                     batch: int | None = None) -> SafeController:
    """The law followed by its safety filter, as the controller node runs it. ``batch`` = B:
    one controller stepping B runs of this configuration at once (x (B, 4), ref fields (B, 2),
    u (B, 2)); ``adaptive`` delay compensation is then ``predict`` (offline)."""
    p = resolve(CONTROLLER_PARAMS, overrides)
    model = nominal_model(p)
    law = make_law(p["controller_type"], model, law_configs(p), batch)
    predictor = (StatePredictor(model, p["delay_steps"], batch)
                 if p["delay_compensation"] != "none" else None)
    dob_config = observer_config(p)        # checked even when the observer is off
    observer = (DisturbanceObserver(model, dob_config, batch)
                if p["disturbance_observer"] == "dob" else None)
    return SafeController(law, SafetyFilter(safety_config(p), batch), predictor, observer)


def build_law(overrides: Mapping[str, Any] | None = None, batch: int | None = None) -> ControlLaw:
    """The law named by ``controller_type`` with its nominal model, from controller parameters
    (``batch``: as :func:`build_controller`)."""
    p = resolve(CONTROLLER_PARAMS, overrides)
    configs = law_configs(p)
    return make_law(p["controller_type"], nominal_model(p), configs, batch)
