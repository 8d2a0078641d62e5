"""The reference generator's parameters, in one table, and the GaitConfig built from them."""
from __future__ import annotations

from typing import Any, Mapping

from exo_afoftsmc.base.param_spec import ParamSpec, resolve
from exo_afoftsmc.base.leg import JOINT_NAMES
from exo_reference.gait import LIMIT_LOWER, LIMIT_UPPER, GaitConfig, GaitReference
from exo_reference.gait_files import ANGLE_UNITS, side_of
from exo_reference.session import Session, SessionConfig

GAIT_PARAMS = [
    ParamSpec("gait.source", "builtin", "builtin (OpenSim subject01, right leg) or a .mot/.sto/.csv path"),
    ParamSpec("gait.hip_column", "", "hip column in the file ('' = auto-detect)"),
    ParamSpec("gait.knee_column", "", "knee column in the file ('' = auto-detect)"),
    ParamSpec("gait.angle_unit", "auto", "angle unit of the file", choices=ANGLE_UNITS),
    ParamSpec("gait.knee_sign", 0, "knee sign of the file: 0 = auto (from the data: in walking "
              "the knee is flexed most of the cycle), 1 = flexion positive, -1 = flexion negative "
              "(negated)", -1, 1),
    ParamSpec("gait.limit_lower", list(LIMIT_LOWER), "range of motion, lower [rad]: a reference "
              "below it is refused (default: the controller's soft limits)"),
    ParamSpec("gait.limit_upper", list(LIMIT_UPPER), "range of motion, upper [rad]: a reference "
              "above it is refused (default: the controller's soft limits)"),
    ParamSpec("gait.period", 0.0, "gait-cycle period of the data [s] (0 = builtin value / estimate)",
              0.0, 100.0),
    ParamSpec("gait.harmonics", 10, "Fourier harmonics of the periodic fit", 1, 200),
    ParamSpec("gait.cadence_scale", 1.0, "cadence factor (1.2 = 20 % faster)", 0.05, 10.0),
    ParamSpec("gait.rom_scale", 1.0, "range-of-motion factor about the cycle mean", 0.01, 5.0),
    ParamSpec("gait.step_height_scale", 1.0, "knee swing factor: the knee's flexion above its most "
              "extended angle of the cycle (more flexion in swing lifts the foot higher)", 0.1, 5.0),
    ParamSpec("gait.ramp_time", 0.0, "smooth ramp-in from standing [s] (0 = none)", 0.0, 600.0),
    ParamSpec("gait.phase", 0.0, "gait-cycle phase at t = 0 (0 = right heel strike)", 0.0, 0.999999),
    ParamSpec("dt", 0.001, "control period T [s]", 1e-5, 0.1),
    ParamSpec("joint_names", list(JOINT_NAMES), "joint names (hip, knee); their _r / _l suffix "
              "picks a gait file's side"),
]


_SESSION_DEFAULTS = SessionConfig()

#: The session state machine (exo_reference/session.py); off, the node plays the periodic gait.
SESSION_PARAMS = [
    ParamSpec("session.enabled", False, "run a therapy session (standing, starting, walking, "
              "stopping; ~/start, ~/stop, live cadence/ROM/step height) instead of the periodic "
              "gait from t = 0; needs window > 0"),
    ParamSpec("session.script", "", "unattended session, items separated by ';': 'stand <s>', "
              "'walk <cycles> [cadence=x] [rom=x] [step_height=x]', 'stop' ('' = wait for ~/start)"),
    ParamSpec("session.standing", list(_SESSION_DEFAULTS.standing), "standing posture (hip, knee) "
              "[rad]; the reference holds it in standing"),
    ParamSpec("session.start_steps", _SESSION_DEFAULTS.start_steps, "ramp from standing into the "
              "gait [steps = half gait cycles]", 0.25, 100.0),
    ParamSpec("session.stop_steps", _SESSION_DEFAULTS.stop_steps, "ramp from the gait into the "
              "standing posture [steps]", 0.25, 100.0),
    ParamSpec("session.stop_phases", list(_SESSION_DEFAULTS.stop_phases), "gait phases in [0, 1) "
              "where a stop may begin (0 = right heel strike: finish the cycle; add 0.5 for the "
              "left heel strike)", length=None),
    ParamSpec("session.change_time", _SESSION_DEFAULTS.change_time, "ramp of a live cadence, ROM "
              "or step-height change [s]", 0.05, 600.0),
    ParamSpec("session.command_lead", _SESSION_DEFAULTS.command_lead, "a command takes effect "
              "this long after it is received [s] (the reference must reach the controller first)",
              0.0, 10.0),
]


def gait_config(overrides: Mapping[str, Any] | None = None) -> GaitConfig:
    p = resolve(GAIT_PARAMS, {k: v for k, v in (overrides or {}).items()
                              if not k.startswith("session.")})
    return GaitConfig(source=p["gait.source"], hip_column=p["gait.hip_column"] or None,
                      knee_column=p["gait.knee_column"] or None, angle_unit=p["gait.angle_unit"],
                      side=side_of(p["joint_names"]), knee_sign=p["gait.knee_sign"],
                      limit_lower=tuple(p["gait.limit_lower"]),
                      limit_upper=tuple(p["gait.limit_upper"]),
                      period=p["gait.period"] or None, harmonics=p["gait.harmonics"],
                      cadence_scale=p["gait.cadence_scale"], rom_scale=p["gait.rom_scale"],
                      step_height_scale=p["gait.step_height_scale"],
                      ramp_time=p["gait.ramp_time"], phase=p["gait.phase"], dt=p["dt"])


def session_config(values: Mapping[str, Any]) -> SessionConfig:
    """The SessionConfig of the flat ``session.*`` parameters (defaults for those missing)."""
    names = {s.name for s in SESSION_PARAMS}
    p = resolve(SESSION_PARAMS, {k: v for k, v in values.items() if k in names})
    return SessionConfig(standing=tuple(p["session.standing"]),
                         start_steps=p["session.start_steps"], stop_steps=p["session.stop_steps"],
                         stop_phases=tuple(p["session.stop_phases"]),
                         change_time=p["session.change_time"],
                         command_lead=p["session.command_lead"], script=p["session.script"])


def reference_source(values: Mapping[str, Any]) -> GaitReference | Session:
    """What the reference node plays with these flat parameters: a Session when
    ``session.enabled``, else the periodic GaitReference."""
    gait = gait_config({s.name: values[s.name] for s in GAIT_PARAMS if s.name in values})
    if values.get("session.enabled", False):
        return Session(gait, session_config(values))
    return GaitReference(gait)


REFERENCE_CORE_PARAMS = GAIT_PARAMS + SESSION_PARAMS

REFERENCE_NODE_PARAMS = REFERENCE_CORE_PARAMS + [
    ParamSpec("duration", 3.1, "length of the published trajectory when window = 0 [s]", 0.01, 1e6),
    ParamSpec("window", 0.0, "> 0: publish rolling windows of this length ahead of the clock [s]",
              0.0, 3600.0),
    ParamSpec("point_spacing", 0.001, "time between trajectory points [s]", 1e-4, 1.0),
    ParamSpec("sample_rate", 100.0, "rate of the sampled JointState reference [Hz] (0 = off)",
              0.0, 10000.0),
    ParamSpec("session.stop_on", ["fault", "e-stop", "stale states"], "controller modes on "
              "/diagnostics that force a session to standing with the reference frozen",
              length=None),
]
