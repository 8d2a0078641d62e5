"""The Monte-Carlo study's figures: box plots of the draws' metrics and the sweep's curves,
each drawn on its own Agg canvas (no pyplot)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from exo_afoftsmc.base.config_files import PAPER_CASES as CASES
from exo_afoftsmc.studies.monte_carlo.stats import column
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, JOINTS
from exo_afoftsmc.studies.monte_carlo.sweep import SWEEP, SWEEP_SYMBOLS, baseline_row, sweep_row
from exo_afoftsmc.studies.monte_carlo.tables import METRIC_LABELS, REPORT_METRICS


def _agg_figure(rows: int, cols: int, size: tuple[float, float]) -> tuple[Any, np.ndarray]:
    """A figure on its own Agg canvas, with a rows x cols grid of axes: no pyplot, so the
    caller's matplotlib backend and figure list are left alone."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, squeeze=False)


def boxplot_figure(rows: Sequence[Mapping[str, Any]], path: Path,
                   controllers: Sequence[str] = CONTROLLERS) -> None:
    """Box plots (log axis) of RMSE, MTE, RMS torque and chattering per joint and controller;
    runs with a non-finite value are left out of the box and counted under it. More than three
    controllers (variants): one row per metric, hip and knee side by side, names on the
    bottom row."""

    many = len(controllers) > 3
    if many:
        fig, grid = _agg_figure(len(REPORT_METRICS), len(JOINTS),
                                (max(9.0, 0.55 * len(controllers) * len(JOINTS) + 1.5),
                                 2.1 * len(REPORT_METRICS) + 1.6))
        axes = [[grid[m][j] for m in range(len(REPORT_METRICS))] for j in range(len(JOINTS))]
    else:
        fig, grid = _agg_figure(len(JOINTS), len(REPORT_METRICS), (13, 5.2))
        axes = [list(r) for r in grid]
    for j, joint in enumerate(JOINTS):
        for m, metric in enumerate(REPORT_METRICS):
            ax = axes[j][m]
            data, labels = [], []
            for c in controllers:
                x = column(rows, c, f"{metric}_{joint}")
                finite = x[np.isfinite(x) & (x > 0)]
                data.append(finite if finite.size else np.array([np.nan]))
                lost = x.size - finite.size
                if many:
                    labels.append(c + (f" ({lost} ∞)" if lost else ""))
                else:
                    labels.append(c.upper() + (f"\n({lost} ∞)" if lost else ""))
            ax.boxplot(data, whis=(5, 95), showfliers=True, widths=0.6,
                       flierprops={"markersize": 2, "alpha": 0.5})
            if many:
                last = m == len(REPORT_METRICS) - 1
                ax.set_xticks(range(1, len(controllers) + 1),
                              labels if last else [""] * len(labels), fontsize=8,
                              rotation=55 if last else 0, ha="right", rotation_mode="anchor")
                ax.set_title(f"{METRIC_LABELS[metric]}, {joint}", fontsize=9)
            else:
                ax.set_xticks(range(1, len(controllers) + 1), labels, fontsize=8)
                if j == 0:
                    ax.set_title(METRIC_LABELS[metric], fontsize=9)
                if m == 0:
                    ax.set_ylabel(joint, fontsize=9)
            ax.set_yscale("log")
            ax.tick_params(axis="y", labelsize=8)
            ax.grid(True, axis="y", which="major", alpha=0.3)
    fig.suptitle(f"Monte Carlo, {len({r['draw'] for r in rows})} draws (whiskers p5–p95)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=72)


def sweep_figure(rows: Sequence[Mapping[str, Any]], path: Path,
                 cases: Sequence[str] = CASES) -> None:
    """AFOFTSMC RMSE against each swept parameter; the paper's value dashed, CSMC's RMSE on
    the same case and joint dotted."""

    colors = {case: f"C{i}" for i, case in enumerate(cases)}
    styles = {"hip": "-", "knee": "--"}
    fig, axes = _agg_figure(2, 3, (11, 6.2))
    for ax, (key, (name, values, paper, log)) in zip(axes.flat, SWEEP.items()):
        for case in cases:
            for joint in JOINTS:
                ys, xs, div = [], [], []
                for v in values:
                    r = sweep_row(rows, key, v, case)
                    if r is None:
                        continue
                    y = float(r[f"rmse_{joint}"])
                    xs.append(float(v))
                    ys.append(y if math.isfinite(y) else np.nan)
                    if r["status"] == "diverged":
                        div.append((float(v), y))
                ax.plot(xs, ys, styles[joint], color=colors[case], marker="o", markersize=3,
                        label=f"{case} {joint}")
                for v, y in div:
                    if math.isfinite(y):
                        ax.plot([v], [y], "x", color="k", markersize=6)
            base = baseline_row(rows, case, "csmc")
            if base is not None and math.isfinite(float(base["rmse_knee"])):
                ax.axhline(float(base["rmse_knee"]), color=colors[case], linestyle=":",
                           linewidth=1)
        ax.axvline(paper, color="0.4", linestyle="--", linewidth=1)
        if log:
            ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{SWEEP_SYMBOLS[key]} ({name})" + (" — dashed: our default" if key == "L"
                                                         else " — dashed: paper"), fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(True, which="major", alpha=0.3)
    axes[0][0].set_ylabel("AFOFTSMC RMSE [rad]", fontsize=9)
    axes[1][0].set_ylabel("AFOFTSMC RMSE [rad]", fontsize=9)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=6, fontsize=8, frameon=False)
    fig.suptitle("One-at-a-time sweep of AFOFTSMC (dotted: CSMC knee RMSE on the same case; "
                 "x: diverged)", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=72)
