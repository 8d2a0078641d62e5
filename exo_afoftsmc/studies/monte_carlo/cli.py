"""The command line of the Monte-Carlo robustness study (``exo_experiment --monte-carlo``,
which :mod:`exo_afoftsmc.studies.experiment` hands over to :func:`main`):

    exo_experiment --monte-carlo N --seed S [--workers W | --scheduler ADDRESS] [--output DIR]
                   [--duration S] [--gait FILE ...] [-p PART:NAME=VALUE ...]
                   [--variants NAME ...] [--draws A:B] [--no-sweep] [--no-figures]
    exo_experiment --monte-carlo --resume DIR [--workers W | --scheduler ADDRESS]

N draws (:mod:`~exo_afoftsmc.studies.monte_carlo.study`) of every controller (the paper's
three, or ``--variants``: :mod:`~exo_afoftsmc.studies.monte_carlo.variants`), then, unless
``--no-sweep``, the sensitivity sweep (:mod:`~exo_afoftsmc.studies.monte_carlo.sweep`), on W
worker processes (or on the Dask cluster whose scheduler is at ADDRESS); the report and tables
under DIR (:mod:`~exo_afoftsmc.studies.monte_carlo.report`). ``--draws A:B`` runs draws A … B−1
of the N only (a shard: draw i is the same in every shard and study of that seed). ``runs.csv``
grows as draws finish; ``--resume DIR`` finishes an interrupted study from its ``study.json``
and the draws its ``runs.csv`` holds, and gives the same files as an uninterrupted run. ``-p PART:NAME=VALUE`` (PART = controller |
plant | reference | sensor) fixes a value for every draw, after the draw.

Exit status: 0 (diverged and saturated runs are results, not failures), 2 on bad arguments
or parameters, 130 on Ctrl-C. Pure numpy; nothing here imports rclpy.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from contextlib import nullcontext
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence, TextIO

from exo_afoftsmc.base.errors import ExoError
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_afoftsmc.studies.monte_carlo.execution import dask_executor, run_study
from exo_afoftsmc.studies.monte_carlo.report import write_outputs
from exo_afoftsmc.studies.monte_carlo.runs_log import (
    RUNS_FILE, STUDY_FILE, RunsLog, read_finished, read_study, study_from_record, study_record,
    write_study)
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
    p.add_argument("--monte-carlo", type=int, nargs="?", metavar="N",
                   help="number of draws (none with --resume)")
    p.add_argument("--seed", type=int, metavar="S", help="seed (>= 0)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="W",
                       help="worker processes on this machine (default: all cores)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on the Dask cluster of this scheduler (tcp://HOST:PORT)")
    p.add_argument("--draws", metavar="A:B", help="run draws A … B-1 only (a shard)")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the interrupted study in DIR (its study.json and runs.csv)")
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


def _parse_draws(text: str | None, n: int) -> tuple[int, int]:
    """``--draws A:B`` as (A, B), 0 <= A < B <= N; (0, N) without it."""
    if text is None:
        return 0, n
    a, sep, b = text.partition(":")
    try:
        lo, hi = int(a), int(b)
    except ValueError:
        raise UsageError(f"--draws {text!r}: expected A:B, two whole numbers") from None
    if not sep or not 0 <= lo < hi <= n:
        raise UsageError(f"--draws {text}: needs 0 <= A < B <= N = {n}")
    return lo, hi


def _new_study(args: argparse.Namespace) -> tuple[Study, dict[str, Any], Path]:
    """The study the arguments define, its study.json record and its output directory."""
    if args.monte_carlo is None or args.seed is None:
        raise UsageError("--monte-carlo N and --seed S are required (or --resume DIR)")
    if args.monte_carlo < 1:
        raise UsageError(f"--monte-carlo N needs N >= 1 draws (got {args.monte_carlo})")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0 (got {args.seed})")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a number of seconds > 0 (got {args.duration})")
    gait_files = tuple(str(Path(g).resolve()) for g in (args.gait or [str(MOT_TRIAL)]))
    for g in gait_files:
        if not Path(g).is_file():
            raise UsageError(f"--gait {g}: no such file")
    output = args.output or Path("bags") / datetime.now().strftime("monte_carlo_%Y%m%d-%H%M%S")
    if (output / "report.md").exists() or (output / STUDY_FILE).exists():
        raise UsageError(f"{output} holds a study already: --resume it or choose another --output")
    controllers = CONTROLLERS if args.variants is None else parse_variants(args.variants)
    study = Study(seed=args.seed, n=args.monte_carlo, duration=args.duration,
                  fixed=parse_fixed(args.param), gait_files=gait_files, controllers=controllers)
    record = study_record(study, _parse_draws(args.draws, study.n), not args.no_sweep,
                          not args.no_figures)
    return study, record, output


#: What defines a study: with --resume these come from study.json and may not be given.
_STUDY_OPTIONS = ("monte_carlo", "seed", "output", "duration", "gait", "param", "variants",
                  "draws", "no_sweep", "no_figures")


def _resumed_study(args: argparse.Namespace, parser: argparse.ArgumentParser
                   ) -> tuple[Study, dict[str, Any], Path]:
    given = [f"--{name.replace('_', '-')}" for name in _STUDY_OPTIONS
             if getattr(args, name) != parser.get_default(name)]
    if given:
        raise UsageError(f"--resume takes the study from {args.resume / STUDY_FILE}: drop "
                         f"{', '.join(given)} (only --workers or --scheduler go with it)")
    if (args.resume / "report.md").exists():
        raise UsageError(f"--resume {args.resume}: the study is complete (report.md is there)")
    record = read_study(args.resume)
    study = study_from_record(record)
    a, b = (int(x) for x in record["draws"])
    if not 0 <= a < b <= study.n:
        raise UsageError(f"--resume {args.resume}: {STUDY_FILE} has draws {a}:{b} outside 0:{study.n}")
    return study, record, args.resume


def main(argv: Sequence[str] | None = None, out: TextIO | None = None,
         progress: bool | None = None) -> int:
    """Entry point (``exo_experiment --monte-carlo ...``); returns the exit status."""
    out = out or sys.stdout
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.workers < 1:
            raise UsageError(f"--workers must be >= 1 (got {args.workers})")
        study, record, output = (_new_study(args) if args.resume is None
                                 else _resumed_study(args, parser))
        _check(study)
    except ExoError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    try:
        with dask_executor(args.scheduler) if args.scheduler else nullcontext() as executor:
            result = _run(args, study, record, output, argv, executor, progress, out)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    if result is None:
        return 130
    return 0


def _run(args: argparse.Namespace, study: Study, record: dict[str, Any], output: Path,
         argv: Sequence[str], executor, progress: bool | None, out: TextIO) -> Any:
    """Run the study (``executor`` or the local pool), appending to runs.csv as draws finish;
    write the outputs. None if interrupted (what finished stays in runs.csv)."""
    a, b = record["draws"]
    sweep, figures = bool(record["sweep"]), bool(record["figures"])
    shard = "" if (a, b) == (0, study.n) else f" (draws {a}:{b})"
    finished = (read_finished(output / RUNS_FILE, study.controllers, range(a, b))
                if args.resume is not None else {})
    write_study(output, record)
    command = "exo_experiment " + " ".join(argv)
    where = f"scheduler {args.scheduler}" if args.scheduler else f"{args.workers} worker(s)"
    print(f"{PROG}: {b - a} of {study.n} draws{shard} × {len(study.controllers)} controllers, "
          f"seed {study.seed}, {study.duration:g} s each, {where} -> {output}"
          + (f"; {len(finished)} draws done already" if finished else ""), file=out, flush=True)
    log = RunsLog(output / RUNS_FILE, finished)
    try:
        result = run_study(study, args.workers, sweep=sweep, show_progress=progress,
                           executor=executor, draws=range(a, b), done=finished,
                           on_draw=log.append)
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; the draws that finished are in {output / RUNS_FILE}: "
              f"finish with exo_experiment --monte-carlo --resume {output}", file=sys.stderr)
        return None
    finally:
        log.close()
    report = write_outputs(result, output, command, figures=figures)
    print(file=out)
    print(accounting_table(result.rows, b - a, study.controllers), file=out)
    print(file=out)
    print(summary_table(result.summary, ("rmse",)), file=out)
    print(file=out)
    print(f"{PROG}: draws {result.mc_wall:.1f} s wall"
          + (f", sweep {result.sweep_wall:.1f} s" if result.sweep else "")
          + f"; report {report}", file=out)
    return result


if __name__ == "__main__":
    sys.exit(main())
