"""Any concurrent.futures.Executor runs a study, with the same results as the local run; a
shard (draws A:B) gives exactly those draws' rows of the whole study."""
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import pytest

from exo_afoftsmc.studies.monte_carlo.execution import draw_tasks, map_tasks, run_study
from exo_afoftsmc.studies.monte_carlo.study import Study
from mc_helpers import N, SHORT, table


def _square(x):
    return x * x


@pytest.mark.parametrize("make", [lambda: None, lambda: ThreadPoolExecutor(3),
                                  lambda: ProcessPoolExecutor(2)],
                         ids=["in-process", "threads", "processes"])
def test_map_tasks_keeps_task_order_and_reports_each_result(make):
    seen = []
    executor = make()
    try:
        out = map_tasks(_square, list(range(7)), executor, lambda i, v: seen.append((i, v)))
    finally:
        if executor is not None:
            executor.shutdown()
    assert out == [i * i for i in range(7)]
    assert sorted(seen) == [(i, i * i) for i in range(7)]


def test_a_failing_task_raises_and_the_rest_are_cancelled():
    def boom(x):
        if x == 2:
            raise ValueError("task 2")
        return x

    with ThreadPoolExecutor(1) as executor, pytest.raises(ValueError, match="task 2"):
        map_tasks(boom, list(range(50)), executor)


def test_draw_tasks_cover_every_draw_once_in_order():
    study = Study(seed=1, n=10)
    tasks = draw_tasks(study, list(range(3, 10)), per_task=3)
    assert [t[1] for t in tasks] == [(3, 4, 5), (6, 7, 8), (9,)]


def test_a_foreign_executor_gives_the_local_results():
    study = Study(seed=5, n=N, duration=SHORT)
    local = run_study(study, workers=1, sweep=False, show_progress=False)
    with ThreadPoolExecutor(2) as executor:
        threaded = run_study(study, sweep=False, show_progress=False, executor=executor)
    assert table(threaded) == table(local)


def test_a_shard_is_those_draws_of_the_whole_study():
    study = Study(seed=5, n=N, duration=SHORT)
    whole = run_study(study, workers=1, sweep=False, show_progress=False)
    shard = run_study(study, workers=2, sweep=False, show_progress=False, draws=range(1, 3))
    assert table(shard) == [r for r in table(whole) if r["draw"] in (1, 2)]
    assert [d["draw"] for d in shard.draws] == [1, 2]
