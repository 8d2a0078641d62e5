"""Markdown report and CSV table of analysed runs (shared by ``exo_analyze`` and the experiment runner).

:func:`write_report` writes ``report.md`` (runs, data quality, the paper's Table 1 beside ours,
torque and sliding metrics, a side-by-side comparison, figure links) and ``metrics.csv`` (one row
per run and joint, columns :data:`CSV_COLUMNS`). When a run has session modes (the reference's
``/exo_reference/mode``), the report gains a "Per mode" section and ``metrics_by_mode.csv`` is
written (one row per run, mode and joint, columns :data:`MODE_CSV_COLUMNS`).
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from exo_afoftsmc.analysis.modes import mode_intervals, mode_metrics
from exo_afoftsmc.analysis.run import Run, run_labels
from exo_afoftsmc.base.errors import InputError
from exo_afoftsmc.control.metrics import PAPER_TABLE1, PAPER_TABLE1_FLAGS, JointMetrics

__all__ = ["CSV_COLUMNS", "MODE_CSV_COLUMNS", "REPORT_FILE", "CSV_FILE", "MODES_CSV_FILE",
           "ModeMetrics", "paper_joint_index", "render_report", "write_metrics_csv",
           "write_mode_metrics_csv", "write_report"]

#: Per mode, the metrics per joint of that mode's steps (as
#: :func:`exo_afoftsmc.analysis.modes.mode_metrics` gives).
ModeMetrics = Mapping[str, Sequence[JointMetrics]]

REPORT_FILE = "report.md"
CSV_FILE = "metrics.csv"
METRIC_COLUMNS = ("rmse", "mae", "mte", "rms_torque", "peak_torque", "chattering",
                  "settle_time", "band_fraction")
CSV_COLUMNS = ("controller", "case", "joint", *METRIC_COLUMNS, "steps", "bag",
               "duplicates", "gaps", "missing_steps")
MODES_CSV_FILE = "metrics_by_mode.csv"
MODE_CSV_COLUMNS = ("controller", "case", "mode", "joint", *METRIC_COLUMNS, "steps", "bag",
                    "duration", "intervals")
_TABLE1 = ("rmse", "mae", "mte")
_PAPER_JOINTS = ("hip", "knee")
_FLAG = "†"


def _check(runs: Sequence[Run], metrics: Sequence[Sequence[JointMetrics]]) -> None:
    if not runs:
        raise InputError("report", "no runs to report")
    if len(metrics) != len(runs):
        raise InputError("report", f"{len(metrics)} metric lists for {len(runs)} runs")
    for run, joint_metrics in zip(runs, metrics):
        if len(joint_metrics) != len(run.joints):
            raise InputError("report", f"{run.name}: {len(joint_metrics)} joint metrics for "
                                       f"joints {list(run.joints)}")


@dataclass(frozen=True)
class _Extent:
    """How much of a run one mode covers."""

    steps: int
    duration: float
    intervals: int


def _extents(run: Run) -> dict[str, _Extent]:
    out: dict[str, _Extent] = {}
    for i in mode_intervals(run):
        had = out.get(i.mode, _Extent(0, 0.0, 0))
        out[i.mode] = _Extent(had.steps + i.steps, had.duration + i.duration, had.intervals + 1)
    return out


def _mode_metrics_of(runs: Sequence[Run], by_mode: Sequence[ModeMetrics | None] | None,
                     error_band: float, sliding_band: float) -> list[ModeMetrics | None]:
    """``by_mode`` checked against the runs, or computed with the bands when None."""
    if by_mode is None:
        return [mode_metrics(r, error_band, sliding_band) if r.modes else None for r in runs]
    return _checked_modes(runs, by_mode)


def _checked_modes(runs: Sequence[Run], by_mode: Sequence[ModeMetrics | None]
                   ) -> list[ModeMetrics | None]:
    """``by_mode`` (None for a run without modes) after checking it fits the runs."""
    if by_mode is None or len(by_mode) != len(runs):
        given = "no" if by_mode is None else len(by_mode)
        raise InputError("report", f"{given} per-mode metric sets for {len(runs)} runs")
    for run, modes in zip(runs, by_mode):
        if run.modes and modes is None:
            raise InputError("report", f"{run.name}: has modes but no per-mode metrics")
        extents = _extents(run)
        for mode, joint_metrics in (modes or {}).items():
            if mode not in extents:
                raise InputError("report", f"{run.name}: no step is in mode '{mode}'")
            if len(joint_metrics) != len(run.joints):
                raise InputError("report", f"{run.name}, mode {mode}: {len(joint_metrics)} "
                                           f"joint metrics for joints {list(run.joints)}")
    return [modes if run.modes else None for run, modes in zip(runs, by_mode)]


def paper_joint_index(joint: str, position: int) -> int | None:
    """The paper's joint (0 hip, 1 knee) for ``joint``: by name, else by its position."""
    lowered = joint.lower()
    for index, word in enumerate(_PAPER_JOINTS):
        if word in lowered:
            return index
    return position if position < len(_PAPER_JOINTS) else None


