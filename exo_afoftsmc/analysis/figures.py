"""The paper's figures 3-6 of analysed runs (and the adaptive gain P), as PNG files.

Every figure is drawn on its own Agg canvas (:func:`agg_figure`), never through pyplot, so a
caller's matplotlib backend and open figures stay as they were. Long runs are drawn through
their envelope (the extremes per bucket of samples), and the session's mode transitions are
marked on every time axis.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from exo_afoftsmc.analysis.modes import UNKNOWN_MODE, mode_intervals
from exo_afoftsmc.analysis.run import Run, run_labels
from exo_afoftsmc.base.errors import InputError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["FIGURE_FILES", "agg_figure", "write_figures"]

#: File name of each figure, by what it shows.
FIGURE_FILES = {
    "tracking": "fig3_tracking.png",
    "torque": "fig4_control_inputs.png",
    "error": "fig5_tracking_errors.png",
    "sliding": "fig6_sliding_variables.png",
    "adaptive_gain": "fig_adaptive_gain.png",
}

_PLOT_BUCKETS = 1500
_MODE_SHADES = {"standing": "0.55", "starting": "tab:green", "stopping": "tab:orange"}
_OTHER_MODE_SHADE = "tab:purple"
_UNSHADED_MODES = ("walking", UNKNOWN_MODE)


def agg_figure(figsize: tuple[float, float], **kwargs: Any) -> Figure:
    """A matplotlib Figure of ``figsize`` [in] on its own Agg canvas (``kwargs`` go to Figure).

    No pyplot: the figure is in no global figure list and no backend is selected, so drawing and
    ``savefig`` leave the caller's matplotlib state alone. matplotlib is imported on the first
    call only.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _envelope(t: np.ndarray, y: np.ndarray, buckets: int = _PLOT_BUCKETS
              ) -> tuple[np.ndarray, np.ndarray]:
    """At most 2·buckets points that draw like (t, y): the extremes of each bucket, in order.

    A 60 s run at 1 kHz has 60 000 points per line, far more than a figure has pixel columns;
    keeping each bucket's minimum and maximum keeps the drawn envelope (chattering included)
    at a fraction of the rendering time.
    """
    n = y.size
    if n <= 4 * buckets:
        return t, y
    width = -(-n // buckets)
    full = n // width * width
    blocks = y[:full].reshape(-1, width)
    base = np.arange(blocks.shape[0]) * width
    lo = base + np.argmin(blocks, axis=1)
    hi = base + np.argmax(blocks, axis=1)
    picks = np.sort(np.concatenate([np.stack([lo, hi], axis=1).ravel(), np.arange(full, n)]))
    return t[picks], y[picks]


def _figure(joints: Sequence[str], title: str) -> tuple[Figure, Any]:
    """A figure titled ``title`` with one time-series subplot per joint, sharing the t axis."""
    fig = agg_figure((9.0, 2.6 * len(joints) + 0.8), layout="constrained")
    axes = fig.subplots(len(joints), 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title)
    for ax, joint in zip(axes, joints):
        ax.set_title(joint, fontsize="medium")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    return fig, axes


@dataclass(frozen=True)
class _ModeMarks:
    """What the time-series figures draw of the runs' modes: a vertical line per transition
    (t, forced), a label per new mode (t, mode), a light span per non-walking interval."""

    lines: tuple[tuple[float, bool], ...] = ()
    labels: tuple[tuple[float, str], ...] = ()
    spans: tuple[tuple[float, float, str], ...] = ()


def _mode_marks(runs: Sequence[Run]) -> _ModeMarks:
    """The marks of every run's transitions inside its plotted time, the same ones drawn once.

    A run whose first step is in a mode entered before it (a transition at negative t) gets
    that mode's label at its first step, without a line.
    """
    lines: dict[float, bool] = {}
    labels: dict[tuple[float, str], None] = {}
    spans: dict[tuple[float, float, str], None] = {}
    for run in runs:
        if not run.modes or run.steps == 0:
            continue
        intervals = mode_intervals(run)
        lo, hi = intervals[0].t_start, intervals[-1].t_end
        before = [c for c in run.modes if c.stamp_ns <= run.stamp_ns[0]]
        if before and before[-1].t < lo:
            labels[(round(lo, 6), before[-1].mode)] = None
        for change in run.modes:
            if lo <= change.t <= hi:
                at = round(change.t, 6)
                lines[at] = lines.get(at, False) or change.forced
                labels[(at, change.mode)] = None
        for i in intervals:
            if i.mode not in _UNSHADED_MODES:
                spans[(round(i.t_start, 6), round(i.t_end, 6), i.mode)] = None
    return _ModeMarks(tuple(lines.items()), tuple(labels), tuple(spans))


def _draw_mode_marks(axes: Any, marks: _ModeMarks) -> None:
    for ax in axes:
        for start, end, mode in marks.spans:
            ax.axvspan(start, end, color=_MODE_SHADES.get(mode, _OTHER_MODE_SHADE), alpha=0.1,
                       linewidth=0, zorder=0)
        for t, forced in marks.lines:
            ax.axvline(t, color="tab:red" if forced else "0.3", linewidth=0.6, linestyle=":",
                       zorder=1)
    top = axes[0]
    for t, mode in marks.labels:
        top.text(t, 0.97, f" {mode}", transform=top.get_xaxis_transform(), rotation=90,
                 ha="left", va="top", fontsize="x-small", color="0.2", clip_on=True)


def _save(fig: Figure, axes: Any, path: Path, marks: _ModeMarks) -> Path:
    _draw_mode_marks(axes, marks)
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="best")
    fig.savefig(path, dpi=110)
    return path


