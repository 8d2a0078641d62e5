"""The Monte-Carlo study's tables as text: numbers, the Markdown tables of the report (and of
the console summary) and the CSV files."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from exo_afoftsmc.base.config_files import PAPER_CASES as CASES
from exo_afoftsmc.studies.monte_carlo.draw_runs import STATUSES
from exo_afoftsmc.studies.monte_carlo.stats import GLANCE_REFERENCE, column, quantile, status_counts
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, DISTRIBUTIONS, JOINTS, Study
from exo_afoftsmc.studies.monte_carlo.sweep import SWEEP, SWEEP_SYMBOLS, baseline_row, sweep_row
from exo_afoftsmc.studies.monte_carlo.variants import VARIANT_OPTIONS, parse_variant

#: The metrics the report gives distributions of.
REPORT_METRICS = ("rmse", "rmse_late", "mte", "rms_torque", "chattering")
#: A metric's name in the tables and figures, with its unit.
METRIC_LABELS = {"rmse": "RMSE [rad]", "rmse_late": "RMSE 2nd half [rad]",
                 "mae": "MAE [rad]", "mte": "MTE [rad]",
                 "rms_torque": "RMS torque [N·m]", "peak_torque": "peak torque [N·m]",
                 "chattering": "chattering [N·m/s]"}


def _num(x: float, digits: int = 4) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if not math.isfinite(x):
        return "∞" if x > 0 else ("−∞" if x < 0 else "nan")
    if x == 0:
        return "0"
    mag = abs(x)
    if 1e-3 <= mag < 1e5:
        decimals = max(0, digits - 1 - int(math.floor(math.log10(mag))))
        return f"{x:.{decimals}f}"
    return f"{x:.{digits - 1}e}"


def _count(x: float) -> str:
    """A step count or a median of counts (a half when the median falls between two)."""
    if not math.isfinite(x):
        return _num(x)
    return str(int(x)) if float(x).is_integer() else f"{x:.1f}"


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.0f} %"


def md_table(header: Sequence[str], body: Sequence[Sequence[str]], left: int = 2) -> str:
    """An aligned Markdown table, the first ``left`` columns left-aligned, the rest right."""
    rows = [list(header), *[list(r) for r in body]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(c.ljust(w) if i < left else c.rjust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths))) + " |"

    rule = "|" + "|".join(("-" * (w + 2)) if i < left else ("-" * (w + 1) + ":")
                          for i, w in enumerate(widths)) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in body)])


def csv_cell(value: Any) -> Any:
    """A value as the CSVs write it: floats as ``repr`` (which reads back to the same float)."""
    return repr(value) if isinstance(value, float) else value


def without_wall(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows without their ``wall`` time, the one column that differs between runs."""
    return [{k: v for k, v in r.items() if k != "wall"} for r in rows]


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """``rows`` as CSV, the columns every key in the order first seen, floats as ``repr``."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, lineterminator="\n")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: csv_cell(v) for k, v in r.items()})


def accounting_table(rows: Sequence[Mapping[str, Any]], n: int,
                     controllers: Sequence[str] = CONTROLLERS) -> str:
    """Runs per status and controller (they add up to the draws), and how much saturation."""
    counts = status_counts(rows, controllers)
    body = []
    for c in controllers:
        sat = [column(rows, c, f"saturated_steps_{j}") for j in JOINTS]
        guard = column(rows, c, "guard_steps")
        body.append([c, *(str(counts[c][s]) for s in STATUSES), str(sum(counts[c].values())),
                     str(n), *(f"{_count(quantile(x, 0.5))} / {_count(float(np.max(x)) if x.size else math.nan)}"
                               for x in sat),
                     _count(quantile(guard, 0.5))])
    return md_table(("controller", *STATUSES, "total", "draws",
                     "saturated steps hip (median / max)", "knee (median / max)",
                     "safety-filter guard steps (median)"), body, left=1)


def glance_table(lines: Sequence[Mapping[str, Any]]) -> str:
    """:func:`glance_rows` as Markdown (ratios as ×, when there is a reference)."""
    ratios = any(k.endswith(f"_vs_{GLANCE_REFERENCE}") for line in lines for k in line)
    header = ["controller", "ok", "saturated", "diverged"]
    labels = {"rmse_late": "late RMSE", "rms_torque": "RMS torque", "chattering": "chattering"}
    for m in ("rmse_late", "rms_torque", "chattering"):
        header += [f"{labels[m]} hip", "knee"]
        if ratios:
            header += [f"× {GLANCE_REFERENCE.upper()} hip", "knee"]
    body = []
    for line in lines:
        cells = [line["controller"], *(str(line[s]) for s in STATUSES)]
        for m in ("rmse_late", "rms_torque", "chattering"):
            cells += [_num(line[f"median_{m}_{j}"]) for j in JOINTS]
            if ratios:
                cells += [_ratio(line.get(f"{m}_{j}_vs_{GLANCE_REFERENCE}", math.nan))
                          for j in JOINTS]
        body.append(cells)
    return md_table(header, body, left=1)


def _ratio(x: float) -> str:
    if not math.isfinite(x):
        return "∞" if x == math.inf else "–"
    return f"{x:.2f}" if x < 10 else f"{x:.3g}"


def summary_table(summary: Sequence[Mapping[str, Any]],
                  metrics: Sequence[str] = REPORT_METRICS) -> str:
    """Median and p95 of each of ``metrics`` per controller and joint (from ``summarize``)."""
    index = {(s["controller"], s["joint"], s["metric"]): s for s in summary}
    controllers = list(dict.fromkeys(s["controller"] for s in summary))
    header = ["controller", "joint"]
    for m in metrics:
        header += [f"{METRIC_LABELS[m]} median", "p95"]
    body = []
    for c in controllers:
        for j, joint in enumerate(JOINTS):
            cells = [c if j == 0 else "", joint]
            for m in metrics:
                s = index[(c, joint, m)]
                cells += [_num(s["median"]), _num(s["p95"])]
            body.append(cells)
    return md_table(header, body)


def win_table(wins: Mapping[tuple[str, str, str], float],
              controllers: Sequence[str] = CONTROLLERS) -> str:
    """The pairwise win rates (from ``win_rates``) as a matrix per joint."""
    header = ["A (row) beats B (column)", "joint", *controllers]
    body = []
    for a in controllers:
        for j, joint in enumerate(JOINTS):
            body.append([a if j == 0 else "", joint,
                         *("–" if a == b else _pct(wins[(joint, a, b)]) for b in controllers)])
    return md_table(header, body)


def factors_markdown(table: Sequence[Mapping[str, Any]], joint: str,
                     controllers: Sequence[str] = CONTROLLERS) -> str:
    """The factor table (from ``factor_table``) of one joint."""
    first = controllers[0]
    header = ["factor", "bin", "draws", *(f"median RMSE {c}" for c in controllers),
              *(f"{first} beats {c}" for c in controllers[1:]),
              *(f"median chattering {c}" for c in controllers[:2]),
              f"median saturated steps {first}"]
    body = []
    last = None
    for e in table:
        if e["joint"] != joint:
            continue
        cells = [e["factor"] if e["factor"] != last else "", e["bin"], str(e["draws"])]
        last = e["factor"]
        cells += [_num(e[f"median_rmse_{c}"]) for c in controllers]
        cells += [_pct(e[f"win_{first}_vs_{c}"]) for c in controllers[1:]]
        cells += [_num(e[f"median_chattering_{c}"]) for c in controllers[:2]]
        cells += [_count(e[f"median_saturated_steps_{first}"])]
        body.append(cells)
    return md_table(header, body)


def _value_text(key: str, value: float) -> str:
    _, _, paper, _ = SWEEP[key]
    text = str(int(value)) if key == "L" else _num(float(value), 3)
    if float(value) == float(paper):
        text += " (our default)" if key == "L" else " (paper)"
    return text


def sweep_markdown(rows: Sequence[Mapping[str, Any]], cases: Sequence[str] = CASES) -> str:
    """One table per swept parameter: AFOFTSMC RMSE hip/knee per case, the paper's value
    marked, then the baselines' RMSE on the same cases."""
    parts = []
    header = ["value", *(f"{case} {joint}" for case in cases for joint in JOINTS)]
    for key, (name, values, _, _) in SWEEP.items():
        body = []
        for v in values:
            cells = [_value_text(key, v)]
            for case in cases:
                r = sweep_row(rows, key, v, case)
                cells += [_sweep_cell(r, joint) for joint in JOINTS]
            body.append(cells)
        for c in ("csmc", "ftsmc"):
            cells = [f"{c.upper()} (reference)"]
            for case in cases:
                cells += [_sweep_cell(baseline_row(rows, case, c), joint) for joint in JOINTS]
            body.append(cells)
        parts.append(f"**{SWEEP_SYMBOLS[key]}** (`{name}`), AFOFTSMC RMSE [rad]:\n\n"
                     + md_table(header, body, left=1))
    return "\n\n".join(parts)


