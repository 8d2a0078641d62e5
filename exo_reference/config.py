"""The reference generator's parameters, in one table, and the GaitConfig built from them."""
from __future__ import annotations

from typing import Any, Mapping

from exo_afoftsmc.param_spec import ParamSpec, resolve
from exo_plant_sim.config import JOINT_NAMES
from exo_reference.gait import ANGLE_UNITS, LIMIT_LOWER, LIMIT_UPPER, GaitConfig, side_of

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
    ParamSpec("gait.ramp_time", 0.0, "smooth ramp-in from standing [s] (0 = none)", 0.0, 600.0),
    ParamSpec("gait.phase", 0.0, "gait-cycle phase at t = 0 (0 = right heel strike)", 0.0, 0.999999),
    ParamSpec("dt", 0.001, "control period T [s]", 1e-5, 0.1),
    ParamSpec("joint_names", list(JOINT_NAMES), "joint names (hip, knee); their _r / _l suffix "
              "picks a gait file's side"),
]


def gait_config(overrides: Mapping[str, Any] | None = None) -> GaitConfig:
    p = resolve(GAIT_PARAMS, overrides)
    return GaitConfig(source=p["gait.source"], hip_column=p["gait.hip_column"] or None,
                      knee_column=p["gait.knee_column"] or None, angle_unit=p["gait.angle_unit"],
                      side=side_of(p["joint_names"]), knee_sign=p["gait.knee_sign"],
                      limit_lower=tuple(p["gait.limit_lower"]),
                      limit_upper=tuple(p["gait.limit_upper"]),
                      period=p["gait.period"] or None, harmonics=p["gait.harmonics"],
                      cadence_scale=p["gait.cadence_scale"], rom_scale=p["gait.rom_scale"],
                      ramp_time=p["gait.ramp_time"], phase=p["gait.phase"], dt=p["dt"])


REFERENCE_NODE_PARAMS = GAIT_PARAMS + [
    ParamSpec("duration", 3.1, "length of the published trajectory when window = 0 [s]", 0.01, 1e6),
    ParamSpec("window", 0.0, "> 0: publish rolling windows of this length ahead of the clock [s]",
              0.0, 3600.0),
    ParamSpec("point_spacing", 0.001, "time between trajectory points [s]", 1e-4, 1.0),
    ParamSpec("sample_rate", 100.0, "rate of the sampled JointState reference [Hz] (0 = off)",
              0.0, 10000.0),
]
