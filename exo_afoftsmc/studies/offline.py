"""``exo_offline``: the offline closed loop (no middleware) and a Table-1-style comparison.

    exo_offline [--compare afoftsmc csmc ftsmc] [--case nominal mismatch mismatch_offset | --case all]
                [--duration S] [-p controller|plant|reference:name=value ...]

Each (case, controller) pair is one :class:`~exo_afoftsmc.studies.scenario.Scenario` loaded from the
YAML files the ROS nodes take. Per case it prints, per controller and joint, RMSE, MAE and MTE
(rad, Table 1 of the paper, whose values are printed beside ours), the RMS torque (N·m), the
chattering Σ|Δu|/duration (N·m/s) and the wall time of the run. ``-p`` values are parsed as YAML,
as ``ros2 run ... -p name:=value`` does. Exit status: 0, 1 if a run failed (e.g. diverged),
2 on bad arguments or parameters.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from typing import Any, Sequence, TextIO

import yaml

from exo_afoftsmc.base.config_files import CASES, PAPER_CASES
from exo_afoftsmc.base.errors import ExoError, ParameterError
from exo_afoftsmc.control.metrics import PAPER_TABLE1, PAPER_TABLE1_FLAGS, JointMetrics
from exo_afoftsmc.base.param_spec import split_override
from exo_afoftsmc.studies.scenario import PARTS, Scenario, load_scenario
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES

PROG = "exo_offline"
JOINTS = ("hip", "knee")
FLAG_MARK = "(!)"


class UsageError(ExoError):
    """A command-line argument cannot be used."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def parse_override(text: str) -> tuple[str, str, Any]:
    """``part:name=value`` (or ``part:name:=value``) → (part, name, YAML-parsed value)."""
    try:
        part, name, raw = split_override(text, PARTS)
    except ParameterError as exc:
        raise UsageError(str(exc)) from None
    if part == "controller" and name == "controller_type":
        raise UsageError(f"-p {text!r}: choose the controllers with --compare")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise UsageError(f"-p {text!r}: the value is not valid YAML") from None
    return part, name, _numeric(part, name, value)


def _numeric(part: str, name: str, value: Any) -> Any:
    """YAML 1.1 reads ``1e9`` as a string; a number parameter takes it as the number it spells."""
    spec = next((s for s in PARTS[part][1] if s.name == name), None)
    if spec is None or not isinstance(value, str) or spec.kind not in (float, int):
        return value
    try:
        number = float(value)
    except ValueError:
        return value
    return int(number) if spec.kind is int and number.is_integer() else number


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Offline closed loop (no middleware): the paper's "
                     "Table 1 for each controller and case, from the nodes' YAML files.")
    parser.add_argument("--compare", nargs="+", default=list(CONTROLLER_TYPES), metavar="CONTROLLER",
                        help="controllers: names of config/<name>.yaml or paths "
                             f"(default: {' '.join(CONTROLLER_TYPES)})")
    parser.add_argument("--case", nargs="+", default=["all"], metavar="CASE",
                        help=f"cases: {' '.join(CASES)}, a path to a case YAML, or all (default: "
                             f"the paper's {', '.join(PAPER_CASES)})")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds (default: the plant's duration, 3 s)")
    parser.add_argument("-p", dest="params", action="append", default=[], metavar="PART:NAME=VALUE",
                        help="parameter override, part = controller | plant | reference")
    return parser


@dataclass(frozen=True)
class Row:
    """One (case, controller) run: its metrics per joint, or why it failed. ``law`` is the
    controller_type, which selects the paper's values."""

    label: str
    law: str
    metrics: list[JointMetrics] | None
    wall: float
    error: str = ""


def _fmt(x: float) -> str:
    """Five decimals (one more than the paper prints), scientific notation outside [1e-5, 1e4)."""
    return f"{x:.5f}" if math.isfinite(x) and 1e-5 <= abs(x) < 1e4 else f"{x:.2e}"


def _paper(law: str, metric: str, joint: int) -> str:
    published = PAPER_TABLE1.get(law)
    if published is None:
        return "–"
    text = f"{published[metric][joint]:.4f}"
    if (law, metric, joint) in PAPER_TABLE1_FLAGS:
        text += " " + FLAG_MARK
    return text


HEADER = ("controller", "joint", "RMSE", "paper", "MAE", "paper", "MTE", "paper",
          "RMS τ [N·m]", "chattering [N·m/s]", "wall [s]")


def table_rows(rows: Sequence[Row]) -> list[tuple[str, ...]]:
    out: list[tuple[str, ...]] = []
    for row in rows:
        if row.metrics is None:
            out.append((row.label, "–", "failed") + ("–",) * 7 + (f"{row.wall:.3f}",))
            continue
        for j, m in enumerate(row.metrics):
            out.append((row.label if j == 0 else "", JOINTS[j],
                        _fmt(m.rmse), _paper(row.law, "rmse", j),
                        _fmt(m.mae), _paper(row.law, "mae", j),
                        _fmt(m.mte), _paper(row.law, "mte", j),
                        f"{m.rms_torque:.2f}", f"{m.chattering:.1f}",
                        f"{row.wall:.3f}" if j == 0 else ""))
    return out


def markdown(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """An aligned Markdown table (text columns left, number columns right)."""
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
    left = {0, 1}

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(c.ljust(w) if i in left else c.rjust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths))) + " |"

    rule = "|" + "|".join(("-" * (w + 2)) if i in left else ("-" * (w + 1) + ":")
                          for i, w in enumerate(widths)) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in body)])


