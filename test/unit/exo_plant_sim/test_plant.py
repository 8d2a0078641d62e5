"""The simulated plant: disturbance, saturation, hard stops, input checks."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_plant_sim.config import plant_config
from exo_plant_sim.disturbance import Disturbance, DisturbanceConfig
from exo_afoftsmc.base.dynamics import LegDynamics, LegParams
from exo_plant_sim.plant import Plant, PlantConfig


def test_paper_disturbance_is_5_sin_k():
    d = Disturbance(DisturbanceConfig())
    for k in (0, 1, 2, 17, 2999):
        np.testing.assert_allclose(d.at(k, k * 0.001), [5 * math.sin(k), -5 * math.sin(k)])
    d = Disturbance(DisturbanceConfig(kind="sin_t", amplitude=(2.0, 1.0), omega=3.0))
    np.testing.assert_allclose(d.at(500, 0.5), [2 * math.sin(1.5), math.sin(1.5)])
    np.testing.assert_allclose(Disturbance(DisturbanceConfig(kind="none")).at(3, 0.003), 0.0)


def test_plant_step_adds_disturbance_to_input_torque():
    cfg = PlantConfig(disturbance=DisturbanceConfig(kind="constant", amplitude=(2.0, -1.0)))
    plant = Plant(cfg, np.array([0.2, 0.4, 0.0, 0.0]))
    x1 = plant.step(np.array([1.0, 1.0]))
    ref = LegDynamics(LegParams()).rk4_step(np.array([0.2, 0.4, 0.0, 0.0]),
                                            np.array([3.0, 0.0]), 0.001, 10)
    np.testing.assert_allclose(x1, ref)
    assert plant.k == 1 and plant.t == pytest.approx(0.001)


def test_saturation_is_applied_and_counted():
    plant = Plant(PlantConfig(torque_limit=(10.0, 5.0), disturbance=DisturbanceConfig(kind="none")))
    plant.step(np.array([50.0, -2.0]))
    np.testing.assert_allclose(plant.applied, [10.0, -2.0])
    assert plant.saturation_count.tolist() == [1, 0]


def test_hard_stop_holds_joint_at_limit():
    plant = Plant(PlantConfig(joint_upper=(2.1, 0.5), disturbance=DisturbanceConfig(kind="none")),
                  np.array([0.0, 0.45, 0.0, 5.0]))
    for _ in range(50):
        x = plant.step(np.zeros(2))
    assert x[1] <= 0.5 + 1e-12
    assert plant.limit_count[1] >= 1


def test_plant_rejects_non_finite_torque():
    plant = Plant()
    with pytest.raises(InputError, match="finite"):
        plant.step(np.array([np.nan, 0.0]))
    with pytest.raises(InputError):
        plant.step(np.array([1.0]))


def test_plant_config_from_parameters_applies_mismatch():
    cfg = plant_config({"mass_scale": 1.2, "inertia_scale": 1.2, "damping": [1.0, 0.5]})
    base = LegParams.anthropometric()
    assert cfg.params.m1 == pytest.approx(1.2 * base.m1)
    assert cfg.params.I2 == pytest.approx(1.2 * base.I2)
    assert cfg.params.damping == (1.0, 0.5)


@pytest.mark.parametrize("name,value,rule", [
    ("mass_scale", -1.0, ">="), ("substeps", 0, ">="), ("disturbance", "noise", "one of"),
    ("damping", [1.0], "list of 2"), ("bogus", 1.0, "known parameter"),
    ("dt", 0.0, ">="),
])
def test_bad_plant_parameters_name_the_parameter(name, value, rule):
    with pytest.raises(ParameterError) as err:
        plant_config({name: value})
    assert name in str(err.value) and rule in str(err.value)


def test_joint_limits_must_be_ordered():
    with pytest.raises(ParameterError, match="joint_lower"):
        PlantConfig(joint_lower=(0.0, 0.0), joint_upper=(1.0, -1.0))
