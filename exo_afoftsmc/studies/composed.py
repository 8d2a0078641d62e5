"""The reference, controller and plant nodes composed in one process, one executor.

The same node classes as the separate processes (``exo_reference.node.ReferenceNode``,
``exo_afoftsmc.controller.node.ControllerNode``, ``exo_plant_sim.node.PlantSimNode``), with the
same parameter files given by ``--params-file`` (each file's sections are addressed by node
name, so every node takes its own). Messages between the nodes still go through the
middleware, so a recorder in another process sees every topic as usual; what composition
removes is two of the three process hops of each lockstep step.

    python -m exo_afoftsmc.studies.composed [--controller NAME] [--case CASE] [--duration S]
                                    [--time-mode lockstep|realtime] [--recorders N]
                                    [-p NODE:NAME=VALUE ...]

Runs until the plant has finished its ``duration`` (or on SIGINT) and exits with the plant's
code. ``--recorders N`` says how many recorders (``exo_record`` processes) to wait for, as
``exo_experiment`` does for its one recorder. The parameter files and the per-node values are
those ``exo_experiment`` gives the separate nodes.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import yaml

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import case_file, config_dir
from exo_afoftsmc.base.errors import ExoError, ParameterError
from exo_afoftsmc.base.param_spec import split_override
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES

ROLES = {"reference": "exo_reference", "controller": "exo_controller", "plant": "exo_plant_sim"}


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="exo_composed", description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", choices=CONTROLLER_TYPES, default="afoftsmc")
    ap.add_argument("--case", default="nominal", help="a standard case or a case YAML file")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: plant_sim.yaml)")
    ap.add_argument("--time-mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--recorders", type=int, default=0,
                    help="recorder processes to wait for before the plant starts (default 0)")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME=VALUE",
                    help="override for reference|controller|plant, e.g. controller:afoftsmc.memory=1000")
    args = ap.parse_args(list(argv))
    if args.duration is not None and not args.duration > 0:
        ap.error("--duration must be > 0")
    if args.recorders < 0:
        ap.error("--recorders must be >= 0")
    args.overrides = {}
    for item in args.param:
        try:
            role, name, value = split_override(item, ROLES, "NODE")
            args.overrides.setdefault(role, {})[name] = yaml.safe_load(value)
        except (ParameterError, yaml.YAMLError) as exc:
            ap.error(str(exc))
    return args


def node_values(args: argparse.Namespace) -> dict[str, dict[str, object]]:
    """The per-node values exo_experiment passes with ``-p``, plus the user's overrides."""
    sim = args.time_mode == "lockstep"
    rec = args.recorders
    values: dict[str, dict[str, object]] = {
        "reference": {"use_sim_time": sim},
        "controller": {"use_sim_time": sim, "recorders": rec},
        "plant": {"time_mode": args.time_mode, "min_subscribers": 1 + rec,
                  # reference and controller take /clock in lockstep; in one process they
                  # are matched with the plant like any other subscriber
                  "clock_subscribers": (2 + rec) if sim else 0},
    }
    if args.duration:
        values["reference"]["duration"] = args.duration + 0.1
        values["plant"]["duration"] = args.duration
    for role, items in args.overrides.items():
        values[role].update(items)
    return values


def params_files(args: argparse.Namespace, overlay: Path) -> list[Path]:
    cfg = config_dir()
    return [cfg / "reference.yaml", cfg / f"{args.controller}.yaml", cfg / "plant_sim.yaml",
            case_file(args.case), overlay]


def write_overlay(values: dict[str, dict[str, object]], path: Path) -> Path:
    """One params file with a section per node (a ``-p`` would reach all three nodes)."""
    data = {ROLES[role]: {"ros__parameters": _nested(v)} for role, v in values.items()}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _nested(flat: dict[str, object]) -> dict[str, object]:
    out: dict[str, object] = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def run(args: argparse.Namespace) -> int:
    # Imported here so that --help works without building anything.
    from exo_afoftsmc.controller.node import ControllerNode
    from exo_plant_sim.node import PlantSimNode
    from exo_reference.node import ReferenceNode

    with tempfile.TemporaryDirectory(prefix="exo_composed_") as tmp:
        overlay = write_overlay(node_values(args), Path(tmp) / "overlay.yaml")
        ros_args = ["exo_composed", "--ros-args"]
        for f in params_files(args, overlay):
            ros_args += ["--params-file", str(f)]
        return ros_io.run_nodes([ReferenceNode, ControllerNode, PlantSimNode], ros_args)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        case_file(args.case)
    except ExoError as exc:
        print(f"exo_composed: {exc}", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(run(args))


if __name__ == "__main__":
    main()
