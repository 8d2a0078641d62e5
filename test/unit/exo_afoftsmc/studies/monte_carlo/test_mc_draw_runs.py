"""One Monte-Carlo run: its status (ok, saturated, diverged) and why, what counts as a
divergence and what stops the study, and the overrides a draw hands to the scenario."""
import math

import pytest

from exo_afoftsmc.base.errors import ParameterError, SimulationError
from exo_afoftsmc.studies.monte_carlo import draw_runs
from exo_afoftsmc.studies.monte_carlo.draw_runs import run_draw, run_one
from exo_afoftsmc.studies.monte_carlo.study import Study


def test_divergent_and_saturating_runs_are_classified_not_dropped():
    base = {"plant": {"torque_limit": [5.0, 5.0], "initial_offset": [0.05, 0.05]}}
    assert run_one("afoftsmc", base, 0.05)["status"] == "saturated"
    # a 2 N·m actuator cannot hold the leg up against gravity: it falls to a hard stop
    weak = {"plant": {"torque_limit": [2.0, 2.0]}}
    row = run_one("csmc", weak, 1.5)
    assert row["status"] == "diverged" and row["reason"]


def test_a_plant_that_blows_up_is_a_diverged_run(monkeypatch):
    """The plant's SimulationError (a state that left the floats) makes the run diverged, with
    infinite metrics, not an aborted study."""
    def explode(*args, **kwargs):
        raise SimulationError("simulation diverged at step 7 (state [nan, nan, nan, nan])")
    monkeypatch.setattr(draw_runs, "run", explode)
    row = run_one("csmc", {}, 0.01)
    assert row["status"] == "diverged" and "diverged at step 7" in row["reason"]
    assert row["rmse_hip"] == math.inf and row["chattering_knee"] == math.inf


@pytest.mark.parametrize("error", [ValueError("bad shape"), ParameterError("x", "> 0", -1),
                                   ZeroDivisionError("division by zero"), KeyError("q")],
                         ids=["ValueError", "ParameterError", "ZeroDivisionError", "KeyError"])
def test_any_other_error_stops_the_study_instead_of_counting_as_divergence(monkeypatch, error):
    """A coding or set-up error inside the loop is not a result: it propagates."""
    def broken(*args, **kwargs):
        raise error
    monkeypatch.setattr(draw_runs, "run", broken)
    with pytest.raises(type(error)):
        run_one("csmc", {}, 0.01)


def test_a_real_divergence_is_counted_through_the_simulation_error():
    """Gains that make the law run away with no torque limit (the plant's SimulationError, or a
    non-finite state): diverged, the others fine, with the real loop."""
    wild = {"controller": {"afoftsmc.delta": 1e9, "afoftsmc.epsilon": 1.0e-6},
            "plant": {"torque_limit": [math.inf, math.inf]}}
    row = run_one("afoftsmc", wild, 0.2)
    assert row["status"] == "diverged", row["reason"]
    assert "diverged" in row["reason"] or "non-finite" in row["reason"] or "hard stop" in row["reason"]


def test_the_variant_overrides_reach_the_scenario(monkeypatch):
    seen = []
    real = draw_runs.load_scenario

    def spy(controller, case, **kwargs):
        seen.append((controller, dict(kwargs["overrides"]["controller"])))
        return real(controller, case, **kwargs)

    monkeypatch.setattr(draw_runs, "load_scenario", spy)
    st = Study(seed=2, n=1, duration=0.01, controllers=("csmc", "ftsmc+predict+limit"),
               fixed={"sensor": {"delay": 2}, "controller": {"csmc.q_c": 60.0}})
    run_draw((st, 0))
    limit = st.draw(0)["plant"]["torque_limit"]
    assert seen == [("csmc", {"csmc.q_c": 60.0}),
                    ("ftsmc", {"csmc.q_c": 60.0, "delay_compensation": "predict",
                               "delay_steps": 2, "torque_limit": limit})]


def test_the_batched_draws_give_the_scalar_loops_rows():
    """run_draws (every run of its draws in one batched loop) against run_draw (a scalar loop
    per run), variants included: the same rows, to the last bit."""
    from exo_afoftsmc.studies.monte_carlo.draw_runs import run_draws
    from exo_afoftsmc.studies.monte_carlo.study import Study

    study = Study(seed=4, n=4, duration=0.2,
                  controllers=("afoftsmc", "csmc", "ftsmc", "afoftsmc+predict", "csmc+dob",
                               "ftsmc+limit"))

    def plain(rows):
        return [{k: v for k, v in r.items() if k != "wall"} for r in rows]

    batched = run_draws((study, (0, 1, 2, 3)))
    assert [i for i, _ in batched] == [0, 1, 2, 3]
    for index, rows in batched:
        assert plain(rows) == plain(run_draw((study, index)))


def test_a_draw_gives_the_same_rows_in_any_batch():
    from exo_afoftsmc.studies.monte_carlo.draw_runs import run_draws
    from exo_afoftsmc.studies.monte_carlo.study import Study

    study = Study(seed=9, n=6, duration=0.1)
    alone = dict(run_draws((study, (4,))))
    together = dict(run_draws((study, (1, 4, 5))))

    def plain(rows):
        return [{k: v for k, v in r.items() if k != "wall"} for r in rows]

    assert plain(together[4]) == plain(alone[4])
