"""The batch plant: each run is its scalar Plant (states, torques, disturbances, counters),
whatever its batch companions; a failing run is frozen with the scalar's error text."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.dynamics import LegParams
from exo_afoftsmc.base.errors import ExoError, ParameterError
from exo_plant_sim.batch_plant import BatchPlant
from exo_plant_sim.disturbance import BatchDisturbance, Disturbance, DisturbanceConfig
from exo_plant_sim.plant import Plant, PlantConfig

#: numpy's sin/cos give libm's bits here, so batch rows are bit-identical to scalar plants.
SAME_TRIG = all(np.sin(a) == math.sin(a) and np.cos(a) == math.cos(a)
                for a in np.linspace(-7.0, 7.0, 1001))


def scenarios():
    """Runs that differ in everything a Monte-Carlo study varies; torque scales that drive some
    into the stops and the saturation."""
    base = LegParams.anthropometric()
    dist = [DisturbanceConfig(), DisturbanceConfig("sin_t", (3.0, -1.5), 7.0),
            DisturbanceConfig("constant", (1.0, 2.0)), DisturbanceConfig("none"),
            DisturbanceConfig("sin_t", (-2.0, 4.0), 0.5)]
    runs = []
    for i in range(10):
        params = LegParams(**{**base.scaled(1.0 + 0.05 * i, 1.1 - 0.04 * i,
                                            0.95 + 0.01 * i).__dict__,
                              "damping": (0.1 * i, 0.05 * i), "stiffness": (0.2 * (i % 3), 0.0)})
        config = PlantConfig(params=params, dt=(0.001, 0.0005)[i % 2], substeps=10,
                             torque_limit=(math.inf, math.inf) if i % 3 == 0 else (15.0, 8.0 + i),
                             joint_lower=(-0.70 + 0.02 * i, -0.10),
                             joint_upper=(2.10, 2.40 - 0.1 * i), disturbance=dist[i % 5])
        x0 = np.array([0.1 * i, 0.2 + 0.05 * i, 0.3 - 0.1 * i, 0.0])
        runs.append((config, x0, 5.0 + 3.0 * i))
    return runs


def torques(runs, steps, seed=3):
    rng = np.random.default_rng(seed)
    scale = np.array([[s, s] for _, _, s in runs])
    return rng.uniform(-1.0, 1.0, (steps, len(runs), 2)) * scale


def scalar_trajectories(runs, u):
    """Per run: the states, applied torques and disturbances of its scalar Plant, its counters,
    and (step, text) of its error or None."""
    out = []
    for b, (config, x0, _) in enumerate(runs):
        plant = Plant(config, x0)
        xs, applied, dist, failure = [], [], [], None
        for k in range(len(u)):
            try:
                xs.append(plant.step(u[k, b]).copy())
            except ExoError as exc:
                failure = (k, str(exc))
                break
            applied.append(plant.applied.copy())
            dist.append(plant.last_disturbance.copy())
        out.append((np.array(xs), np.array(applied), np.array(dist),
                    plant.saturation_count.copy(), plant.limit_count.copy(), failure))
    return out


def batch_trajectories(runs, u):
    plant = BatchPlant([c for c, _, _ in runs], np.array([x0 for _, x0, _ in runs]))
    xs, applied, dist = [], [], []
    for k in range(len(u)):
        xs.append(plant.step(u[k]).copy())
        applied.append(plant.applied.copy())
        dist.append(plant.last_disturbance.copy())
    return plant, np.array(xs), np.array(applied), np.array(dist)


def assert_same(a, b):
    np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-12)
    if SAME_TRIG:
        assert np.array_equal(a, b)


def test_batch_plant_is_the_scalar_plant_of_each_run_step_by_step():
    runs = scenarios()
    u = torques(runs, 3000)
    scalar = scalar_trajectories(runs, u)
    plant, xs, applied, dist = batch_trajectories(runs, u)
    assert not plant.failed.any() and plant.failure == [None] * len(runs)
    assert plant.k == 3000
    np.testing.assert_allclose(plant.t, [3000 * c.dt for c, _, _ in runs])
    for b, (s_x, s_applied, s_dist, s_sat, s_lim, s_fail) in enumerate(scalar):
        assert s_fail is None
        assert_same(xs[:, b], s_x)
        assert_same(applied[:, b], s_applied)
        assert_same(dist[:, b], s_dist)
        assert plant.saturation_count[b].tolist() == s_sat.tolist()
        assert plant.limit_count[b].tolist() == s_lim.tolist()
    # the scenarios exercise what they are meant to
    assert (plant.saturation_count > 0).any() and (plant.limit_count > 0).any()
    assert (plant.saturation_count == 0).any()


def test_a_failing_run_is_frozen_with_the_scalar_error_and_the_others_carry_on():
    runs = scenarios()[:4]
    u = torques(runs, 400)
    u[120, 0] = (1e200, -1e200)             # run 0 has no torque limit: it diverges
    u[200, 2] = (np.nan, 1.0)               # run 2 gets an unusable torque
    scalar = scalar_trajectories(runs, u)
    plant, xs, applied, dist = batch_trajectories(runs, u)
    assert plant.failed.tolist() == [True, False, True, False]
    for b in (0, 2):
        step, text = scalar[b][5]
        assert (b, step) in ((0, 120), (2, 200))
        assert plant.failure[b] == text and plant.failed_step[b] == step
        assert_same(xs[:step, b], scalar[b][0])
        assert np.all(np.isnan(xs[step:, b])) and np.all(np.isnan(applied[step:, b]))
        assert np.all(np.isnan(dist[step:, b]))
        assert plant.saturation_count[b].tolist() == scalar[b][3].tolist()
        assert plant.limit_count[b].tolist() == scalar[b][4].tolist()
    assert "simulation diverged at step 120" in plant.failure[0]
    assert "torque must be 2 finite numbers" in plant.failure[2]
    for b in (1, 3):
        assert plant.failure[b] is None and plant.failed_step[b] == -1
        assert_same(xs[:, b], scalar[b][0])
        assert plant.saturation_count[b].tolist() == scalar[b][3].tolist()


def test_a_run_is_bit_identical_whatever_its_batch():
    runs = scenarios()
    u = torques(runs, 500)
    _, alone, _, _ = batch_trajectories(runs[4:5], u[:, 4:5])
    for members in ([4, 0], [9, 8, 7, 4], list(range(10)), [4] * 3 + [1]):
        _, xs, _, _ = batch_trajectories([runs[i] for i in members], u[:, members])
        assert np.array_equal(xs[:, members.index(4)], alone[:, 0])


def test_batch_disturbance_is_each_runs_disturbance():
    configs = [DisturbanceConfig(), DisturbanceConfig("sin_t", (3.0, -1.5), 7.0),
               DisturbanceConfig("constant", (1.0, -2.0)), DisturbanceConfig("none")]
    batch = BatchDisturbance(configs)
    dt = np.array([0.001, 0.0005, 0.002, 0.001])
    for k in (0, 1, 17, 2999):
        expected = [Disturbance(c).at(k, k * t) for c, t in zip(configs, dt)]
        assert np.array_equal(batch.at(k, k * dt), expected)


def test_batch_plant_refuses_mixed_substeps_and_bad_shapes():
    with pytest.raises(ParameterError, match="substeps"):
        BatchPlant([PlantConfig(substeps=10), PlantConfig(substeps=5)])
    with pytest.raises(ParameterError, match="initial_state"):
        BatchPlant([PlantConfig()] * 2, np.zeros((3, 4)))
    with pytest.raises(ParameterError, match="initial_state"):
        BatchPlant([PlantConfig()] * 2, np.array([[0.0, 0, 0, 0], [np.nan, 0, 0, 0]]))
    plant = BatchPlant([PlantConfig()] * 2)
    with pytest.raises(ParameterError, match="u"):
        plant.step(np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="configs"):
        BatchPlant([])
