"""``exo_analyze``: metrics, report and figures of one or more run bags (no ROS needed).

Usage::

    exo_analyze BAG [BAG ...] [--output DIR] [--joints HIP KNEE] [--no-figures]
                [--error-band RAD] [--sliding-band S] [--title TEXT]

Per bag and side by side: RMSE, MAE, MTE per joint (the paper's Table 1), RMS and peak
torque, chattering (torque total variation per second), settle time and the share of steps in
the sliding band. Writes ``DIR/report.md``, ``DIR/metrics.csv`` and the PNG figures
(default DIR: ``report`` beside the first bag, or ``./report`` when that is not writable).
Bags with the reference's session modes (``/exo_reference/mode``) also get the metrics per
mode: a "Per mode" section in the report, ``DIR/metrics_by_mode.csv`` and marked figures.
A bag that cannot be analysed gives one error line naming it and exit status 2.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Sequence

from exo_afoftsmc.analysis.figures import write_figures
from exo_afoftsmc.analysis.modes import mode_metrics
from exo_afoftsmc.analysis.report import ModeMetrics, write_report
from exo_afoftsmc.analysis.run import Run, load_run, run_labels, run_metrics
from exo_afoftsmc.base.errors import ExoError

PROG = "exo_analyze"
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 1


def _band(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Tracking metrics, Markdown/CSV report and figures of run bags.")
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG",
                        help="rosbag2 bag directories (or .mcap files) of runs")
    parser.add_argument("--output", "-o", type=Path, default=None, metavar="DIR",
                        help="where to write report.md, metrics.csv and the figures "
                             "(default: report/ beside the first bag)")
    parser.add_argument("--joints", nargs="+", default=None, metavar="NAME",
                        help="joint names as in the bag, in plot order (default: those of the "
                             "controller's effort command)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--error-band", type=_band, default=0.01, metavar="RAD",
                        help="|e1| band of the settle time (default 0.01 rad)")
    parser.add_argument("--sliding-band", type=_band, default=0.01, metavar="S",
                        help="|s| band of the sliding-band share (default 0.01)")
    parser.add_argument("--title", default="Gait tracking report", help="report title")
    parser.add_argument("--traceback", action="store_true", help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def default_output(first_bag: Path) -> Path:
    """``report`` beside the first bag's directory, or ``./report`` if that is not writable."""
    bag_dir = first_bag.parent if first_bag.suffix == ".mcap" else first_bag
    parent = bag_dir.resolve().parent
    if os.access(parent, os.W_OK):
        return parent / "report"
    return Path.cwd() / "report"


def _error(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)


def run(argv: Sequence[str] | None = None) -> int:
    """Does the work; returns the exit status."""
    args = parse_args(argv)
    try:
        runs = [load_run(bag, joints=args.joints) for bag in args.bags]
        metrics = [run_metrics(r, args.error_band, args.sliding_band) for r in runs]
        by_mode = [mode_metrics(r, args.error_band, args.sliding_band) if r.modes
                   else None for r in runs]
        out = args.output if args.output is not None else default_output(args.bags[0])
        figures = [] if args.no_figures else write_figures(runs, out)
        paths = write_report(runs, metrics, out, args.title, figures=figures,
                             error_band=args.error_band, sliding_band=args.sliding_band,
                             by_mode=by_mode)
    except ExoError as exc:
        _error(str(exc))
        return EXIT_BAD_INPUT
    except OSError as exc:
        _error(f"cannot write the report: {exc}")
        return EXIT_BAD_INPUT
    except Exception as exc:  # a bug: one line unless asked for the traceback
        if args.traceback:
            raise
        _error(f"internal error {type(exc).__name__}: {exc} (rerun with --traceback)")
        return EXIT_INTERNAL
    _summary(runs, metrics, by_mode)
    tables = ", ".join(paths[k].name for k in ("csv", "modes_csv") if k in paths)
    print(f"{PROG}: wrote {paths['report']}, {tables} and {len(figures)} figure(s) "
          f"to {Path(out).resolve()}")
    return 0


def _summary(runs: Sequence[Run], metrics: Sequence[Sequence],
             by_mode: Sequence[ModeMetrics | None]) -> None:
    for label, run, joint_metrics, modes in zip(run_labels(runs), runs, metrics,
                                                by_mode):
        parts = ", ".join(f"{joint} RMSE {m.rmse:.4g} MAE {m.mae:.4g} MTE {m.mte:.4g} rad"
                          for joint, m in zip(run.joints, joint_metrics))
        print(f"{label}: {run.steps} steps, {parts}")
        if modes:
            per_mode = ", ".join(f"{mode} " + "/".join(f"{m.rmse:.4g}" for m in mode_joints)
                                 for mode, mode_joints in modes.items())
            print(f"  RMSE by mode ({'/'.join(run.joints)}, rad): {per_mode}")
        for warning in run.warnings:
            print(f"  warning: {warning}")


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: exits with the status of :func:`run`."""
    raise SystemExit(run(argv))


if __name__ == "__main__":
    main()
