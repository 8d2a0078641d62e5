"""The OpenSim plant backend (issue 8): joint mapping, physics, determinism, the factory, the
offline case and the equivalent two-link parameters. Needs the opensim extra, which `make test`
installs: these tests are never skipped."""
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.studies.scenario import load_scenario
from exo_plant_sim.config import make_plant, opensim_config
from exo_plant_sim.disturbance import DisturbanceConfig
from exo_afoftsmc.base.dynamics import LegDynamics, LegParams
from exo_plant_sim.opensim_equivalent import equivalent, model_errors
from exo_plant_sim.opensim_plant import (COORDINATE_MAP, DEFAULT_MODEL, OpenSimPlant,
                                         OpenSimPlantConfig, from_opensim, import_opensim,
                                         to_opensim)
from exo_plant_sim.plant import Plant

import_opensim()   # not importorskip: a missing extra must fail, not skip
QUIET = DisturbanceConfig("none")
WIDE = dict(joint_lower=(-3.0, -3.0), joint_upper=(3.0, 3.0))


@pytest.fixture(scope="module")
def plant():
    """One quiet plant (muscles removed, no disturbance), reset by each test that uses it."""
    return OpenSimPlant(OpenSimPlantConfig(disturbance=QUIET))


def coordinate_values(p: OpenSimPlant):
    state = p._manager.getState()
    hip, knee = p.built.coordinates
    return ([hip.getValue(state), knee.getValue(state)],
            [hip.getSpeedValue(state), knee.getSpeedValue(state)])


def test_importing_opensim_leaves_the_library_path_alone():
    """`import opensim` rewrites LD_LIBRARY_PATH (to its PATH); ROS processes started later
    from the same process would then fail to load rclpy's libraries. import_opensim undoes it
    (checked in a fresh interpreter, where opensim is not imported yet)."""
    code = ("import os; os.environ['LD_LIBRARY_PATH'] = '/marker/lib'; path = os.environ['PATH']\n"
            "from exo_plant_sim.opensim_plant import import_opensim\n"
            "osim = import_opensim()\n"
            "assert os.environ['LD_LIBRARY_PATH'] == '/marker/lib', os.environ['LD_LIBRARY_PATH']\n"
            "assert os.environ['PATH'] == path and osim.Model is not None\n")
    root = Path(__file__).resolve().parents[3]
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


# ------------------------------------------------------------------ the joint mapping

def test_the_mapping_negates_the_knee_only():
    assert COORDINATE_MAP == (("hip_flexion_r", 1.0), ("knee_angle_r", -1.0))
    np.testing.assert_array_equal(to_opensim([0.3, 0.6]), [0.3, -0.6])
    np.testing.assert_array_equal(from_opensim(to_opensim([0.3, 0.6])), [0.3, 0.6])


def test_knee_range_maps_to_flexion_positive(plant):
    knee = plant.built.coordinates[1]
    lo, hi = sorted(from_opensim([0.0, knee.getRangeMin()])[1:].tolist()
                    + from_opensim([0.0, knee.getRangeMax()])[1:].tolist())
    assert lo == pytest.approx(-math.radians(10), abs=1e-6)
    assert hi == pytest.approx(math.radians(120), abs=1e-6)


