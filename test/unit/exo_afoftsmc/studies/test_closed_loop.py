"""The offline closed loop: what it records, determinism, run length, the standard cases'
physics (math.md §6), and a sensor between plant and law (what the law sees, and when its
reference is sampled behind a measurement delay)."""
import math
import time

import numpy as np
import pytest

from exo_afoftsmc.control.sensor import Sensor, SensorConfig
from exo_afoftsmc.studies.closed_loop import RunResult, run
from exo_afoftsmc.studies.scenario import load_scenario
from exo_plant_sim.disturbance import DisturbanceConfig
from exo_afoftsmc.base.dynamics import LegDynamics, LegParams
from exo_plant_sim.plant import Plant, PlantConfig
from exo_reference.gait import GaitConfig, GaitReference

T = 0.001


class ConstantLaw:
    """A stand-in law: a fixed torque, one signal group."""

    name = "constant"
    signal_groups = ("s",)

    def __init__(self, torque):
        self.torque = np.asarray(torque, float)
        self.signals = np.zeros((1, 2))
        self.calls = []

    def step(self, x, ref):
        self.calls.append((x.copy(), ref.t))
        self.signals[0] = x[:2]
        return self.torque.copy()

    def reset(self):
        self.calls.clear()

    def update_config(self, config):
        pass


@pytest.fixture(scope="module")
def gait():
    return GaitReference(GaitConfig())


def test_run_records_state_k_and_the_command_answering_it(gait):
    """x[k+1] is one RK4 period from x[k] under u[k] + [5 sin k, −5 sin k] (eq 53), integrated
    here with the plant's dynamics directly."""
    x0 = gait.sample(0.0).x_d
    law = ConstantLaw([2.0, -1.0])
    result = run(gait, law, Plant(PlantConfig(), x0), 50)
    assert isinstance(result, RunResult) and result.law == "constant"
    assert result.x.shape == (50, 4) and result.u.shape == (50, 2) and result.signals.shape == (50, 1, 2)
    np.testing.assert_allclose(result.t, np.arange(50) * T)
    dyn = LegDynamics(LegParams())
    x = x0.copy()
    for k in range(50):
        np.testing.assert_allclose(result.x[k], x, rtol=1e-13, atol=1e-13)
        x = dyn.rk4_step(x, np.array([2.0, -1.0]) + 5 * math.sin(k) * np.array([1.0, -1.0]), T, 10)
    for k, (xk, tk) in enumerate(law.calls):
        np.testing.assert_array_equal(xk, result.x[k])
        assert tk == pytest.approx(k * T)
        np.testing.assert_allclose(result.x_d[k], gait.sample(k * T).x_d)
    np.testing.assert_allclose(result.e, result.x_d[:, :2] - result.x[:, :2])
    np.testing.assert_array_equal(result.signal("s"), result.x[:, :2])
    np.testing.assert_array_equal(result.u_applied, result.u)


def test_applied_torque_is_the_saturated_one(gait):
    plant = Plant(PlantConfig(torque_limit=(1.0, 0.5), disturbance=DisturbanceConfig("none")),
                  gait.sample(0.0).x_d)
    result = run(gait, ConstantLaw([3.0, -2.0]), plant, 5)
    np.testing.assert_array_equal(result.u, np.tile([3.0, -2.0], (5, 1)))
    np.testing.assert_array_equal(result.u_applied, np.tile([1.0, -0.5], (5, 1)))


@pytest.mark.parametrize("controller", ["afoftsmc", "csmc", "ftsmc"])
def test_a_run_is_deterministic(controller):
    scenario = load_scenario(controller, "mismatch_offset", duration=0.3)
    a, b = scenario.run(), scenario.run()
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.signals, b.signals)


@pytest.mark.parametrize("duration", [0.001, 0.25, 1.0])
def test_run_length_is_duration_over_t(duration):
    scenario = load_scenario("csmc", duration=duration)
    result = scenario.run()
    n = round(duration / 0.001)
    assert scenario.steps == n and len(result.t) == n
    assert result.t[-1] == pytest.approx((n - 1) * 0.001)


def test_offset_case_starts_005_rad_off_and_forgets_it():
    """x(0) = x_d(0) + 0.05 rad on both joints, velocities on the reference: e1(0) = −0.05 rad,
    so MTE ≥ 0.05 rad. The offset's share of the error (offset run minus plain mismatch run)
    dies out: s reaches its band within ~0.1 s (0.95^100 < 0.01 for Gao's law, faster for
    AFOFTSMC), then e1 decays at least like exp(−c t) with c ≥ 10, so at 0.5 s it is below
    2 · 0.05 · exp(−10 · 0.4) ≈ 1.8e-3 rad."""
    bound = 2 * 0.05 * math.exp(-10 * 0.4)
    for controller in ("afoftsmc", "csmc", "ftsmc"):
        off = load_scenario(controller, "mismatch_offset", duration=1.0).run()
        plain = load_scenario(controller, "mismatch", duration=1.0).run()
        np.testing.assert_allclose(off.e[0], [-0.05, -0.05], atol=1e-12)
        np.testing.assert_allclose(off.x[0, 2:], off.x_d[0, 2:], atol=1e-12)
        assert np.all(np.abs(off.e).max(axis=0) >= 0.05 - 1e-12)
        np.testing.assert_allclose(off.x_d, plain.x_d)
        assert np.abs(off.e[500:] - plain.e[500:]).max() < bound