def _same_reference(a: Run, b: Run) -> bool:
    return (a.stamp_ns.shape == b.stamp_ns.shape and np.array_equal(a.stamp_ns, b.stamp_ns)
            and np.allclose(a.q_d, b.q_d, rtol=0.0, atol=1e-9))


def write_figures(runs: Sequence[Run], out_dir: str | Path) -> list[Path]:
    """The paper's figures 3-6 (and the adaptive gain P for AFOFTSMC runs) as PNG files.

    All runs overlaid in each figure, one subplot per joint of the first run (each run's
    columns matched by joint name). ``fig6`` only when some run has the sliding variable s,
    ``fig_adaptive_gain`` only when some run has P. When runs have modes, every figure marks
    each transition with a thin dotted line (red when forced) and the new mode's name at the
    top of its first subplot, and shades the non-walking intervals. Returns the files written.
    """
    if not runs:
        raise InputError("write_figures", "no runs to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    joints = list(runs[0].joints)
    labels = run_labels(runs)
    marks = _mode_marks(runs)

    def column(run: Run, values: np.ndarray | None, joint: str) -> np.ndarray | None:
        if values is None or joint not in run.joints:
            return None
        return values[:, run.joints.index(joint)]

    written = []
    fig, axes = _figure(joints, "Joint angles: reference and actual")
    plotted_refs: list[Run] = []
    for run, label in zip(runs, labels):
        new_ref = not any(_same_reference(run, r) for r in plotted_refs)
        for ax, joint in zip(axes, joints):
            if new_ref and (ref := column(run, run.q_d, joint)) is not None:
                name = "reference" if not plotted_refs else f"reference ({label})"
                ax.plot(*_envelope(run.t, ref), "k--", linewidth=1.2, label=name)
            if (q := column(run, run.q, joint)) is not None:
                ax.plot(*_envelope(run.t, q), linewidth=0.9, label=label)
        if new_ref:
            plotted_refs.append(run)
    for ax in axes:
        ax.set_ylabel("angle (rad)")
    written.append(_save(fig, axes, out / FIGURE_FILES["tracking"], marks))

    for key, attr, title, unit in (
            ("torque", "u_cmd", "Control inputs (commanded torque)", "torque (N·m)"),
            ("error", "e1", "Tracking errors e1 = q_d − q", "error (rad)")):
        fig, axes = _figure(joints, title)
        for run, label in zip(runs, labels):
            for ax, joint in zip(axes, joints):
                if (y := column(run, getattr(run, attr), joint)) is not None:
                    ax.plot(*_envelope(run.t, y), linewidth=0.8, label=label)
        for ax in axes:
            ax.set_ylabel(unit)
        written.append(_save(fig, axes, out / FIGURE_FILES[key], marks))

    if any(run.s is not None for run in runs):
        fig, axes = _figure(joints, "Sliding variables s")
        for run, label in zip(runs, labels):
            for ax, joint in zip(axes, joints):
                if (y := column(run, run.s, joint)) is not None:
                    ax.plot(*_envelope(run.t, y), linewidth=0.8, label=label)
        for ax in axes:
            ax.set_ylabel("s (rad/s)")
        written.append(_save(fig, axes, out / FIGURE_FILES["sliding"], marks))

    if any(run.P is not None for run in runs):
        fig, axes = _figure(joints, "Adaptive gain P = 1 − exp(−(s/ε)^(2m))")
        for run, label in zip(runs, labels):
            for ax, joint in zip(axes, joints):
                y = column(run, run.P, joint)
                if y is not None and np.any(y > 0):
                    tp, yp = _envelope(run.t, np.log10(np.where(y > 0, y, np.nan)))
                    ax.plot(tp, 10.0 ** yp, linewidth=0.8, label=label)
        for ax in axes:
            ax.set_ylabel("P (1)")
            ax.set_yscale("log")
        written.append(_save(fig, axes, out / FIGURE_FILES["adaptive_gain"], marks))
    return written
