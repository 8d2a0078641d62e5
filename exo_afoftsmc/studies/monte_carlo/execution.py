"""How the runs of a Monte-Carlo study are executed: the one place that hands the draws and
the sweep points out to workers (today a local process pool, :func:`parallel_map`), puts the
results back in task order and shows the progress. Which worker runs a task, and when, never
changes a result: every task is a pure function of its arguments (the study's seed and a draw
index, or a sweep point)."""
from __future__ import annotations

import math
import multiprocessing
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence, TextIO

from exo_afoftsmc.studies.monte_carlo.draw_runs import run_draw
from exo_afoftsmc.studies.monte_carlo.stats import factor_table, status_counts, summarize, win_rates
from exo_afoftsmc.studies.monte_carlo.study import Study, draw_row
from exo_afoftsmc.studies.monte_carlo.sweep import run_sweep_point, sweep_points


class Progress:
    """A one-line progress bar on a terminal (nothing otherwise)."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self._last = -1.0

    def update(self, done: int) -> None:
        """Show ``done`` of the total (at most every 0.2 s, and always the last)."""
        if not self.enabled:
            return
        now = time.monotonic()
        if done < self.total and now - self._last < 0.2:
            return
        self._last = now
        elapsed = now - self.t0
        frac = done / self.total if self.total else 1.0
        width = 30
        bar = "#" * int(round(width * frac)) + "-" * (width - int(round(width * frac)))
        eta = elapsed / done * (self.total - done) if done else math.nan
        eta_text = f", ETA {_duration(eta)}" if done and done < self.total else ""
        self.stream.write(f"\r  {self.label} [{bar}] {done}/{self.total}, "
                          f"{_duration(elapsed)}{eta_text}   ")
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def parallel_map(func: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
                 progress: Progress | None = None) -> list[Any]:
    """``[func(t) for t in tasks]``, on ``workers`` processes (in this one if 1), in task order."""
    results: list[Any] = [None] * len(tasks)
    if workers <= 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            results[i] = func(task)
            if progress:
                progress.update(i + 1)
        return results
    with multiprocessing.get_context().Pool(min(workers, len(tasks)), _quiet_worker) as pool:
        done = 0
        for i, value in pool.imap_unordered(_indexed, [(func, i, t) for i, t in enumerate(tasks)]):
            results[i] = value
            done += 1
            if progress:
                progress.update(done)
    return results


def _quiet_worker() -> None:
    """Workers leave Ctrl-C to the parent, which stops the pool (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _indexed(item: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    func, i, task = item
    return i, func(task)


@dataclass
class StudyResult:
    """What :func:`run_study` gives: the draws (:func:`draw_row`), every run, the sweep, the
    wall times and the worker count; the statistics over the runs as properties."""

    study: Study
    draws: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    sweep: list[dict[str, Any]]
    mc_wall: float
    sweep_wall: float
    workers: int

    @property
    def counts(self) -> dict[str, dict[str, int]]:
        return status_counts(self.rows, self.study.controllers)

    @property
    def summary(self) -> list[dict[str, Any]]:
        return summarize(self.rows, self.study.controllers)

    @property
    def wins(self) -> dict[tuple[str, str, str], float]:
        return win_rates(self.rows, "rmse", self.study.controllers)

    @property
    def factors(self) -> list[dict[str, Any]]:
        return factor_table(self.draws, self.rows, self.study.controllers)


def run_study(study: Study, workers: int, sweep: bool = True,
              progress_stream: TextIO | None = None,
              show_progress: bool | None = None) -> StudyResult:
    """Run every draw (and the sweep) on ``workers`` processes."""
    stream = progress_stream or sys.stderr
    tasks = [(study, i) for i in range(study.n)]
    t0 = time.perf_counter()
    per_draw = parallel_map(run_draw, tasks, workers,
                            Progress(len(tasks), "monte carlo draws", stream, show_progress))
    mc_wall = time.perf_counter() - t0
    rows = [r for group in per_draw for r in group]
    draws = [draw_row(i, study.draw(i)) for i in range(study.n)]
    sweep_rows: list[dict[str, Any]] = []
    sweep_wall = 0.0
    if sweep:
        points = sweep_points()
        ctrl = dict(study.fixed.get("controller", {}))
        t1 = time.perf_counter()
        sweep_rows = parallel_map(run_sweep_point, [(p, study.duration, ctrl) for p in points],
                                  workers, Progress(len(points), "sensitivity sweep", stream,
                                                    show_progress))
        sweep_wall = time.perf_counter() - t1
    return StudyResult(study, draws, rows, sweep_rows, mc_wall, sweep_wall, workers)
