"""The leg that both the plant and the controller's nominal model describe: its joints, the range
of motion the controller keeps it in, and the parameter table of its anthropometric model
(:meth:`~exo_afoftsmc.base.dynamics.LegParams.anthropometric`)."""
from __future__ import annotations

from typing import Any, Mapping

from exo_afoftsmc.base.dynamics import LegParams
from exo_afoftsmc.base.param_spec import ParamSpec

#: Joint names (hip, knee), matched by name on every topic (right leg, as the shipped gait).
JOINT_NAMES = ["hip_flexion_r", "knee_flexion_r"]

#: Soft range of motion [rad] (hip, knee): the controller's default safety limits, and the range a
#: reference must stay in. It lies inside the plant's joint stops.
SOFT_LOWER: tuple[float, float] = (-0.60, -0.08)
SOFT_UPPER: tuple[float, float] = (2.00, 2.30)

LEG_PARAMS = [
    ParamSpec("leg.height", 1.814, "subject height for Winter's segment tables [m]", 0.5, 2.5),
    ParamSpec("leg.mass", 72.6, "subject body mass [kg]", 10.0, 250.0),
    ParamSpec("leg.exo_thigh_mass", 0.0, "exoskeleton thigh link mass, uniform rod [kg]", 0.0, 50.0),
    ParamSpec("leg.exo_shank_mass", 0.0, "exoskeleton shank link mass, uniform rod [kg]", 0.0, 50.0),
]


def leg_params(p: Mapping[str, Any]) -> LegParams:
    """The leg's :class:`LegParams` from resolved ``leg.*`` parameters."""
    return LegParams.anthropometric(p["leg.height"], p["leg.mass"],
                                    p["leg.exo_thigh_mass"], p["leg.exo_shank_mass"])
