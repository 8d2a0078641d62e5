"""The discrete disturbance observer (exo_afoftsmc/control/disturbance_observer.py) and its place in
SafeController: the one-step estimate against a known injected torque on the nominal model, the
low-pass, the command taken as applied (delay, safety filter), reset, bad parameters, and the
default loop left bit-identical.

Expected values are derived here: the plant is the nominal discrete model written out by hand
(math.md §2, explicit Euler) plus a known constant τ_d, so the one-step estimate must return
τ_d itself and its low-pass the step response τ_d (1 − a^k), a = exp(−2π f_c T)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from exo_afoftsmc.studies import closed_loop
from exo_afoftsmc.control.config import (CONTROLLER_PARAMS, build_controller, nominal_model,
                                            observer_config)
from exo_afoftsmc.control.delay import StatePredictor
from exo_afoftsmc.control.disturbance_observer import DisturbanceObserver, DobConfig
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.param_spec import resolve
from exo_afoftsmc.control.safety import SafeController, SafetyFilter
from exo_afoftsmc.studies.scenario import load_scenario
from exo_afoftsmc.control.sensor import Sensor, SensorConfig
from exo_afoftsmc.base.dynamics import LegParams
from leg_oracle import leg_terms

T = 0.001
TAU_D = np.array([3.0, -2.0])


#: the controller's default nominal parameters (Winter's tables for 1.814 m, 72.6 kg)
NOMINAL = LegParams.anthropometric(1.814, 72.6)


def euler_step(x, torque, p: LegParams = NOMINAL):
    """x(k+1) of the explicit-Euler nominal model (math.md §1-2), written out:
    q + T q̇, q̇ + T M⁻¹(τ − C q̇ − G)."""
    q1, q2, w1, w2 = x
    M, Cq, Gv = leg_terms(p, x)
    acc = np.linalg.solve(M, np.asarray(torque) - Cq - Gv)
    return np.array([q1 + T * w1, q2 + T * w2, w1 + T * acc[0], w2 + T * acc[1]])


@pytest.fixture(scope="module")
def model():
    return nominal_model(resolve(CONTROLLER_PARAMS))


def commands(n, seed=0):
    return np.random.default_rng(seed).normal(0.0, 10.0, (n, 2))


def hand_loop(obs, n, delay=0, x0=(0.2, 0.3, 0.5, -0.4)):
    """The nominal model stepped by hand with the command sent ``delay`` steps earlier plus
    τ_d; the observer sees every state and every command sent. Returns (raw, filtered) per
    step."""
    x = np.array(x0)
    sent = commands(n)
    raw, filt = [], []
    for k in range(n):
        obs.update(x)
        raw.append(obs.raw.copy())
        filt.append(obs.filtered.copy())
        obs.push(sent[k])
        applied = sent[k - delay] if k >= delay else np.zeros(2)
        x = euler_step(x, applied + TAU_D)
    return np.array(raw), np.array(filt)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_one_step_estimate_is_the_injected_torque_and_its_low_pass_the_step_response(model, delay):
    cfg = DobConfig(bandwidth=20.0, delay_steps=delay)
    a = math.exp(-2 * math.pi * 20.0 * T)
    assert cfg.pole == pytest.approx(a, rel=1e-15)
    raw, filt = hand_loop(DisturbanceObserver(model, cfg), 400, delay)
    np.testing.assert_array_equal(raw[0], [0.0, 0.0])             # no previous measurement
    np.testing.assert_array_equal(filt[0], [0.0, 0.0])
    np.testing.assert_allclose(raw[1:], np.broadcast_to(TAU_D, raw[1:].shape), rtol=0, atol=1e-9)
    k = np.arange(len(filt))[:, None]
    np.testing.assert_allclose(filt, TAU_D * (1 - a ** k), rtol=0, atol=1e-9)
    # within its time constant 1/(2π f_c) ≈ 8 ms the filtered estimate is 63 % there, in five
    # time constants within 1 %
    tc = round(1 / (2 * math.pi * 20.0) / T)
    assert np.all(np.abs(filt[tc] - TAU_D) <= np.abs(TAU_D) * (math.exp(-1) + 0.02))
    assert np.all(np.abs(filt[5 * tc:] - TAU_D) < 0.01 * np.abs(TAU_D))


def test_the_wrong_delay_assumption_mixes_commands_into_the_estimate(model):
    raw, _ = hand_loop(DisturbanceObserver(model, DobConfig(delay_steps=0)), 50, delay=1)
    assert np.max(np.abs(raw[2:] - TAU_D)) > 1.0


def test_filter_step_response_is_one_minus_a_to_the_k(model):
    """Feed the filter a unit step through the estimate (a fake model with f = x, M_b = T I:
    τ̂ = q̇(k) − q̇(k−1) − u), bandwidth 5 Hz."""

    class Unit:
        dt = T

        def terms(self, x):
            return np.array(x, dtype=float), T * np.eye(2)

    obs = DisturbanceObserver(Unit(), DobConfig(bandwidth=5.0))
    a = math.exp(-2 * math.pi * 5.0 * T)
    out = []
    for k in range(300):
        obs.update(np.array([0.0, 0.0, float(k), 2.0 * k]))       # Δq̇ = (1, 2) per step
        out.append(obs.filtered.copy())
        obs.push(np.zeros(2))
    k = np.arange(300)[:, None]
    np.testing.assert_allclose(np.array(out), np.array([1.0, 2.0]) * (1 - a ** k), atol=1e-12)


def test_a_repeated_or_non_finite_measurement_holds_the_estimate(model):
    obs = DisturbanceObserver(model, DobConfig())
    x = np.array([0.2, 0.3, 0.5, -0.4])
    obs.update(x)
    obs.push(np.zeros(2))
    assert np.all(obs.filtered == 0.0)                  # a held first sample: no estimate
    obs.update(x)
    obs.push(np.zeros(2))
    assert np.all(obs.filtered == 0.0)
    x1 = euler_step(x, TAU_D)
    obs.update(x1)
    np.testing.assert_allclose(obs.raw, TAU_D, atol=1e-9)
    held = obs.filtered.copy()
    obs.push(np.zeros(2))
    obs.update(np.array([np.nan, 0.3, 0.5, -0.4]))
    np.testing.assert_array_equal(obs.filtered, held)
    assert np.all(np.isfinite(obs.raw))


def test_reset_forgets_measurement_commands_and_estimate(model):
    obs = DisturbanceObserver(model, DobConfig(delay_steps=1))
    first = hand_loop(obs, 60, delay=1)
    obs.reset()
    assert np.all(obs.raw == 0.0) and np.all(obs.filtered == 0.0)
    again = hand_loop(obs, 60, delay=1)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])


def test_the_estimate_uses_the_command_sent_after_the_safety_filter(model):
    """Torque limit 5 N·m: the law's command saturates; the plant (nominal model by hand) gets
    the saturated command + τ_d and the estimate is still τ_d."""
    ctl = build_controller({"disturbance_observer": "dob", "torque_limit": [5.0, 5.0]})
    gait = load_scenario("afoftsmc", "nominal").build()[0]
    x = gait.sample(0.0).x_d + np.array([0.05, 0.05, 0.0, 0.0])
    raw, law_u = [], []
    for k in range(100):
        u = ctl.step(x, gait.sample(k * T))
        raw.append(ctl.signals[ctl.signal_groups.index("d_hat")].copy())
        law_u.append(ctl.law.signals[ctl.law.signal_groups.index("u")].copy())
        x = euler_step(x, u + TAU_D)
    assert ctl.safety.counts["saturation"].sum() > 50
    assert np.max(np.abs(np.array(law_u))) > 20.0
    np.testing.assert_allclose(np.array(raw[1:]), np.broadcast_to(TAU_D, (99, 2)), atol=1e-9)


def test_safe_controller_subtracts_the_filtered_estimate_and_publishes_it(model):
    ctl = build_controller({"disturbance_observer": "dob", "torque_limit": [np.inf, np.inf]})
    groups = ctl.signal_groups
    assert groups[-3:] == ("u_out", "d_hat", "d_hat_f")
    gait = load_scenario("afoftsmc", "nominal").build()[0]
    x = gait.sample(0.0).x_d
    for k in range(30):
        u = ctl.step(x, gait.sample(k * T))
        sig = dict(zip(groups, ctl.signals))
        np.testing.assert_array_equal(sig["d_hat_f"], ctl.observer.filtered)
        np.testing.assert_array_equal(sig["d_hat"], ctl.observer.raw)
        np.testing.assert_allclose(u, sig["u"] - sig["d_hat_f"], rtol=1e-12, atol=1e-12)
        x = euler_step(x, u + TAU_D)
    assert np.all(np.abs(ctl.observer.filtered) > 0.5 * np.abs(TAU_D))
    ctl.reset()
    assert np.all(ctl.observer.filtered == 0.0)
    assert np.all(ctl.observer.update(x + 0.1) == 0.0)      # no previous measurement: no estimate
    assert np.all(ctl.observer.raw == 0.0)


def test_prediction_with_the_estimate_adds_it_to_every_queued_command(model):
    pred = StatePredictor(model, 2)
    u1, u2, bias = np.array([10.0, -5.0]), np.array([3.0, 2.0]), np.array([1.5, -0.5])
    pred.push(u1)
    pred.push(u2)
    x = np.array([0.3, 0.4, 0.5, -1.0])
    np.testing.assert_allclose(pred.predict(x, bias), euler_step(euler_step(x, u1 + bias), u2 + bias),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(pred.predict(x), pred.predict(x, None))


def test_observer_delay_follows_the_delay_compensation():
    assert observer_config(resolve(CONTROLLER_PARAMS)).delay_steps == 0
    p = resolve(CONTROLLER_PARAMS, {"delay_compensation": "predict", "delay_steps": 2})
    assert observer_config(p).delay_steps == 2
    ctl = build_controller({"delay_compensation": "predict", "delay_steps": 2,
                            "disturbance_observer": "dob", "dob_bandwidth": 50.0})
    assert ctl.observer.config == DobConfig(bandwidth=50.0, delay_steps=2, dt=0.001)


def test_loop_with_a_measurement_delay_estimates_a_constant_torque():
    """RK4 plant with the nominal parameters and a constant τ_d, one period of sensor delay,
    prediction over one period: the filtered estimate settles at τ_d up to the Euler model's
    one-step error, and tracking is better than without the observer."""
    def late(dob):
        sc = load_scenario("csmc", "nominal", overrides={
            "controller": {"delay_compensation": "predict", "disturbance_observer": dob},
            "plant": {"disturbance": "constant", "disturbance_amplitude": TAU_D.tolist()}})
        gait, ctl, plant, _ = sc.build()
        r = closed_loop.run(gait, ctl, plant, 1500, sensor=Sensor(SensorConfig(delay=1)))
        return r
    on, off = late("dob"), late("none")
    est = on.signal("d_hat_f")[500:]
    np.testing.assert_allclose(est.mean(axis=0), TAU_D, atol=0.05)
    rmse = lambda r: np.sqrt(np.mean(r.e[500:] ** 2, axis=0))
    print("late RMSE with / without observer", rmse(on), rmse(off))
    assert np.all(rmse(on) < rmse(off))


# ------------------------------------------------------------------ defaults and parameters

def _run(overrides, law, case="mismatch_offset", steps=400, delay=0):
    sc = load_scenario(law, case, overrides={"controller": overrides})
    gait, ctl, plant, _ = sc.build()
    sensor = Sensor(SensorConfig(delay=delay)) if delay else None
    return closed_loop.run(gait, ctl, plant, steps, sensor=sensor)


@pytest.mark.parametrize("law", ["afoftsmc", "csmc", "ftsmc"])
@pytest.mark.parametrize("extra", [{}, {"delay_compensation": "predict"}])
def test_the_defaults_leave_the_loop_bit_identical(law, extra):
    """Option absent vs none (with a non-default bandwidth and window, which must not matter),
    and vs SafeController built as before the option existed: same states, commands, internals."""
    absent = _run(dict(extra), law, delay=1 if extra else 0)
    none = _run({**extra, "disturbance_observer": "none", "dob_bandwidth": 3.0,
                 "afoftsmc.epsilon_scale": 0.0, "afoftsmc.epsilon_window": 0.7}, law,
                delay=1 if extra else 0)
    assert absent.signal_groups == none.signal_groups
    assert "d_hat" not in absent.signal_groups
    for name in ("x", "u", "u_applied", "signals"):
        np.testing.assert_array_equal(getattr(absent, name), getattr(none, name))
    sc = load_scenario(law, "mismatch_offset", overrides={"controller": extra})
    gait, built, plant, _ = sc.build()
    plain = SafeController(built.law, SafetyFilter(built.safety.config), built.predictor)
    by_hand = closed_loop.run(gait, plain, plant, 400,
                              sensor=Sensor(SensorConfig(delay=1)) if extra else None)
    np.testing.assert_array_equal(by_hand.x, absent.x)
    np.testing.assert_array_equal(by_hand.signals, absent.signals)


@pytest.mark.parametrize("overrides,name", [
    ({"disturbance_observer": "kalman"}, "disturbance_observer"),
    ({"dob_bandwidth": 0.0}, "dob_bandwidth"),
    ({"dob_bandwidth": -5.0}, "dob_bandwidth"),
    ({"dob_bandwidth": 600.0}, "dob_bandwidth"),           # above 1/(2T) = 500 Hz
    ({"dob_bandwidth": float("nan")}, "dob_bandwidth"),
    ({"disturbance_observer": True}, "disturbance_observer"),
])
def test_bad_observer_parameters_are_refused_naming_the_parameter(overrides, name):
    with pytest.raises(ParameterError) as info:
        build_controller(overrides)
    assert info.value.name == name


@pytest.mark.parametrize("kwargs,name", [
    ({"bandwidth": 0.0}, "dob_bandwidth"), ({"bandwidth": 501.0}, "dob_bandwidth"),
    ({"bandwidth": float("inf")}, "dob_bandwidth"), ({"delay_steps": -1}, "delay_steps"),
    ({"delay_steps": 1.5}, "delay_steps"), ({"dt": 0.0}, "dt"),
])
def test_bad_dob_config_is_refused_by_name(kwargs, name):
    with pytest.raises(ParameterError) as info:
        DobConfig(**kwargs)
    assert info.value.name == name


def test_observer_and_model_must_share_dt(model):
    with pytest.raises(ParameterError, match="dt"):
        DisturbanceObserver(model, DobConfig(dt=0.002))


def test_update_config_changes_the_bandwidth_and_keeps_the_estimate(model):
    obs = DisturbanceObserver(model, DobConfig(bandwidth=20.0))
    hand_loop(obs, 20)
    kept = obs.filtered.copy()
    obs.update_config(DobConfig(bandwidth=100.0))
    np.testing.assert_array_equal(obs.filtered, kept)
    assert obs._a == pytest.approx(math.exp(-2 * math.pi * 100.0 * T))
    obs.update_config(DobConfig(bandwidth=100.0, delay_steps=1))
    assert np.all(obs.filtered == 0.0)



def test_the_estimate_inverts_the_lagrangian_model_too():
    """b = [0; T M_b⁻¹] holds for the discrete-Lagrangian model as well (M_b = M(q⁺)): with that
    model stepped as the plant plus τ_d, the one-step estimate is τ_d."""
    lag = nominal_model(resolve(CONTROLLER_PARAMS, {"model.discretization": "lagrangian"}))
    obs = DisturbanceObserver(lag, DobConfig())
    x = np.array([0.2, 0.3, 0.5, -0.4])
    for k, u in enumerate(commands(40, seed=4)):
        obs.update(x)
        if k:
            np.testing.assert_allclose(obs.raw, TAU_D, atol=1e-9)
        obs.push(u)
        x = lag.predict(x, u + TAU_D)