def load_cases(cases: Sequence[str], controllers: Sequence[str],
               overrides: dict[str, dict[str, Any]], duration: float | None
               ) -> list[list[tuple[str, Scenario]]]:
    """Every (controller, scenario) of every case, loaded before anything runs, so a bad file,
    name or value fails at once."""
    return [[(c, load_scenario(c, case, overrides=overrides, duration=duration))
             for c in controllers] for case in cases]


def run_case(scenarios: Sequence[tuple[str, Scenario]]) -> tuple[str, list[Row]]:
    """Run each scenario of one case; a run that fails (e.g. diverges) becomes a failed row."""
    s0 = scenarios[0][1]
    title = (f"## Case {s0.case}: {s0.duration:g} s, {s0.steps} steps of T = {s0.dt * 1e3:g} ms, "
             f"disturbance {s0.plant['disturbance']}")
    rows = []
    for label, scenario in scenarios:
        t0 = time.perf_counter()
        try:
            result = scenario.run()
        except ExoError as exc:
            rows.append(Row(label, scenario.law_name, None, time.perf_counter() - t0, str(exc)))
            continue
        rows.append(Row(label, scenario.law_name, result.metrics(), time.perf_counter() - t0))
    return title, rows


def report(title: str, rows: Sequence[Row], out: TextIO) -> None:
    print(title, file=out)
    print(file=out)
    print(markdown(HEADER, table_rows(rows)), file=out)
    print(file=out)
    for row in rows:
        if row.metrics is None:
            print(f"{row.label}: run failed: {row.error}", file=out)
            print(file=out)


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    """Entry point of ``exo_offline``; returns the exit status."""
    out = out or sys.stdout
    try:
        args = build_parser().parse_args(argv)
        overrides: dict[str, dict[str, Any]] = {part: {} for part in PARTS}
        for text in args.params:
            part, name, value = parse_override(text)
            overrides[part][name] = value
        cases = list(PAPER_CASES) if "all" in args.case else list(dict.fromkeys(args.case))
        if "all" in args.case and len(args.case) > 1:
            raise UsageError("--case all cannot be combined with other cases")
        controllers = list(dict.fromkeys(args.compare))
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration must be a number of seconds > 0 (got {args.duration})")
        loaded = load_cases(cases, controllers, overrides, args.duration)
        print("# exo_offline: offline closed loop (no middleware); 'paper' = Zhou et al. 2023, "
              "Table 1 (rad)", file=out)
        print(file=out)
        failed = 0
        walls: list[float] = []
        for scenarios in loaded:
            title, rows = run_case(scenarios)
            report(title, rows, out)
            failed += sum(r.metrics is None for r in rows)
            walls += [r.wall for r in rows]
    except ExoError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    flagged = [f"{FLAG_MARK} {c} {m.upper()} {JOINTS[j]}: {why}"
               for (c, m, j), why in PAPER_TABLE1_FLAGS.items()
               if any(s.law_name == c for case in loaded for _, s in case)]
    for note in flagged:
        print(note, file=out)
    if walls:
        print(f"wall time per run: mean {sum(walls) / len(walls):.3f} s, max {max(walls):.3f} s "
              f"({len(walls)} runs)", file=out)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
