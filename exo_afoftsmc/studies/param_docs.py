"""Writes docs/parameters.md from the parameter tables, so the documentation cannot drift:
``python -m exo_afoftsmc.studies.param_docs [OUT]`` (a unit test checks the committed file is current)."""
from __future__ import annotations

import sys
from pathlib import Path

from exo_afoftsmc.control.config import CONTROLLER_NODE_PARAMS
from exo_afoftsmc.base.param_spec import ParamSpec
from exo_plant_sim.config import PLANT_NODE_PARAMS
from exo_afoftsmc.views.foxglove_bridge import BRIDGE_PARAMS
from exo_reference.config import REFERENCE_NODE_PARAMS

NODES = (("exo_controller", "config/afoftsmc.yaml, csmc.yaml, ftsmc.yaml (the paper); "
          "afoftsmc_hardware.yaml, csmc_hardware.yaml, ftsmc_hardware.yaml (a robot)", CONTROLLER_NODE_PARAMS),
         ("exo_plant_sim", "config/plant_sim.yaml (+ config/cases/*.yaml), robot_ros2_control.yaml",
          PLANT_NODE_PARAMS),
         ("exo_reference", "config/reference.yaml", REFERENCE_NODE_PARAMS),
         ("exo_foxglove", "none (command line: exo_experiment --foxglove [PORT])", BRIDGE_PARAMS))


def _rule(spec: ParamSpec) -> str:
    if spec.choices:
        return " \\| ".join(spec.choices)
    if spec.low is None and spec.high is None:
        return ""
    return f"[{spec.low}, {spec.high}]"


def _default(spec: ParamSpec) -> str:
    value = spec.default
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value).replace("inf", ".inf")


def render() -> str:
    out = ["# Node parameters", "",
           "Generated from the parameter tables by `python -m exo_afoftsmc.studies.param_docs`; every",
           "parameter is declared with this description and range (rclpy enforces the range; the",
           "configs' own rules, e.g. β = q/p both odd, are checked when the node starts and when a",
           "parameter is set at run time).", ""]
    for node, files, specs in NODES:
        out += [f"## {node}", "", f"Files: {files}", "",
                "| parameter | default | range / choices | meaning |", "|---|---|---|---|"]
        for s in specs:
            out.append(f"| `{s.name}` | `{_default(s)}` | {_rule(s)} | {s.description.replace('|', chr(92) + '|')} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "docs" / "parameters.md"
    path.write_text(render())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
