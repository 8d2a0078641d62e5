"""Delay compensation (exo_afoftsmc/delay.py): the state predictor and its effect on the loop
with the one-sample delay of real hardware."""
from __future__ import annotations

import numpy as np
import pytest

from exo_afoftsmc import closed_loop
from exo_afoftsmc.controller_config import CONTROLLER_PARAMS, build_controller, nominal_model
from exo_afoftsmc.delay import StatePredictor
from exo_afoftsmc.errors import ParameterError, SimulationError
from exo_afoftsmc.param_spec import resolve
from exo_afoftsmc.scenario import load_scenario
from exo_afoftsmc.sensor import Sensor, SensorConfig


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
        assert hardware.controller["delay_compensation"] == "predict"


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
