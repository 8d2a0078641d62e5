"""One offline scenario, configured from the same YAML files the ROS nodes take.

:func:`load_scenario` reads ``config/<controller>.yaml`` (node ``exo_controller``),
``config/plant_sim.yaml`` overlaid with ``config/cases/<case>.yaml`` (node ``exo_plant_sim``)
and ``config/reference.yaml`` (node ``exo_reference``, overlaid with the case's ``exo_reference``
section if it has one: the session case), then the caller's overrides, and checks
every value against the node's full parameter table, node-only names included: a file that
the nodes would refuse is refused here too, and a file they take runs here unchanged.

:meth:`Scenario.build` gives the closed loop's three blocks and its length, as the nodes
would build them: the law and its nominal discrete model (eq 7-10, 15-21 or 49-52), the RK4
plant starting at x_d(0) + ``initial_offset``, the gait reference. The offline reference is
sampled analytically, so the reference node's publishing parameters (``duration``,
``window``, ``point_spacing``, ``sample_rate``) have no effect offline; they are still checked.

Nothing here imports rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterable, Mapping

from exo_afoftsmc.studies.closed_loop import RunResult, run
from exo_afoftsmc.base.config_files import (case_file, config_dir, node_parameters, read_yaml,
                                       resolve_file)
from exo_afoftsmc.control.config import CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS, build_controller
from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.base.param_spec import ParamSpec
from exo_afoftsmc.control.sliding_mode import ControlLaw
from exo_plant_sim.config import (PLANT_NODE_PARAMS, PLANT_PARAMS, initial_state, make_plant,
                                  plant_config)
from exo_plant_sim.plant import Plant
from exo_reference.config import (REFERENCE_CORE_PARAMS, REFERENCE_NODE_PARAMS, gait_config,
                                  reference_source, session_config)
from exo_reference.gait import GaitReference
from exo_reference.session import Session

#: Parameters every rclpy node accepts without declaring them (as ``ros_io`` does); dropped.
ROS_BUILTIN_PARAMS = ("use_sim_time", "start_type_description_service")

#: The three parts of a scenario: (node name, the node's full table, the core table).
PARTS: Mapping[str, tuple[str, list[ParamSpec], list[ParamSpec]]] = MappingProxyType({
    "controller": ("exo_controller", CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS),
    "plant": ("exo_plant_sim", PLANT_NODE_PARAMS, PLANT_PARAMS),
    "reference": ("exo_reference", REFERENCE_NODE_PARAMS, REFERENCE_CORE_PARAMS),
})

PLANT_FILE = "plant_sim"
REFERENCE_FILE = "reference"


def _frozen(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _thawed(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


@dataclass(frozen=True)
class Scenario:
    """Resolved flat ROS parameters of the three nodes (full node tables, lists as tuples),
    the case name and the simulated duration (the plant's ``duration`` parameter) [s]."""

    controller: Mapping[str, Any]
    plant: Mapping[str, Any]
    reference: Mapping[str, Any]
    case: str
    duration: float

    def __post_init__(self) -> None:
        for part in PARTS:
            frozen = MappingProxyType({k: _frozen(v) for k, v in getattr(self, part).items()})
            object.__setattr__(self, part, frozen)

    def __reduce__(self):
        return (Scenario, (dict(self.controller), dict(self.plant), dict(self.reference),
                           self.case, self.duration))

    @property
    def law_name(self) -> str:
        return str(self.controller["controller_type"])

    @property
    def dt(self) -> float:
        return float(self.plant["dt"])

    @property
    def steps(self) -> int:
        """Control periods to run: round(duration / T), as the plant node counts them."""
        return int(round(self.duration / self.dt))

    def core(self, part: str) -> dict[str, Any]:
        """The parameters of ``part`` that its core table knows (node-only names dropped)."""
        if part not in PARTS:
            raise ParameterError("part", "one of " + " | ".join(PARTS), part)
        values = getattr(self, part)
        return {s.name: _thawed(values[s.name]) for s in PARTS[part][2]}

    def check(self) -> None:
        """Build the configs (not the gait fit) so that rules across parameters, e.g. β odd/odd
        or 0 < 1 − σT < 1, fail here rather than at the first run (ParameterError)."""
        build_controller(self.core("controller"))
        plant_config(self.core("plant"))
        gait_config(self.core("reference"))
        session_config(self.core("reference"))

    def build(self) -> tuple[GaitReference | Session, ControlLaw, Plant, int]:
        """(gait, law, plant, steps): the plant starts at x_d(0) + ``initial_offset``
        (or at its explicit initial state when ``start_on_reference`` is false); with
        ``session.enabled`` the gait is the scripted :class:`Session` (standing at t = 0)."""
        gait, plant, steps = self.build_world()
        return gait, build_controller(self.core("controller")), plant, steps

    def build_world(self) -> tuple[GaitReference | Session, Plant, int]:
        """(gait, plant, steps) of :meth:`build`: the loop without its controller (a batched
        loop builds one controller for many scenarios)."""
        gait = reference_source(self.core("reference"))
        plant_p = self.core("plant")
        x0 = initial_state(plant_p, gait.sample(0.0).x_d)
        return gait, make_plant(plant_p, x0), self.steps

    def run(self) -> RunResult:
        """Build the loop and run it for :attr:`steps` periods."""
        gait, law, plant, steps = self.build()
        return run(gait, law, plant, steps)


def _check_layer(values: Mapping[str, Any], specs: Iterable[ParamSpec], node: str,
                 source: str) -> dict[str, Any]:
    """``values`` checked against ``specs``; unknown names refused, all of them named."""
    table = {s.name: s for s in specs}
    given = {k: v for k, v in values.items() if k not in ROS_BUILTIN_PARAMS}
    unknown = sorted(set(given) - set(table))
    if unknown:
        raise ParameterError(", ".join(unknown),
                             f"a known parameter of node {node} (unknown in {source}: "
                             f"{', '.join(unknown)})",
                             {k: given[k] for k in unknown})
    out: dict[str, Any] = {}
    for name, value in given.items():
        try:
            out[name] = table[name].check(value)
        except ParameterError as exc:
            raise ParameterError(exc.name, f"{exc.rule} (in {source})", exc.value) from None
    return out


def _resolve_part(part: str, layers: Iterable[tuple[str, Mapping[str, Any]]]) -> dict[str, Any]:
    node, specs, _ = PARTS[part]
    values = {s.name: s.check(s.default) for s in specs}
    for source, layer in layers:
        values.update(_check_layer(layer, specs, node, source))
    return values


#: Nodes a case overlay may configure besides the plant (a session case sets the reference).
CASE_NODES = ("exo_plant_sim", "exo_reference")


def _file_layer(path: Path, node: str, allowed: tuple[str, ...] | None = None,
                required: bool = True) -> tuple[str, dict[str, Any]]:
    """The flat parameters of ``node`` in ``path``, which must have a section for it unless
    not ``required``; with ``allowed``, sections for other nodes are refused (they would be
    silently ignored)."""
    own = ("/**", node, "/" + node)
    sections = list(read_yaml(path))
    if required and not any(k in sections for k in own):
        raise InputError(str(path), f"no section for node {node} (sections: "
                         f"{', '.join(map(str, sections)) or 'none'})")
    if allowed is not None:
        others = [str(k) for k in sections if str(k).lstrip("/") not in allowed and k != "/**"]
        if others:
            raise InputError(str(path), f"a case overlay holds {' and '.join(allowed)} "
                             f"parameters only (other sections: {', '.join(others)})")
    return str(path), node_parameters(path, node)


def _named_file(name_or_path: str | Path, what: str) -> Path:
    path = resolve_file(str(name_or_path))
    if not path.is_file():
        raise InputError(what, f"no parameter file '{name_or_path}' (looked for {path}; "
                         f"standard files are in {config_dir()})")
    return path


def load_scenario(controller: str = "afoftsmc", case: str = "nominal", *,
                  controller_file: str | Path | None = None, plant_file: str | Path | None = None,
                  reference_file: str | Path | None = None,
                  overrides: Mapping[str, Mapping[str, Any]] | None = None,
                  duration: float | None = None) -> Scenario:
    """The scenario the nodes would run with these files.

    ``controller`` names ``config/<controller>.yaml`` (or is a path) unless ``controller_file``
    is given; ``case`` names ``config/cases/<case>.yaml`` (or is a path), an ``exo_plant_sim``
    overlay on ``plant_file``. ``overrides`` = ``{"controller": {...}, "plant": {...},
    "reference": {...}}`` with flat ROS names, applied last; ``duration`` [s] sets the plant's
    ``duration``. Raises ParameterError (unknown or invalid parameter, naming it) or InputError
    (missing or malformed file); the dt of the three nodes must agree, as must their joint names.
    """
    overrides = dict(overrides or {})
    extra = sorted(set(overrides) - set(PARTS))
    if extra:
        raise ParameterError("overrides", "keys among " + ", ".join(PARTS), ", ".join(extra))
    for part, layer in overrides.items():
        if not isinstance(layer, Mapping):
            raise ParameterError(f"overrides.{part}", "a mapping of flat parameter names", layer)

    ctrl_path = _named_file(controller_file or controller, "controller")
    plant_path = _named_file(plant_file or PLANT_FILE, "plant")
    ref_path = _named_file(reference_file or REFERENCE_FILE, "reference")
    case_path = case_file(str(case))

    ctrl = _resolve_part("controller", [_file_layer(ctrl_path, "exo_controller"),
                                        ("overrides['controller']", overrides.get("controller", {}))])
    plant = _resolve_part("plant", [_file_layer(plant_path, "exo_plant_sim"),
                                    _file_layer(case_path, "exo_plant_sim", CASE_NODES),
                                    ("overrides['plant']", overrides.get("plant", {})),
                                    ("the duration argument",
                                     {} if duration is None else {"duration": duration})])
    ref = _resolve_part("reference", [_file_layer(ref_path, "exo_reference"),
                                      _file_layer(case_path, "exo_reference", CASE_NODES,
                                                  required=False),
                                      ("overrides['reference']", overrides.get("reference", {}))])

    for name in ("dt", "joint_names"):
        seen = {"controller": ctrl[name], "plant": plant[name], "reference": ref[name]}
        if len({repr(v) for v in seen.values()}) > 1:
            raise ParameterError(name, "the same value for controller, plant and reference", seen)

    scenario = Scenario(controller=ctrl, plant=plant, reference=ref, case=Path(case_path).stem,
                        duration=float(plant["duration"]))
    scenario.check()
    return scenario
