"""Monte-Carlo variants LAW[+OPTION...]: the names, their overrides in a draw, and what
+predict does behind a sensor delay."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ExoError
from exo_afoftsmc.control.sensor import Sensor, SensorConfig
from exo_afoftsmc.studies.closed_loop import run
from exo_afoftsmc.studies.monte_carlo.draw_runs import late_rmse
from exo_afoftsmc.studies.monte_carlo.execution import run_study
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, Study, UsageError
from exo_afoftsmc.studies.monte_carlo.variants import (
    VARIANT_OPTIONS, Variant, parse_variant, parse_variants)
from exo_afoftsmc.studies.scenario import load_scenario
from mc_helpers import SHORT, table

NO_LIMIT = {"torque_limit": [math.inf, math.inf]}


def test_variant_names_parse_into_law_and_options():
    v = parse_variant("afoftsmc+predict+dob")
    assert (v.name, v.law, v.options) == ("afoftsmc+predict+dob", "afoftsmc", ("predict", "dob"))
    assert v.parameters == ("delay_compensation", "delay_steps", "disturbance_observer")
    assert parse_variant("csmc") == Variant("csmc", "csmc", ())
    draw = {"sensor": {"delay": 2}, "plant": {"torque_limit": [120.0, 80.0]}}
    assert v.overrides(draw) == {"delay_compensation": "predict", "delay_steps": 2,
                                 "disturbance_observer": "dob"}
    # +predict follows the draw's delay and is off without one; +predict1 is fixed
    assert parse_variant("ftsmc+predict").overrides({"sensor": {"delay": 0}}) == {}
    assert parse_variant("ftsmc+predict1").overrides({"sensor": {"delay": 0}}) == \
        {"delay_compensation": "predict", "delay_steps": 1}
    assert parse_variant("csmc+limit").overrides(draw) == {"torque_limit": [120.0, 80.0]}
    assert parse_variant("csmc+limit").overrides({}) == {"torque_limit": [math.inf, math.inf]}
    # every option of the one table has overrides and a description
    for option, (values, laws, text) in VARIANT_OPTIONS.items():
        assert values and text and set(laws) <= set(CONTROLLERS), option


@pytest.mark.parametrize("names, expected", [
    (["afoftsmc+foo", "bar", "csmc"], ["afoftsmc+foo", "+foo", "bar: no law 'bar'", "2 names"]),
    (["csmc+eps"], ["csmc+eps: +eps applies to afoftsmc only"]),
    (["afoftsmc+predict+predict1"], ["+predict and +predict1 both set delay_steps"]),
    (["afoftsmc+predict+predict"], ["an option given twice"]),
    (["afoftsmc+"], ["'+' with nothing after it"]),
    (["csmc", "csmc"], ["given twice: csmc"]),
    ([], ["at least one"]),
])
def test_bad_variant_names_are_refused_each_named(names, expected):
    with pytest.raises(UsageError) as exc:
        parse_variants(names)
    for text in expected:
        assert text in str(exc.value)


def _rows(study):
    res = run_study(study, workers=1, sweep=False, show_progress=False)
    return {(r["draw"], r["controller"]): r for r in table(res)}


def _metrics(row):
    return {k: v for k, v in row.items() if k != "controller"}


def test_a_variant_runs_with_its_overrides_and_follows_the_study_delay():
    """With one period of delay afoftsmc+predict is another run than afoftsmc (the paper law
    diverges or is far worse); without delay +predict is off and the rows are the law's."""
    names = ("afoftsmc", "afoftsmc+predict", "afoftsmc+predict1")
    delayed = _rows(Study(seed=1, n=2, duration=SHORT, controllers=names,
                          fixed={"sensor": {"delay": 1}, "plant": NO_LIMIT}))
    undelayed = _rows(Study(seed=1, n=2, duration=SHORT, controllers=names,
                            fixed={"sensor": {"delay": 0}, "plant": NO_LIMIT}))
    for i in range(2):
        plain, comp = delayed[(i, "afoftsmc")], delayed[(i, "afoftsmc+predict")]
        assert _metrics(comp) != _metrics(plain)
        assert comp["status"] == "ok" and comp["rmse_late_knee"] < plain["rmse_late_knee"]
        # at delay 1, +predict and +predict1 are the same parameters
        assert _metrics(delayed[(i, "afoftsmc+predict1")]) == _metrics(comp)
        assert _metrics(undelayed[(i, "afoftsmc+predict")]) == _metrics(undelayed[(i, "afoftsmc")])
        # ... while a prediction without delay would have changed the run
        assert _metrics(undelayed[(i, "afoftsmc+predict1")]) != _metrics(undelayed[(i, "afoftsmc")])


def test_a_prediction_over_the_sensor_delay_restores_the_undelayed_tracking():
    """AFOFTSMC+predict behind a one-period sensor delay on the nominal plant tracks as well as
    the law without delay (late RMSE within 20 %), where the paper law with the same delay
    does not (its late RMSE is over 3x larger, or it diverges)."""
    def late(delay, compensation):
        sc = load_scenario("afoftsmc", "nominal", duration=1.0, overrides={"controller": {
            "delay_compensation": compensation, "delay_steps": max(delay, 1)}})
        gait, law, plant, steps = sc.build()
        with np.errstate(all="ignore"):
            try:
                r = run(gait, law, plant, steps, sensor=Sensor(SensorConfig(delay=delay)))
            except (ExoError, ValueError, ArithmeticError):    # a diverging plant
                return np.array([math.inf, math.inf])
        e = late_rmse(r.e)
        return np.where(np.isfinite(e), e, math.inf)
    undelayed, predicted, plain = late(0, "none"), late(1, "predict"), late(1, "none")
    assert np.all(predicted < 1.2 * undelayed), (predicted, undelayed)
    assert np.all(plain > 3 * predicted), (plain, predicted)