def test_mismatch_costs_csmc_and_the_fractional_integral_rejects_it():
    """Unmodelled mass, inertia and damping are a slowly varying torque error: CSMC (a
    proportional-like surface) keeps an error of order (error torque)/(gains), AFOFTSMC's
    fractional integral of sig^β(e1) (λ < 0) drives it down."""
    nominal = load_scenario("csmc", "nominal").run()
    mismatch = load_scenario("csmc", "mismatch").run()
    fractional = load_scenario("afoftsmc", "mismatch").run()

    def rmse(r):
        return np.sqrt(np.mean(r.e ** 2, axis=0))

    print("RMSE csmc nominal", rmse(nominal), "csmc mismatch", rmse(mismatch),
          "afoftsmc mismatch", rmse(fractional))
    assert np.all(rmse(mismatch) > 5 * rmse(nominal))
    assert np.all(rmse(fractional) < rmse(mismatch) / 3)


def test_wall_time_of_one_3s_run_is_printed():
    scenario = load_scenario("afoftsmc", "nominal")
    t0 = time.perf_counter()
    result = scenario.run()
    wall = time.perf_counter() - t0
    print(f"one {scenario.duration:g} s AFOFTSMC run ({len(result.t)} steps): {wall:.3f} s wall")
    assert len(result.t) == 3000


# ---- the sensor between plant and law ------------------------------------------------------

def _loop(sensor=None, controller="afoftsmc", case="mismatch_offset", duration=0.1):
    gait, law, plant, steps = load_scenario(controller, case, duration=duration).build()
    return run(gait, law, plant, steps, sensor=sensor)


def test_ideal_sensor_gives_the_plain_loop_bit_for_bit():
    plain = _loop()
    ideal = _loop(Sensor(SensorConfig(), seed=3))
    for name in ("x", "x_d", "u", "u_applied", "signals"):
        np.testing.assert_array_equal(getattr(ideal, name), getattr(plain, name))


class Recorder:
    """A law stand-in that records what it is given."""

    name = "recorder"
    signal_groups = ("s",)

    def __init__(self):
        self.signals = np.zeros((1, 2))
        self.seen = []

    def step(self, x, ref):
        self.seen.append(np.array(x))
        return np.zeros(2)

    def reset(self):
        self.seen.clear()


def test_one_step_delay_shows_the_law_the_previous_state():
    gait, _, plant, _ = load_scenario("csmc", "nominal", duration=0.05).build()
    law = Recorder()
    result = run(gait, law, plant, 50, sensor=Sensor(SensorConfig(delay=1)))
    seen = np.array(law.seen)
    np.testing.assert_array_equal(seen[1:], result.x[:-1])   # y(k) = x(k − 1)
    np.testing.assert_array_equal(seen[0], result.x[0])      # the first reading fills the line


def test_closed_loop_without_a_sensor_is_unchanged():
    """The default argument keeps run() as it was: the law sees the true state itself."""
    gait, _, plant, _ = load_scenario("csmc", "nominal", duration=0.02).build()
    law = Recorder()
    result = run(gait, law, plant, 20)
    np.testing.assert_array_equal(np.array(law.seen), result.x)


class LeadRecorder(Recorder):
    """A delay-compensated law stand-in: records the time of the reference it is given."""

    def __init__(self, lead):
        super().__init__()
        self.lead_time = lead
        self.times = []

    def step(self, x, ref):
        self.times.append(ref.t)
        return super().step(x, ref)


@pytest.mark.parametrize("sensor_delay, lead_steps", [(0, 1), (1, 1), (2, 2), (2, 1), (1, 0)])
def test_every_law_gets_the_reference_at_the_measurement_time_plus_its_lead(sensor_delay,
                                                                           lead_steps):
    """What the study's +predict relies on: behind a sensor delay d the loop gives the law the
    reference at t(k − d) + lead (the node's state stamp + lead), t(0) + lead while the sensor
    still repeats its first reading; with delay_steps = d that is the reference at t(k)."""
    gait, _, plant, _ = load_scenario("csmc", "nominal", duration=0.02).build()
    dt = plant.config.dt
    law = LeadRecorder(lead_steps * dt)
    run(gait, law, plant, 20, sensor=Sensor(SensorConfig(delay=sensor_delay)))
    k = np.arange(20)
    np.testing.assert_allclose(law.times, (np.maximum(k - sensor_delay, 0) + lead_steps) * dt,
                               atol=1e-12)