def _fmt(value: float, unit_scale: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if math.isinf(value):
        return "never" if unit_scale == "time" else "inf"
    if unit_scale == "share":
        return f"{100.0 * value:.1f} %"
    if value == 0.0 or 1e-3 <= abs(value) < 1e5:
        return f"{value:.4f}"
    return f"{value:.3e}"


def _paper_value(controller: str, metric: str, joint_index: int | None) -> str:
    row = PAPER_TABLE1.get(controller.lower())
    if row is None or joint_index is None:
        return "—"
    text = f"{row[metric][joint_index]:.4f}"
    if (controller.lower(), metric, joint_index) in PAPER_TABLE1_FLAGS:
        text += f" {_FLAG}"
    return text


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return lines + [""]


def _flag_notes() -> list[str]:
    notes = []
    for (controller, metric, joint), text in PAPER_TABLE1_FLAGS.items():
        notes.append(f"{_FLAG} Paper, {controller.upper()} {_PAPER_JOINTS[joint]} "
                     f"{metric.upper()}: {text}.")
    return notes + [""] if notes else []


def _relative(path: Path, base: Path) -> str:
    try:
        return Path(os.path.relpath(path, base)).as_posix()
    except ValueError:
        return path.as_posix()


def render_report(runs: Sequence[Run], metrics: Sequence[Sequence[JointMetrics]], title: str,
                  *, figures: Sequence[Path] = (), base: Path | None = None,
                  error_band: float = 0.01, sliding_band: float = 0.01,
                  by_mode: Sequence[ModeMetrics | None] | None = None) -> str:
    """The Markdown text of the report (figure links relative to ``base``).

    ``by_mode[i]``: the per-mode metrics of ``runs[i]`` (None for a run without modes); computed
    with the bands when not given. Only used when some run has modes.
    """
    _check(runs, metrics)
    labels = run_labels(runs)
    base = Path(base) if base is not None else Path.cwd()
    out = [f"# {title}", "",
           f"{len(runs)} run(s). Tracking error e1 = q_d − q over the steps k = 0…N−1 that have "
           f"a state, a command and a reference; torque = the commanded u(k). Settle time: "
           f"from when |e1| stays below {error_band:g} rad; sliding band: share of steps with "
           f"|s| < {sliding_band:g}.", ""]

    out += ["## Runs", ""]
    rows = []
    for label, run in zip(labels, runs):
        c = run.counts
        rows.append([label, run.controller, run.case or "—", f"`{run.bag}`", str(run.steps),
                     f"{run.duration:.3f}", f"{run.dt * 1e3:g}", run.reference_source or "—",
                     str(c.get("state_duplicates", 0)),
                     f"{c.get('gaps', 0)} ({c.get('missing_steps', 0)})",
                     str(c.get("unanswered", 0)), str(c.get("no_reference", 0))])
    out += _table(["run", "controller", "case", "bag", "steps", "duration (s)", "T (ms)",
                   "reference", "duplicate states", "gaps (missing steps)", "unanswered",
                   "no reference"], rows)
    for label, run in zip(labels, runs):
        for warning in run.warnings:
            out.append(f"- {label}: {warning}")
    if any(run.warnings for run in runs):
        out.append("")

    out += ["## Tracking errors (the paper's Table 1)", "",
            "Ours beside the paper's value for the same controller (rad). The paper's setup "
            "(3 s, its plant and disturbance) may differ from these runs: compare like with like.",
            ""]
    rows = []
    for label, run, joint_metrics in zip(labels, runs, metrics):
        for j, (joint, m) in enumerate(zip(run.joints, joint_metrics)):
            index = paper_joint_index(joint, j)
            rows.append([label, joint, *(_fmt(getattr(m, k)) for k in _TABLE1),
                         *(_paper_value(run.controller, k, index) for k in _TABLE1)])
    out += _table(["run", "joint", "RMSE", "MAE", "MTE", "paper RMSE", "paper MAE",
                   "paper MTE"], rows)
    out += ["### The paper's Table 1, as printed", ""]
    rows = [[controller.upper(), _PAPER_JOINTS[j],
             *(_paper_value(controller, k, j) for k in _TABLE1)]
            for controller in PAPER_TABLE1 for j in range(len(_PAPER_JOINTS))]
    out += _table(["controller", "joint", "RMSE (rad)", "MAE (rad)", "MTE (rad)"], rows)
    out += _flag_notes()

    out += ["## Torque, chattering, settling, sliding band", ""]
    rows = []
    for label, run, joint_metrics in zip(labels, runs, metrics):
        for joint, m in zip(run.joints, joint_metrics):
            rows.append([label, joint, _fmt(m.rms_torque), _fmt(m.peak_torque),
                         _fmt(m.chattering), _fmt(m.settle_time, "time"),
                         _fmt(m.band_fraction, "share")])
    out += _table(["run", "joint", "RMS torque (N·m)", "peak torque (N·m)",
                   "chattering (N·m/s)", "settle time (s)", "steps in sliding band"], rows)

    if len(runs) > 1:
        out += ["## Side by side", ""]
        names = {"rmse": "RMSE (rad)", "mae": "MAE (rad)", "mte": "MTE (rad)",
                 "rms_torque": "RMS torque (N·m)", "peak_torque": "peak torque (N·m)",
                 "chattering": "chattering (N·m/s)", "settle_time": "settle time (s)",
                 "band_fraction": "in sliding band"}
        joints = list(dict.fromkeys(j for run in runs for j in run.joints))
        for joint in joints:
            out += [f"### {joint}", ""]
            rows = []
            for key, name in names.items():
                kind = "time" if key == "settle_time" else "share" if key == "band_fraction" else ""
                cells = []
                for run, joint_metrics in zip(runs, metrics):
                    if joint in run.joints:
                        cells.append(_fmt(getattr(joint_metrics[run.joints.index(joint)], key), kind))
                    else:
                        cells.append("—")
                rows.append([name, *cells])
            out += _table(["metric", *labels], rows)

    if any(run.modes for run in runs):
        out += _per_mode_section(runs, labels, _mode_metrics_of(runs, by_mode, error_band,
                                                                sliding_band))

    out += ["## Figures", ""]
    if figures:
        for path in figures:
            out += [f"![{Path(path).stem}]({_relative(Path(path), base)})", ""]
    else:
        out += ["No figures drawn.", ""]
    return "\n".join(out)


def _transition_lines(run: Run) -> list[str]:
    lines = []
    for change in run.modes:
        forced = " — forced" if change.forced else ""
        lines.append(f"- t = {change.t:.3f} s: {change.previous or '—'} → {change.mode} "
                     f"({change.reason or 'no reason given'}){forced}")
    return lines + [""]


def _per_mode_section(runs: Sequence[Run], labels: Sequence[str],
                      by_mode: Sequence[ModeMetrics | None]) -> list[str]:
    out = ["## Per mode", "",
           "Modes of the reference's session (`/exo_reference/mode`): each step is in the mode "
           "of the last transition stamped at or before its state, `unknown` before the first. "
           "All intervals of a mode are pooled; in `metrics_by_mode.csv` chattering counts the "
           "torque variation inside the intervals only, and the settle time is the longest over "
           "a mode's intervals, from each interval's first step. Transition times are on the "
           "run's time axis (s from its first analysed step; negative = before it).", ""]
    for label, run, modes in zip(labels, runs, by_mode):
        out += [f"### {label}", ""]
        if modes is None:
            out += ["No mode transitions in this bag.", ""]
            continue
        extents = _extents(run)
        rows = []
        for mode, joint_metrics in modes.items():
            extent = extents[mode]
            for joint, m in zip(run.joints, joint_metrics):
                rows.append([mode, joint, str(extent.steps), f"{extent.duration:.3f}",
                             str(extent.intervals), *(_fmt(getattr(m, k)) for k in _TABLE1),
                             _fmt(m.rms_torque), _fmt(m.peak_torque)])
        out += _table(["mode", "joint", "steps", "duration (s)", "intervals", "RMSE (rad)",
                       "MAE (rad)", "MTE (rad)", "RMS torque (N·m)", "peak torque (N·m)"], rows)
        out += ["Transitions:", "", *_transition_lines(run)]
    return out


def write_metrics_csv(runs: Sequence[Run], metrics: Sequence[Sequence[JointMetrics]],
                      path: str | Path) -> Path:
    """One row per run and joint, columns :data:`CSV_COLUMNS` (floats at full precision)."""
    _check(runs, metrics)
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for run, joint_metrics in zip(runs, metrics):
            for joint, m in zip(run.joints, joint_metrics):
                writer.writerow([run.controller, run.case or "", joint,
                                 *(repr(float(getattr(m, k))) for k in METRIC_COLUMNS),
                                 run.steps, str(run.bag), run.counts.get("state_duplicates", 0),
                                 run.counts.get("gaps", 0), run.counts.get("missing_steps", 0)])
    return path


def write_mode_metrics_csv(runs: Sequence[Run], by_mode: Sequence[ModeMetrics | None],
                           path: str | Path) -> Path:
    """One row per run with modes, mode and joint, columns :data:`MODE_CSV_COLUMNS`
    (``steps``, ``duration`` [s] and ``intervals`` of that mode)."""
    by_mode = _checked_modes(runs, by_mode)
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(MODE_CSV_COLUMNS)
        for run, modes in zip(runs, by_mode):
            extents = _extents(run)
            for mode, joint_metrics in (modes or {}).items():
                extent = extents[mode]
                for joint, m in zip(run.joints, joint_metrics):
                    writer.writerow([run.controller, run.case or "", mode, joint,
                                     *(repr(float(getattr(m, k))) for k in METRIC_COLUMNS),
                                     extent.steps, str(run.bag), repr(extent.duration),
                                     extent.intervals])
    return path


def write_report(runs: Sequence[Run], metrics: Sequence[Sequence[JointMetrics]],
                 out_dir: str | Path, title: str = "Gait tracking report", *,
                 figures: Sequence[Path] = (), error_band: float = 0.01,
                 sliding_band: float = 0.01,
                 by_mode: Sequence[ModeMetrics | None] | None = None) -> dict[str, Path]:
    """Writes ``report.md`` and ``metrics.csv`` into ``out_dir`` (created if needed), and
    ``metrics_by_mode.csv`` when some run has modes.

    ``metrics[i]`` are the per-joint metrics of ``runs[i]`` (from
    :func:`exo_afoftsmc.analysis.run.run_metrics`); ``figures`` the PNG files to link; the bands
    are those the metrics were computed with. ``by_mode[i]`` the per-mode metrics of ``runs[i]``
    (from :func:`exo_afoftsmc.analysis.modes.mode_metrics`, None for a run without modes;
    computed with the bands when not given). Returns ``{"report": path, "csv": path}``, plus
    ``"modes_csv": path`` when that file was written.
    """
    _check(runs, metrics)
    by_mode = (_mode_metrics_of(runs, by_mode, error_band, sliding_band)
               if any(run.modes for run in runs) else None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = out / REPORT_FILE
    text = render_report(runs, metrics, title, figures=figures, base=out,
                         error_band=error_band, sliding_band=sliding_band, by_mode=by_mode)
    report.write_text(text, encoding="utf-8")
    paths = {"report": report, "csv": write_metrics_csv(runs, metrics, out / CSV_FILE)}
    if by_mode is not None:
        paths["modes_csv"] = write_mode_metrics_csv(runs, by_mode, out / MODES_CSV_FILE)
    return paths
