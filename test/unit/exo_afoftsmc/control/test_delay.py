"""Delay compensation (exo_afoftsmc/control/delay.py): the state predictor and its effect on the loop
with the one-sample delay of real hardware."""
from __future__ import annotations

import numpy as np
import pytest

from exo_afoftsmc.studies import closed_loop
from exo_afoftsmc.control.config import CONTROLLER_PARAMS, build_controller, nominal_model
from exo_afoftsmc.control.delay import StatePredictor
from exo_afoftsmc.base.errors import ParameterError, SimulationError
from exo_afoftsmc.base.param_spec import resolve
from exo_afoftsmc.studies.scenario import load_scenario
from exo_afoftsmc.control.sensor import Sensor, SensorConfig


def test_prediction_applies_the_commands_sent_in_order_on_the_nominal_model():
    model = nominal_model(resolve(CONTROLLER_PARAMS))
    pred = StatePredictor(model, 2)
    x = np.array([0.3, 0.4, 0.5, -1.0])
    np.testing.assert_array_equal(pred.predict(x), model.predict(model.predict(x, np.zeros(2)), np.zeros(2)))
    u1, u2, u3 = np.array([10.0, -5.0]), np.array([3.0, 2.0]), np.array([-7.0, 1.0])
    for u in (u1, u2, u3):
        pred.push(u)
    np.testing.assert_array_equal(pred.predict(x), model.predict(model.predict(x, u2), u3))
    assert pred.lead_time == pytest.approx(2 * model.dt)
    pred.reset()
    np.testing.assert_array_equal(pred.predict(x), model.predict(model.predict(x, np.zeros(2)), np.zeros(2)))


@pytest.mark.parametrize("steps", [0, -1, 1.5, True])
def test_bad_delay_steps_are_refused_by_name(steps):
    with pytest.raises(ParameterError, match="delay_steps"):
        StatePredictor(nominal_model(resolve(CONTROLLER_PARAMS)), steps)


def test_the_paper_configs_keep_no_compensation():
    for law in ("afoftsmc", "csmc", "ftsmc"):
        scenario = load_scenario(law, "mismatch_offset")
        assert scenario.controller["delay_compensation"] == "none"
        assert build_controller(scenario.core("controller")).lead_time == 0.0
        hardware = load_scenario(f"{law}_hardware", "mismatch_offset")
        assert hardware.controller["delay_compensation"] == "adaptive"


def _late_rmse(law: str, compensation: str, delay: int) -> float:
    """AFOFTSMC/CSMC on the mismatch case with a `delay`-step measurement delay, no torque
    limit; RMSE of the last 3 s (inf if the loop diverged)."""
    scenario = load_scenario(law, "mismatch_offset", overrides={"controller": {
        "delay_compensation": compensation, "delay_steps": max(delay, 1)}}, duration=4.0)
    gait, ctl, plant, _ = scenario.build()
    try:
        r = closed_loop.run(gait, ctl, plant, 4000, sensor=Sensor(SensorConfig(delay=delay)))
    except (SimulationError, OverflowError, FloatingPointError):
        return float("inf")
    e = r.e[1000:]
    return float(np.sqrt(np.mean(e ** 2))) if np.all(np.isfinite(e)) else float("inf")


def test_prediction_makes_the_deadbeat_law_survive_the_delay_it_diverges_without():
    """The paper's AFOFTSMC (ε = 500: almost deadbeat) with two periods of delay and no torque
    limit runs away; with the predictor it tracks."""
    without = _late_rmse("afoftsmc", "none", 2)
    with_prediction = _late_rmse("afoftsmc", "predict", 2)
    no_delay = _late_rmse("afoftsmc", "none", 0)
    print(f"late RMSE: delay 2 none {without}, predict {with_prediction}, no delay {no_delay}")
    assert without > 0.1
    assert with_prediction < 0.01       # better than CSMC without delay (≈ 0.018 rad at the knee)


def test_a_changing_delay_and_skipped_states_predict_with_the_torques_that_act():
    """Each command acts from the update it was scheduled for; the prediction from a state
    steps the nominal model by hand with the torque acting in each period: the newest command
    whose update has come (zero before any)."""
    model = nominal_model(resolve(CONTROLLER_PARAMS))
    pred = StatePredictor(model, 1)
    T = pred.dt_ns
    x = np.array([0.3, 0.4, 0.5, -1.0])
    ua, ub = np.array([10.0, -5.0]), np.array([3.0, 2.0])
    pred.schedule(0, 2)                      # state 0, answered late: acts from update 2
    pred.push(ua)
    pred.schedule(3 * T, 1)                  # states 1, 2 skipped; state 3 in time: from 4
    np.testing.assert_array_equal(pred.predict(x), model.predict(x, ua))
    pred.push(ub)
    pred.schedule(4 * T, 3)                  # state 4: acts from 7; 4, 5, 6 under ub
    expected = model.predict(model.predict(model.predict(x, ub), ub), ub)
    np.testing.assert_array_equal(pred.predict(x), expected)
    assert pred.lead_time == pytest.approx(3 * model.dt)
    pred.schedule(0, 1)                      # from the start: zero, then ua from update 2
    np.testing.assert_array_equal(pred.applied_at(1 * T), np.zeros(2))
    np.testing.assert_array_equal(pred.applied_at(2 * T), ua)
    np.testing.assert_array_equal(pred.applied_at(5 * T), ub)


def test_a_command_never_acts_before_one_sent_earlier():
    pred = StatePredictor(nominal_model(resolve(CONTROLLER_PARAMS)), 1)
    T = pred.dt_ns
    pred.schedule(0, 5)
    pred.push(np.array([1.0, 1.0]))          # from update 5
    pred.schedule(1 * T, 1)                  # asks for update 2: but it is sent later
    pred.push(np.array([2.0, 2.0]))
    np.testing.assert_array_equal(pred.applied_at(3 * T), np.zeros(2))
    np.testing.assert_array_equal(pred.applied_at(5 * T), [2.0, 2.0])


def test_delay_estimator_counts_the_updates_until_the_command_arrives():
    """Stamps kT, states seen 300 µs after their update at best; with 200 µs of margin and a
    compute time learnt as 100 µs, a state seen on time is answered for the next update, one
    seen 0.7 ms late (its command out 1.0 ms after its update) for the one after, 1.8 ms late
    for the third."""
    from exo_afoftsmc.control.delay import DelayEstimator

    T = 1_000_000
    est = DelayEstimator(0.001, minimum=1, margin_s=0.0002)
    for _ in range(200):
        est.computed(100_000)
    base = 5_000_000_000
    assert est.steps(0, base + 300_000) == 1
    assert est.steps(T, base + T + 300_000) == 1
    assert est.steps(2 * T, base + 2 * T + 990_000) == 1
    assert est.steps(3 * T, base + 3 * T + 1_010_000) == 2
    assert est.steps(4 * T, base + 4 * T + 2_100_000) == 3
    assert DelayEstimator(0.001, minimum=2, margin_s=0.0).steps(0, base) == 2
