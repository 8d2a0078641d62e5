"""How the runs of a Monte-Carlo study are executed: the one place that hands the draws and
the sweep points out to workers, puts the results back in task order and shows the progress.

Any :class:`concurrent.futures.Executor` runs the tasks (:func:`map_tasks`): the local process
pool by default (:func:`local_executor`), a Dask cluster with ``--scheduler``
(:func:`dask_executor`, ``distributed.Client.get_executor()``), or any other pool with the same
interface (``mpi4py.futures.MPIPoolExecutor``, Ray's ``ray.util.ActorPool``-backed executors):
pass it to :func:`run_study`. Which worker runs a task, and when, never changes a result: every
task is a pure function of its arguments (the study's seed and draw indices, or a sweep point),
so ``runs.csv`` is the same byte for byte whatever the executor and the number of workers."""
from __future__ import annotations

import math
import multiprocessing
import signal
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence, TextIO

from exo_afoftsmc.base.dynamics import compiled_rk4
from exo_afoftsmc.studies.monte_carlo.draw_runs import run_draws
from exo_afoftsmc.studies.monte_carlo.stats import factor_table, status_counts, summarize, win_rates
from exo_afoftsmc.studies.monte_carlo.study import Study, UsageError, draw_row
from exo_afoftsmc.studies.monte_carlo.sweep import run_sweep_point, sweep_points

#: At most this many draws per task (one batch of draws × controllers runs): the batch's step
#: cost is amortised over its runs well before this, and an interrupted study loses at most
#: the tasks in flight.
MAX_DRAWS_PER_TASK = 64


def draws_per_task(draws: int, workers: int) -> int:
    """Draws per task: the draws spread evenly over ``workers``, at most
    :data:`MAX_DRAWS_PER_TASK` (a task's result does not depend on its size)."""
    return max(1, min(MAX_DRAWS_PER_TASK, math.ceil(draws / max(1, workers))))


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


def local_executor(workers: int) -> Executor | None:
    """A pool of ``workers`` processes on this machine, or None (run in this process) for 1."""
    if workers <= 1:
        return None
    compiled_rk4()      # loaded here once: forked workers inherit the batch plant's kernel
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(),
                               initializer=_quiet_worker)


@contextmanager
def dask_executor(address: str, timeout: float = 10.0) -> Iterator[Executor]:
    """The executor of the Dask cluster whose scheduler is at ``address`` (tcp://HOST:PORT)."""
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed: pip install "
                         "'exo_afoftsmc[cluster]' (or 'dask[distributed]')") from None
    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"--scheduler {address}: cannot reach the scheduler ({exc})") from None
    try:
        yield client.get_executor()
    finally:
        client.close()


def map_tasks(func: Callable[[Any], Any], tasks: Sequence[Any], executor: Executor | None,
              on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``[func(t) for t in tasks]`` in task order, on ``executor`` (in this process if None);
    ``on_result(i, value)`` is called here as each task finishes, in the order they finish.
    On an error or Ctrl-C the tasks not yet started are cancelled."""
    results: list[Any] = [None] * len(tasks)
    if executor is None:
        for i, task in enumerate(tasks):
            results[i] = func(task)
            if on_result:
                on_result(i, results[i])
        return results
    futures = {executor.submit(func, task): i for i, task in enumerate(tasks)}
    try:
        for future in as_completed(futures):
            i = futures[future]
            results[i] = future.result()
            if on_result:
                on_result(i, results[i])
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    return results


def _quiet_worker() -> None:
    """Workers leave Ctrl-C to the parent, which stops the pool (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def draw_tasks(study: Study, indices: Sequence[int], per_task: int
               ) -> list[tuple[Study, tuple[int, ...]]]:
    """The draws in ``indices`` as tasks of ``per_task`` consecutive draws each."""
    chunk = max(1, int(per_task))
    return [(study, tuple(indices[i:i + chunk])) for i in range(0, len(indices), chunk)]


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


def run_study(study: Study, workers: int = 1, sweep: bool = True,
              progress_stream: TextIO | None = None, show_progress: bool | None = None,
              executor: Executor | None = None, draws: Sequence[int] | None = None,
              done: dict[int, list[dict[str, Any]]] | None = None,
              on_draw: Callable[[int, list[dict[str, Any]]], None] | None = None) -> StudyResult:
    """Run the draws ``draws`` (default every draw of the study) and, with ``sweep``, the sweep.

    ``executor`` runs the tasks (default: a local pool of ``workers`` processes). ``done`` holds
    the rows of draws already run (a resumed study): they are not run again. ``on_draw(index,
    rows)`` is called as each draw's runs finish (``runs.csv`` written as runs finish)."""
    stream = progress_stream or sys.stderr
    indices = list(range(study.n) if draws is None else draws)
    done = dict(done or {})
    todo = [i for i in indices if i not in done]
    owned = executor is None
    pool = local_executor(workers) if owned else executor
    tasks = draw_tasks(study, todo, draws_per_task(len(todo), workers if owned
                                                   else _worker_count(pool)))
    progress = Progress(len(indices), "monte carlo draws", stream, show_progress)
    finished = len(indices) - len(todo)
    progress.update(finished)

    def collect(_: int, chunk: list[tuple[int, list[dict[str, Any]]]]) -> None:
        nonlocal finished
        for index, rows in chunk:
            done[index] = rows
            if on_draw:
                on_draw(index, rows)
        finished += len(chunk)
        progress.update(finished)

    t0 = time.perf_counter()
    sweep_rows: list[dict[str, Any]] = []
    sweep_wall = 0.0
    try:
        map_tasks(run_draws, tasks, pool, collect)
        mc_wall = time.perf_counter() - t0
        if sweep:
            points = sweep_points()
            ctrl = dict(study.fixed.get("controller", {}))
            sweep_progress = Progress(len(points), "sensitivity sweep", stream, show_progress)
            t1 = time.perf_counter()
            sweep_rows = map_tasks(run_sweep_point, [(p, study.duration, ctrl) for p in points],
                                   pool, lambda i, _: sweep_progress.update(i + 1))
            sweep_wall = time.perf_counter() - t1
    finally:
        if owned and pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    rows = [r for i in indices for r in done[i]]
    draw_rows = [draw_row(i, study.draw(i)) for i in indices]
    n_workers = workers if owned else _worker_count(pool)
    return StudyResult(study, draw_rows, rows, sweep_rows, mc_wall, sweep_wall, n_workers)


def _worker_count(executor: Executor) -> int:
    """Workers of an executor that says (a Dask client's executor, a process pool), else 0."""
    client = getattr(executor, "_client", None)
    if client is not None:
        try:
            return sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
        except Exception:  # noqa: BLE001 - a count for the report only
            return 0
    return int(getattr(executor, "_max_workers", 0) or 0)
