"""The command line of the Monte-Carlo robustness study (``exo_experiment --monte-carlo``,
which :mod:`exo_afoftsmc.studies.experiment` hands over to :func:`main`):

    exo_experiment --monte-carlo N --seed S [--workers W] [--output DIR] [--duration S]
                   [--gait FILE ...] [-p PART:NAME=VALUE ...] [--variants NAME ...]
                   [--no-sweep] [--no-figures]

N draws (:mod:`~exo_afoftsmc.studies.monte_carlo.study`) of every controller (the paper's
three, or ``--variants``: :mod:`~exo_afoftsmc.studies.monte_carlo.variants`), then, unless
``--no-sweep``, the sensitivity sweep (:mod:`~exo_afoftsmc.studies.monte_carlo.sweep`), on W
worker processes; the report and tables under DIR
(:mod:`~exo_afoftsmc.studies.monte_carlo.report`). ``-p PART:NAME=VALUE`` (PART = controller |
plant | reference | sensor) fixes a value for every draw, after the draw.

Exit status: 0 (diverged and saturated runs are results, not failures), 2 on bad arguments
or parameters, 130 on Ctrl-C. Pure numpy; nothing here imports rclpy.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence, TextIO

from exo_afoftsmc.base.errors import ExoError
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_afoftsmc.studies.monte_carlo.execution import run_study
from exo_afoftsmc.studies.monte_carlo.report import write_outputs
from exo_afoftsmc.studies.monte_carlo.study import (
    CONTROLLERS, MOT_TRIAL, PARTS, SENSOR_PARAMS, Study, UsageError, sensor_config)
from exo_afoftsmc.studies.monte_carlo.tables import accounting_table, summary_table
from exo_afoftsmc.studies.monte_carlo.variants import VARIANT_OPTIONS, parse_variant, parse_variants
from exo_afoftsmc.studies.offline import parse_override
from exo_afoftsmc.studies.scenario import load_scenario
from exo_reference.gait import GaitConfig, GaitReference

PROG = "exo_experiment --monte-carlo"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` (exit status 2 in :func:`main`)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    """The options of ``exo_experiment --monte-carlo``."""
    p = _Parser(prog=PROG, description="Monte-Carlo robustness study of AFOFTSMC, CSMC and "
                "FTSMC on the offline loop (no ROS processes), plus a sensitivity sweep.",
                formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog="variant options (--variants LAW+OPTION+...):\n" + "\n".join(
                    f"  +{o:<9} {text.replace('`', '')}"
                    + (f" ({', '.join(laws)} only)" if laws else "")
                    for o, (_, laws, text) in VARIANT_OPTIONS.items()))
    p.add_argument("--monte-carlo", type=int, required=True, metavar="N", help="number of draws")
    p.add_argument("--seed", type=int, required=True, metavar="S", help="seed (>= 0)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="W",
                   help="worker processes (default: all cores)")
    p.add_argument("--output", type=Path, metavar="DIR",
                   help="output directory (default bags/monte_carlo_<timestamp>)")
    p.add_argument("--duration", type=float, default=3.0, metavar="S",
                   help="simulated seconds per run (default 3, the paper's)")
    p.add_argument("--gait", nargs="+", metavar="FILE",
                   help="user gait trials (.mot/.sto/.csv) drawn beside the builtin gait "
                        "(default: the shipped subject01_walk1_ik.mot)")
    p.add_argument("-p", "--param", action="append", default=[], metavar="PART:NAME=VALUE",
                   help="fix a value in every draw, PART = controller | plant | reference | sensor")
    p.add_argument("--variants", nargs="+", metavar="NAME",
                   help="the controllers to run: LAW[+OPTION...], LAW one of "
                        + ", ".join(CONTROLLER_TYPES) + ", OPTION one of "
                        + ", ".join(VARIANT_OPTIONS) + " (default: "
                        + " ".join(CONTROLLERS) + "), e.g. afoftsmc csmc afoftsmc+predict")
    p.add_argument("--no-sweep", action="store_true", help="skip the sensitivity sweep")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    return p


def parse_fixed(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """-p values: controller/plant/reference as in exo_offline, sensor:NAME=number."""
    fixed: dict[str, dict[str, Any]] = {}
    for text in items:
        part, sep, rest = text.partition(":")
        name = rest.partition("=")[0].removesuffix(":").strip()
        if part == "controller" and name == "controller_type":
            raise UsageError(f"-p {text!r}: the study runs every controller")
        if part == "sensor":
            raw = rest.partition("=")[2]
            if "=" not in rest or name not in SENSOR_PARAMS:
                raise UsageError(f"-p {text!r}: expected sensor:NAME=VALUE with NAME one of "
                                 + ", ".join(SENSOR_PARAMS))
            try:
                value = float(raw)
            except ValueError:
                raise UsageError(f"-p {text!r}: the value must be a number") from None
            if name in ("encoder_bits", "delay"):
                if not value.is_integer() or value < 0:
                    raise UsageError(f"-p {text!r}: {name} must be a whole number >= 0")
                value = int(value)
            fixed.setdefault("sensor", {})[name] = value
            continue
        if sep and part not in PARTS:
            raise UsageError(f"-p {text!r}: unknown part {part!r} (one of {', '.join(PARTS)})")
        part, name, value = parse_override(text)
        fixed.setdefault(part, {})[name] = value
    if "sensor" in fixed:
        try:
            sensor_config(fixed["sensor"])
        except ExoError as exc:
            raise UsageError(f"-p sensor: {exc}") from None
    return fixed


def _check(study: Study) -> None:
    """Fail before any work if a value, file or gait cannot be used (ParameterError etc.),
    or a variant sets a parameter that ``-p controller:`` fixes too."""
    fixed_controller = set(study.fixed.get("controller", {}))
    for name in study.controllers:
        variant = parse_variant(name)
        clash = sorted(fixed_controller & set(variant.parameters))
        if clash:
            raise UsageError(f"--variants {name} sets {', '.join(clash)}, which -p controller: "
                             "fixes too: drop one of them")
        params = study.draw(0)
        # a delay-following option is checked with a delay, even if draw 0 has none
        sensor = {**params["sensor"], "delay": max(1, int(params["sensor"].get("delay", 0)))}
        controller = {**params["controller"], **variant.overrides({**params, "sensor": sensor})}
        load_scenario(variant.law, "nominal", duration=study.duration,
                      overrides={"controller": controller, "plant": params.get("plant", {}),
                                 "reference": params.get("reference", {})})
    sensor_config(study.draw(0)["sensor"])
    fixed_source = study.fixed.get("reference", {}).get("gait.source")
    for source in [fixed_source] if fixed_source else study.gait_files:
        GaitReference(GaitConfig(source=str(source)))


def main(argv: Sequence[str] | None = None, out: TextIO | None = None,
         progress: bool | None = None) -> int:
    """Entry point (``exo_experiment --monte-carlo ...``); returns the exit status."""
    out = out or sys.stdout
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        if args.monte_carlo < 1:
            raise UsageError(f"--monte-carlo N needs N >= 1 draws (got {args.monte_carlo})")
        if args.seed < 0:
            raise UsageError(f"--seed must be >= 0 (got {args.seed})")
        if args.workers < 1:
            raise UsageError(f"--workers must be >= 1 (got {args.workers})")
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration must be a number of seconds > 0 (got {args.duration})")
        gait_files = tuple(str(Path(g).resolve()) for g in (args.gait or [str(MOT_TRIAL)]))
        for g in gait_files:
            if not Path(g).is_file():
                raise UsageError(f"--gait {g}: no such file")
        output = args.output or Path("bags") / datetime.now().strftime("monte_carlo_%Y%m%d-%H%M%S")
        if (output / "report.md").exists():
            raise UsageError(f"{output} holds a report already: choose another --output")
        controllers = CONTROLLERS if args.variants is None else parse_variants(args.variants)
        study = Study(seed=args.seed, n=args.monte_carlo, duration=args.duration,
                      fixed=parse_fixed(args.param), gait_files=gait_files,
                      controllers=controllers)
        _check(study)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except ExoError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    workers = min(args.workers, args.monte_carlo) if args.no_sweep else args.workers
    command = "exo_experiment " + " ".join(argv)
    print(f"{PROG}: {study.n} draws × {len(study.controllers)} controllers, seed {study.seed}, "
          f"{study.duration:g} s each, {workers} worker(s) -> {output}", file=out, flush=True)
    try:
        result = run_study(study, workers, sweep=not args.no_sweep, show_progress=progress)
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return 130
    report = write_outputs(result, output, command, figures=not args.no_figures)
    print(file=out)
    print(accounting_table(result.rows, study.n, study.controllers), file=out)
    print(file=out)
    print(summary_table(result.summary, ("rmse",)), file=out)
    print(file=out)
    print(f"{PROG}: draws {result.mc_wall:.1f} s wall"
          + (f", sweep {result.sweep_wall:.1f} s" if result.sweep else "")
          + f"; report {report}", file=out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
