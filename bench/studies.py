"""Studies at scale: the Monte-Carlo study on the batched offline core against the same runs
one scalar offline loop at a time, back to back in one process (the baseline), and the batched
loop's throughput at several batch sizes.

    python bench/studies.py [--quick]

Also a section of bench/run.py (``--only studies``). Nothing here asserts on timing.
"""
from __future__ import annotations

import argparse
import json
import time

STEPS_PER_S = 1000.0


def study_vs_serial(draws: int, duration: float, workers: int) -> dict:
    """Seconds for a ``draws``-draw study (--no-sweep, ``workers`` local processes, batched),
    and for its runs one scalar loop at a time in this process; the rows must agree."""
    from exo_afoftsmc.studies.monte_carlo.draw_runs import run_draw
    from exo_afoftsmc.studies.monte_carlo.execution import run_study
    from exo_afoftsmc.studies.monte_carlo.study import Study

    study = Study(seed=1, n=draws, duration=duration)
    t0 = time.perf_counter()
    result = run_study(study, workers, sweep=False, show_progress=False)
    batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    serial_rows = [r for i in range(draws) for r in run_draw((study, i))]
    serial = time.perf_counter() - t0

    def plain(rows):
        return [{k: v for k, v in r.items() if k != "wall"} for r in rows]

    runs = len(result.rows)
    steps = int(round(duration * STEPS_PER_S))
    return {"draws": draws, "runs": runs, "steps": steps, "workers": workers,
            "study_s": batched, "serial_s": serial, "same_rows": plain(result.rows) == plain(serial_rows),
            "run_steps_per_s": runs * steps / batched,
            "serial_run_steps_per_s": runs * steps / serial}


def batch_sizes(sizes: list[int], duration: float) -> list[dict]:
    """One process: one task of ``size // 3`` draws × the three laws; its wall time, and the
    part of it spent in the batched loop itself (``run_batch``; the rest builds the runs'
    scenarios and computes their metrics)."""
    from exo_afoftsmc.studies.monte_carlo import draw_runs
    from exo_afoftsmc.studies.monte_carlo.study import Study

    real = draw_runs.run_batch
    spent = []

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return real(*args, **kwargs)
        finally:
            spent.append(time.perf_counter() - t0)

    out = []
    draw_runs.run_batch = timed
    try:
        # warm-up: the first batch of a process loads the compiled RK4 from numba's cache
        draw_runs.run_draws((Study(seed=2, n=1, duration=0.01), (0,)))
        for size in sizes:
            draws = max(1, size // 3)
            study = Study(seed=2, n=draws, duration=duration)
            spent.clear()
            t0 = time.perf_counter()
            draw_runs.run_draws((study, tuple(range(draws))))
            wall = time.perf_counter() - t0
            run_steps = 3 * draws * duration * STEPS_PER_S
            out.append({"runs": 3 * draws, "s": wall, "loop_s": sum(spent),
                        "run_steps_per_s": run_steps / wall,
                        "loop_run_steps_per_s": run_steps / sum(spent)})
    finally:
        draw_runs.run_batch = real
    return out


def _timed_task(args: tuple[int, int, float]) -> dict:
    return batch_sizes([args[1]], args[2])[0]


def both_cores(size: int, duration: float, processes: int = 2) -> dict:
    """``processes`` tasks of ``size`` runs at once, one per core (as the study's two workers
    run them): the loops' run-steps per second of the slowest loop, summed."""
    import multiprocessing

    with multiprocessing.get_context().Pool(processes) as pool:
        tasks = pool.map(_timed_task, [(i, size, duration) for i in range(processes)])
    run_steps = sum(3 * max(1, size // 3) * duration * STEPS_PER_S for _ in tasks)
    return {"processes": processes, "runs_each": size, "loop_s": [t["loop_s"] for t in tasks],
            "task_s": [t["s"] for t in tasks],
            "loop_run_steps_per_s": run_steps / max(t["loop_s"] for t in tasks),
            "task_run_steps_per_s": run_steps / max(t["s"] for t in tasks)}


def measure(quick: bool = False) -> dict:
    draws, duration = (30, 1.0) if quick else (120, 3.0)
    return {"study": study_vs_serial(draws, duration, 2),
            "batches": batch_sizes([3, 30, 180] if quick else [3, 60, 180, 360], duration),
            "both_cores": both_cores(90 if quick else 180, duration)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    print(json.dumps(measure(ap.parse_args().quick), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
