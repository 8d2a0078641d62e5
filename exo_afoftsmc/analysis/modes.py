"""A run cut by the session's mode: the mode of each step, the intervals of one mode, and the
metrics per mode.

Each analysed step has the mode of the last transition (:attr:`Run.modes`) stamped at or before
its state stamp, :data:`UNKNOWN_MODE` before the first one; log times play no part, so late or
re-delivered mode messages change nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from exo_afoftsmc.analysis.run import Run
from exo_afoftsmc.base.errors import InputError
from exo_afoftsmc.control.metrics import JointMetrics, band_fraction, mae, mte, rmse, settle_time

__all__ = ["UNKNOWN_MODE", "ModeInterval", "mode_intervals", "mode_metrics", "step_modes"]

#: The mode of the steps before the first recorded transition.
UNKNOWN_MODE = "unknown"


@dataclass(frozen=True)
class ModeInterval:
    """A maximal stretch of consecutive analysed steps in one mode (rows start … stop − 1).

    ``t_start`` is the ``t`` of its first step, ``t_end`` that of its last step plus one control
    period (so an interval of one step lasts T).
    """

    mode: str
    start: int
    stop: int
    t_start: float
    t_end: float

    @property
    def steps(self) -> int:
        return self.stop - self.start

    @property
    def duration(self) -> float:
        """t_end − t_start [s]."""
        return self.t_end - self.t_start


def step_modes(run: Run) -> np.ndarray:
    """The mode of each analysed step (N,): that of the last transition stamped at or before
    the step's state stamp; :data:`UNKNOWN_MODE` before the first transition (every step of a
    run without modes)."""
    labels = np.array([UNKNOWN_MODE, *(c.mode for c in run.modes)], dtype=str)
    stamps = np.fromiter((c.stamp_ns for c in run.modes), np.int64, count=len(run.modes))
    return labels[np.searchsorted(stamps, run.stamp_ns, side="right")]


def mode_intervals(run: Run) -> tuple[ModeInterval, ...]:
    """The run's steps cut into maximal stretches of one mode (see :func:`step_modes`), in
    order. Consecutive transitions to the same mode make one interval; a mode that no analysed
    step falls in has none."""
    modes = step_modes(run)
    if modes.size == 0:
        return ()
    edges = np.flatnonzero(modes[1:] != modes[:-1]) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, modes.size]
    t = run.t
    return tuple(ModeInterval(str(modes[a]), int(a), int(b), float(t[a]), float(t[b - 1] + run.dt))
                 for a, b in zip(starts, stops))


def _pooled_metrics(run: Run, intervals: Sequence[ModeInterval], error_band: float,
                    sliding_band: float) -> list[JointMetrics]:
    """:func:`~exo_afoftsmc.analysis.run.run_metrics` over the steps of ``intervals`` together.

    Point-wise metrics (RMSE, MAE, MTE, RMS and peak torque, sliding band) are over all their
    steps. Chattering is the torque's total variation within each interval (never across the
    jump between two intervals) over the sum of their durations. Settle time is the worst
    interval's: the longest time from an interval's first step until |e1| stays below
    ``error_band`` to its end (inf if some interval ends outside the band).
    """
    rows = np.concatenate([np.arange(i.start, i.stop) for i in intervals])
    e, u = run.e1[rows], run.u_cmd[rows]
    t = run.t
    variation = sum(np.sum(np.abs(np.diff(run.u_cmd[i.start:i.stop], axis=0)), axis=0)
                    for i in intervals)
    duration = sum(i.duration for i in intervals)
    settle = np.max([settle_time(t[i.start:i.stop] - i.t_start, run.e1[i.start:i.stop],
                                 error_band) for i in intervals], axis=0)
    sliding = (band_fraction(run.s[rows], sliding_band) if run.s is not None
               else np.full(e.shape[1], np.nan))
    cols = [rmse(e), mae(e), mte(e), rmse(u), mte(u), variation / duration, settle, sliding]
    return [JointMetrics(*(float(c[j]) for c in cols)) for j in range(e.shape[1])]


def mode_metrics(run: Run, error_band: float = 0.01, sliding_band: float = 0.01
                 ) -> dict[str, list[JointMetrics]]:
    """Per mode, in the order the modes first occur in the run, the metrics per joint of
    :func:`~exo_afoftsmc.analysis.run.run_metrics` over that mode's steps, all its intervals
    pooled.

    Chattering and settle time need contiguous time: they are taken within each interval and
    combined (see :func:`mode_intervals`; chattering = total variation inside the intervals over
    their total duration, settle time = the longest over the intervals, measured from each
    interval's first step). Steps before the first transition form the mode
    :data:`UNKNOWN_MODE` (a run without modes has only that one).
    """
    if run.steps == 0:
        raise InputError(str(run.bag), "the run has no steps")
    by_mode: dict[str, list[ModeInterval]] = {}
    for interval in mode_intervals(run):
        by_mode.setdefault(interval.mode, []).append(interval)
    return {mode: _pooled_metrics(run, intervals, error_band, sliding_band)
            for mode, intervals in by_mode.items()}