def test_state_is_stored_in_opensim_coordinates(plant):
    plant.reset(np.array([0.3, 0.6, 0.1, -0.2]))
    q, dq = coordinate_values(plant)
    np.testing.assert_allclose(q, [0.3, -0.6], atol=1e-12)
    np.testing.assert_allclose(dq, [0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(plant.x, [0.3, 0.6, 0.1, -0.2], atol=1e-12)


def test_only_hip_and_knee_move(plant):
    assert plant.model.getCoordinateSet().getSize() == 2
    assert set(plant.built.welded) == {"ground_pelvis", "ankle_r", "hip_l", "knee_l", "ankle_l",
                                       "back"}
    assert plant.built.muscles == () and plant.model.getMuscles().getSize() == 0


@pytest.mark.parametrize("q", [(0.4, 0.0), (0.0, 0.6), (0.8, 1.2), (-0.3, 0.2)])
def test_gravity_torque_has_the_two_link_signs(plant, q):
    """The holding torque G(q) of the OpenSim leg has the signs (and roughly the size) of
    math.md §1's G(q): thigh forward → G1 > 0; shank hanging behind → G2 > 0."""
    g_os = plant.gravity(np.array(q))
    g_2l = LegDynamics(LegParams.anthropometric()).gravity(np.array(q))
    assert np.all(np.sign(g_os) == np.sign(g_2l)), (g_os, g_2l)
    np.testing.assert_allclose(g_os, g_2l, rtol=0.35)


def test_gravity_swings_the_leg_back_to_hanging(plant):
    plant.reset(np.array([0.4, 0.0, 0.0, 0.0]))
    for _ in range(20):
        plant.step(np.zeros(2))
    assert plant.x[2] < 0 and plant.x[0] < 0.4           # the thigh falls back
    plant.reset(np.array([0.0, 0.6, 0.0, 0.0]))
    for _ in range(20):
        plant.step(np.zeros(2))
    assert plant.x[3] < 0 and plant.x[1] < 0.6           # the flexed knee extends


def test_holding_torque_holds_and_a_positive_knee_torque_flexes(plant):
    q0 = np.array([0.2, 0.5])
    g = plant.gravity(q0)
    plant.reset(np.concatenate([q0, np.zeros(2)]))
    for _ in range(50):
        plant.step(g)
    np.testing.assert_allclose(plant.x, np.concatenate([q0, np.zeros(2)]), atol=1e-5)
    for extra, sign in ((np.array([0.0, 5.0]), 1), (np.array([0.0, -5.0]), -1),
                        (np.array([5.0, 0.0]), 1)):
        plant.reset(np.concatenate([q0, np.zeros(2)]))
        for _ in range(30):
            plant.step(g + extra)
        j = int(np.argmax(np.abs(extra)))
        assert sign * (plant.x[j] - q0[j]) > 1e-3 and sign * plant.x[2 + j] > 0
    # in OpenSim's own coordinate, the positive (flexing) knee torque made knee_angle_r fall
    assert coordinate_values(plant)[0][1] < -0.5 + 1e-9


# ------------------------------------------------------------------ physics

def test_free_swing_conserves_energy():
    """No muscles, torque, damping or disturbance: a large double-pendulum swing keeps its
    energy to 1e-5 J (its kinetic energy peaks above 3 J) at the default accuracy."""
    p = OpenSimPlant(OpenSimPlantConfig(disturbance=QUIET, **WIDE), np.array([0.5, 0.8, 0, 0]))
    e0 = p.energy()
    drift, kinetic = 0.0, 0.0
    for _ in range(2000):
        p.step(np.zeros(2))
        drift = max(drift, abs(p.energy() - e0))
        kinetic = max(kinetic, float(p.model.calcKineticEnergy(p._manager.getState())))
    assert p.limit_count.tolist() == [0, 0]
    assert kinetic > 3.0
    assert drift < 1e-5


def test_pd_law_tracks_a_slow_sine(plant):
    w = 2 * math.pi * 0.5

    def ref(t):
        return (np.array([0.3 + 0.2 * math.sin(w * t), 0.5 + 0.3 * math.sin(w * t)]),
                np.array([0.2 * w * math.cos(w * t), 0.3 * w * math.cos(w * t)]))

    q, dq = ref(0.0)
    plant.reset(np.concatenate([q, dq]))
    kp, kd = np.array([800.0, 400.0]), np.array([40.0, 20.0])
    worst = np.zeros(2)
    for k in range(2000):
        q, dq = ref(k * 1e-3)
        plant.step(kp * (q - plant.x[:2]) + kd * (dq - plant.x[2:]))
        worst = np.maximum(worst, np.abs(ref((k + 1) * 1e-3)[0] - plant.x[:2]))
    assert np.all(worst < 0.03), worst
    assert plant.limit_count.tolist() == [0, 0]


def test_runs_are_deterministic_and_reset_replays():
    cfg = OpenSimPlantConfig()                       # the paper's sin k disturbance included
    torques = np.random.default_rng(3).normal(0.0, 10.0, (300, 2))
    x0 = np.array([0.2, 0.4, 0.5, -1.0])

    def run(p):
        return np.array([p.step(u).copy() for u in torques])

    a = OpenSimPlant(cfg, x0)
    first = run(a)
    second = run(OpenSimPlant(cfg, x0))
    a.reset(x0)
    third = run(a)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, third)
    assert a.k == 300 and a.t == pytest.approx(0.3)


def test_saturation_and_hard_stops():
    p = OpenSimPlant(OpenSimPlantConfig(disturbance=QUIET, torque_limit=(20.0, 20.0)),
                     np.array([0.0, 0.3, 0.0, 0.0]))
    for _ in range(300):
        p.step(np.array([0.0, -100.0]))              # drive the knee into hyperextension
    np.testing.assert_array_equal(p.applied, [0.0, -20.0])
    assert p.saturation_count.tolist() == [0, 300]
    assert p.limit_count[1] > 0
    assert p.x[1] == pytest.approx(-0.10) and p.x[3] == 0.0
    assert coordinate_values(p)[0][1] == pytest.approx(0.10)
    for u in (np.array([np.nan, 0.0]), np.zeros(3)):
        with pytest.raises(InputError):
            p.step(u)


def test_damping_parameter_dissipates():
    p = OpenSimPlant(OpenSimPlantConfig(disturbance=QUIET, damping=(2.0, 1.0), **WIDE),
                     np.array([0.5, 0.8, 0, 0]))
    e0 = p.energy()
    for _ in range(500):
        p.step(np.zeros(2))
    assert p.energy() < e0 - 0.5


def test_passive_muscles_keep_the_right_leg_ones():
    p = OpenSimPlant(OpenSimPlantConfig(muscles="passive", disturbance=QUIET),
                     np.array([0.8, 1.2, 0.0, 0.0]))
    assert set(p.built.muscles) == {f"{m}_r" for m in (
        "hamstrings", "bifemsh", "glut_max", "iliopsoas", "rect_fem", "vasti", "gastroc",
        "soleus", "tib_ant")}
    assert p.model.getMuscles().getSize() == 9
    removed = OpenSimPlant(OpenSimPlantConfig(disturbance=QUIET), np.array([0.8, 1.2, 0, 0]))
    for _ in range(20):
        p.step(np.zeros(2))
        removed.step(np.zeros(2))
    assert np.all(np.isfinite(p.x))
    assert np.abs(p.x - removed.x).max() > 1e-4      # the passive muscles do act


def test_per_step_cost_is_well_under_real_time(plant):
    plant.reset(np.array([0.2, 0.4, 0.0, 0.0]))
    t0 = time.process_time()
    for k in range(500):
        plant.step(np.array([math.sin(k), -math.sin(k)]))
    assert (time.process_time() - t0) / 500 < 1e-3   # measured ≈ 0.1 ms; 1 ms is real time


def test_bad_model_files_are_named():
    with pytest.raises(InputError, match="no such model file"):
        OpenSimPlant(OpenSimPlantConfig(model_file="/nonexistent/leg.osim"))
    with pytest.raises(ParameterError, match="opensim.muscles"):
        OpenSimPlantConfig(muscles="active")


# ------------------------------------------------------------------ factory and case

def test_make_plant_picks_the_backend():
    x0 = np.zeros(4)
    assert type(make_plant({}, x0)) is Plant
    p = make_plant({"model": "opensim", "opensim.muscles": "remove"}, x0)
    assert isinstance(p, OpenSimPlant) and p.dyn is None
    assert opensim_config({}).model_file == str(DEFAULT_MODEL)
    for name, value in (("mass_scale", 1.2), ("substeps", 4), ("leg.exo_shank_mass", 1.5)):
        with pytest.raises(ParameterError, match=name):
            make_plant({"model": "opensim", name: value}, x0)


@pytest.mark.parametrize("controller", ["afoftsmc", "csmc", "ftsmc"])
def test_opensim_case_runs_offline_and_deterministically(controller):
    s = load_scenario(controller, "opensim", duration=0.3)
    assert s.plant["model"] == "opensim" and s.controller["controller_type"] == controller
    gait, law, plant, steps = s.build()
    assert isinstance(plant, OpenSimPlant) and steps == 300
    a, b = s.run(), s.run()
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    assert max(m.mte for m in a.metrics()) < 0.05


# ------------------------------------------------------------------ equivalent parameters

def test_equivalent_two_link_parameters(plant):
    eq = equivalent(plant)
    p = eq.params
    assert eq.bodies_thigh == ("femur_r",)
    assert set(eq.bodies_shank) == {"tibia_r", "talus_r", "calcn_r", "toes_r"}
    assert p.m1 == pytest.approx(8.98403823, rel=1e-6)
    assert p.m2 == pytest.approx(3.5810009 + 0.09658802 + 1.20735027 + 0.20920965, rel=1e-6)
    assert p.lc1 == pytest.approx(0.195031, rel=1e-4)
    assert p.I1 == pytest.approx(0.179501, rel=1e-4)
    assert 0.44 < p.l1 < 0.47 and 0.23 < p.lc2 < 0.29 and p.g == pytest.approx(9.80665)
    err_m, err_g = model_errors(plant, p)
    nom_m, nom_g = model_errors(plant, LegParams.anthropometric())
    assert err_m < 0.10 and err_g < 0.06            # what the two-link form leaves out
    assert nom_m > err_m and nom_g > err_g           # the controller's model is further off
