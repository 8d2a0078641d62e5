"""Everything a Monte-Carlo study writes under its output directory: ``report.md``,
``draws.csv`` (every draw's parameters), ``runs.csv`` (every run), ``summary.csv`` (median and
p95 per controller, joint and metric), ``win_rates.csv``, ``factors.csv``, ``sweep.csv``,
``variants.csv`` (one line per controller: its accounting, medians and, when ``csmc`` is in
the study, the ratios to CSMC's) and the figures ``fig_mc_boxplots.png``, ``fig_sweep.png``."""
from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path

import numpy as np

from exo_afoftsmc.studies.monte_carlo.draw_runs import DIVERGENCE_ERROR
from exo_afoftsmc.studies.monte_carlo.execution import StudyResult
from exo_afoftsmc.studies.monte_carlo.figures import boxplot_figure, sweep_figure
from exo_afoftsmc.studies.monte_carlo.stats import GLANCE_REFERENCE, glance_rows
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, JOINTS
from exo_afoftsmc.studies.monte_carlo.tables import (
    accounting_table, distributions_markdown, factors_markdown, glance_table, md_table,
    summary_table, sweep_markdown, variants_markdown, win_table, without_wall, write_csv)
from exo_afoftsmc.studies.monte_carlo.variants import FOLLOW_DELAY


def _draws_text(result: StudyResult) -> str:
    """"N draws", or "draws A–B−1 of N" for a shard (--draws A:B)."""
    indices = [int(d["draw"]) for d in result.draws]
    if len(indices) == result.study.n:
        return f"{result.study.n} draws"
    return f"draws {indices[0]}–{indices[-1]} of {result.study.n}"


def write_outputs(result: StudyResult, out: Path, command: str, figures: bool = True) -> Path:
    """report.md, the CSVs and the figures under ``out``; returns the report's path."""
    out.mkdir(parents=True, exist_ok=True)
    study = result.study
    write_csv(out / "draws.csv", result.draws)
    write_csv(out / "runs.csv", without_wall(result.rows))
    write_csv(out / "summary.csv", result.summary)
    write_csv(out / "win_rates.csv", [{"metric": "rmse", "joint": j, "a": a, "b": b, "share": w}
                                      for (j, a, b), w in result.wins.items()])
    factors = result.factors
    write_csv(out / "factors.csv", factors)
    glance = glance_rows(result.rows, study.controllers)
    write_csv(out / "variants.csv", glance)
    if result.sweep:
        write_csv(out / "sweep.csv", without_wall(result.sweep))
    if figures:
        boxplot_figure(result.rows, out / "fig_mc_boxplots.png", study.controllers)
        if result.sweep:
            sweep_figure(result.sweep, out / "fig_sweep.png")
    n_runs = len(result.rows)
    walls = [float(r["wall"]) for r in result.rows if np.isfinite(float(r["wall"]))]
    lines = [
        "# Monte-Carlo robustness study (offline loop)",
        "",
        f"Command: `{command}`",
        "",
        f"Seed {study.seed}, {_draws_text(result)} × {len(study.controllers)} controllers = {n_runs} "
        f"runs of {study.duration:g} s ({int(round(study.duration / 0.001))} steps at T = 1 ms) "
        f"on {result.workers} worker process{'es' if result.workers != 1 else ''}: "
        f"{result.mc_wall:.1f} s wall (a run takes {np.mean(walls) if walls else math.nan:.2f} s on average in its worker"
        f"{'' if len(walls) == n_runs else ', over the runs of this session'}); "
        + (f"sweep {len(result.sweep)} runs, {result.sweep_wall:.1f} s wall. "
           if result.sweep else "no sweep. ")
        + f"Written {datetime.now().isoformat(timespec='seconds')}.",
        "",
        "## What each draw samples",
        "",
        distributions_markdown(study),
        "",
        *(["## Controllers (--variants)", "", variants_markdown(study.controllers), "",
           f"`{FOLLOW_DELAY}`: `delay_steps` = the draw's sensor delay, no compensation in a "
           "draw without delay. Every law answers the reference at the delayed measurement's "
           "time + its lead, as the controller node does (state stamp + lead).",
           ""] if tuple(study.controllers) != CONTROLLERS else []),
        ("Every draw runs all three controllers" if tuple(study.controllers) == CONTROLLERS
         else f"Every draw runs all {len(study.controllers)} controllers")
        + " on the same plant, gait, disturbance and "
        "sensor-noise sequence. Status: `diverged` = non-finite, a hard stop reached, |e| > "
        f"{DIVERGENCE_ERROR:g} rad or the loop stopped; else `saturated` = a torque limit "
        "clipped the command at least once; else `ok`. Every run counts in every statistic "
        "below (a non-finite metric as +∞).",
        "",
        "## Accounting",
        "",
        accounting_table(result.rows, len(result.draws), study.controllers),
        "",
        "## At a glance (medians over all draws"
        + (f"; × {GLANCE_REFERENCE.upper()}: ratio of the medians)"
           if GLANCE_REFERENCE in study.controllers else ")"),
        "",
        glance_table(glance),
        "",
        "## Distributions over all draws (median, p95)",
        "",
        summary_table(result.summary),
        "",
        "## Pairwise win rate (share of draws where A has the lower RMSE than B)",
        "",
        win_table(result.wins, study.controllers),
        "",
        "## Where: by factor (draws split into bins of one sampled parameter)",
        "",
        *(f"**{joint}**\n\n" + factors_markdown(factors, joint, study.controllers) + "\n"
          for joint in JOINTS),
    ]
    if figures:
        lines += ["![box plots](fig_mc_boxplots.png)", ""]
    if result.sweep:
        lines += ["## Sensitivity of AFOFTSMC (one at a time, the three standard cases, "
                  f"{study.duration:g} s, no sensor model)", "",
                  sweep_markdown(result.sweep), ""]
        if figures:
            lines += ["![sweep](fig_sweep.png)", ""]
    diverged = [r for r in result.rows if r["status"] == "diverged"]
    if diverged:
        lines += ["## Diverged runs", "",
                  md_table(("draw", "controller", "reason"),
                           [(str(r["draw"]), r["controller"], r["reason"]) for r in diverged]),
                  ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