def _sweep_cell(row: Mapping[str, Any] | None, joint: str) -> str:
    if row is None:
        return "–"
    text = _num(float(row[f"rmse_{joint}"]))
    if row["status"] == "diverged":
        text += " (div.)"
    elif row["status"] == "saturated":
        text += " (sat.)"
    return text


def variants_markdown(controllers: Sequence[str]) -> str:
    """What each controller of the study is: its law and the overrides of its options."""
    body = []
    for name in controllers:
        v = parse_variant(name)
        parts = []
        for o in v.options:
            parts += [f"`{k}: {val}`" for k, val in VARIANT_OPTIONS[o][0].items()]
        body.append([name, v.law, ", ".join(parts) or "– (the paper's parameters)"])
    return md_table(("controller", "law", "controller overrides"), body, left=3)


def distributions_markdown(study: Study) -> str:
    """What each draw samples (:data:`DISTRIBUTIONS`) and what ``-p`` fixes."""
    body = [(part, name, text) for part, name, text in DISTRIBUTIONS]
    text = md_table(("part", "parameters", "distribution"), body, left=3)
    if study.fixed:
        fixed = ", ".join(f"`{part}:{k}={v}`" for part, vals in study.fixed.items()
                          for k, v in vals.items())
        text += f"\n\nFixed for every draw (`-p`, applied after the draw): {fixed}."
    return text
