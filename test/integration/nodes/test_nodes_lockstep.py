"""The three real nodes as separate processes over DDS, in lockstep simulated time.

The paper's 3 s scenario for each controller must reproduce the offline loop (same YAML
files, no middleware) to within a tight tolerance, with exactly one state and one command
per step and consecutive stamps. Nothing here depends on wall-clock speed.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest

from exo_afoftsmc.base.config_files import config_dir
from exo_afoftsmc.studies.scenario import load_scenario
from helpers import (assert_matches_offline, FINAL_SENDS, by_name, domain_id_for, read_bag, read_log, ros_env,
                     run_experiment, running, stamps, step_commands, stop)

CASE = "mismatch_offset"
T_NS = 1_000_000
JOINTS = ["hip_flexion_r", "knee_flexion_r"]


@pytest.fixture(scope="module", params=["afoftsmc", "csmc", "ftsmc"])
def ros_run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"run_{request.param}")
    domain = domain_id_for(f"lockstep-{request.param}")
    proc = run_experiment(out, request.param, CASE, domain)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return request.param, out / f"{request.param}_{CASE}", read_bag(out / f"{request.param}_{CASE}")


def test_one_state_and_one_command_per_step_with_consecutive_stamps(ros_run):
    _, _, bag = ros_run
    steps = 3000
    for topic, msgs in (("/joint_states", bag["/joint_states"]),
                        ("/exo_controller/effort_command", step_commands(bag, steps)),
                        ("/exo_controller/internals", bag["/exo_controller/internals"])):
        st = stamps(msgs)
        assert len(st) == steps, topic
        np.testing.assert_array_equal(st, np.arange(steps) * T_NS, err_msg=topic)
    # The group command (for a ros2_control effort controller) has no consumer but the
    # recorder here: only the final zero torque goes out on it.
    group = [list(m.data) for _, m in bag["/effort_controller/commands"]]
    assert group == [[0.0, 0.0]] * FINAL_SENDS
    clock = np.array([m.clock.sec * 10**9 + m.clock.nanosec for _, m in bag["/clock"]])
    np.testing.assert_array_equal(clock, np.arange(0, steps, 10) * T_NS)   # clock_period 10 ms
    assert list(bag["/joint_states"][0][1].name) == JOINTS


def test_ros_loop_reproduces_offline_loop(ros_run):
    controller, _, bag = ros_run
    offline = load_scenario(controller, CASE).run()
    q = assert_matches_offline(bag, offline, JOINTS)
    internals = bag["/exo_controller/internals"]
    q_d = by_name(internals, "position", [f"q_d/{j}" for j in JOINTS])
    e = q_d - q
    ours = np.sqrt(np.mean(e ** 2, axis=0))
    ref = [m.rmse for m in offline.metrics()]
    np.testing.assert_allclose(ours, ref, rtol=1e-6)


def test_applied_effort_in_next_state_equals_command(ros_run):
    _, _, bag = ros_run
    applied = by_name(bag["/joint_states"], "effort", JOINTS)
    u = by_name(step_commands(bag, len(applied)), "effort", JOINTS)
    np.testing.assert_allclose(applied[1:], u[:-1], rtol=0, atol=0)


def test_two_runs_are_identical(tmp_path):
    domain = domain_id_for("lockstep-determinism")
    first = run_experiment(tmp_path / "a", "afoftsmc", CASE, domain, "--duration", "1.0")
    second = run_experiment(tmp_path / "b", "afoftsmc", CASE, domain, "--duration", "1.0")
    assert first.returncode == 0 and second.returncode == 0, first.stderr + second.stderr
    a = read_bag(tmp_path / "a" / f"afoftsmc_{CASE}")
    b = read_bag(tmp_path / "b" / f"afoftsmc_{CASE}")
    for topic, field in (("/joint_states", "position"), ("/exo_controller/effort_command", "effort")):
        np.testing.assert_array_equal(by_name(a[topic], field, JOINTS), by_name(b[topic], field, JOINTS))


@pytest.mark.parametrize("controller,options", [
    ("afoftsmc", {"disturbance_observer": "dob", "afoftsmc.epsilon_scale": 2.0}),
    ("csmc", {"delay_compensation": "predict", "disturbance_observer": "dob"}),
])
def test_ros_loop_reproduces_offline_loop_with_prediction_and_observer(tmp_path, controller, options):
    """The options beyond the paper run the same in the nodes as offline. Lockstep has no
    delay, so the predictor predicts for a delay that is not there: harmless for CSMC's slow
    reaching law, while AFOFTSMC's deadbeat one runs away without a torque limit (measured),
    so AFOFTSMC is checked with the observer and the adaptive ε."""
    domain = domain_id_for(f"lockstep-options-{controller}")
    proc = run_experiment(tmp_path, controller, CASE, domain, "--duration", "0.5",
                          *(x for k, v in options.items() for x in ("-p", f"controller:{k}={v}")))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    bag = read_bag(tmp_path / f"{controller}_{CASE}")
    offline = load_scenario(controller, CASE, duration=0.5,
                            overrides={"controller": options}).run()
    plain = load_scenario(controller, CASE, duration=0.5).run()
    assert np.abs(plain.u - offline.u).max() > 1e-3        # the options do change the loop
    q = by_name(bag["/joint_states"], "position", JOINTS)
    u = by_name(step_commands(bag, len(offline.u)), "effort", JOINTS)
    np.testing.assert_allclose(q, offline.x[:, :2], atol=1e-9)
    np.testing.assert_allclose(u, offline.u, atol=1e-6 * max(1.0, np.abs(offline.u).max()))
    names = list(bag["/exo_controller/internals"][0][1].name)
    assert "d_hat_f/hip_flexion_r" in names and "u_out/knee_flexion_r" in names


def node_cmd(module, *args):
    return [sys.executable, "-m", module, "--ros-args", *args]


def test_params_file_and_overrides(tmp_path, ros_domain):
    """-p overrides the params file: a 0.2 s run makes exactly 200 steps."""
    env = ros_env(ros_domain)
    cfg = config_dir()
    with running(node_cmd("exo_reference.node", "--params-file", str(cfg / "reference.yaml")), env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", str(cfg / "csmc.yaml"),
                          "-p", "csmc.q_c:=80.0"), env, tmp_path / "ctl.log") as ctl, \
         running(node_cmd("exo_plant_sim.node", "--params-file", str(cfg / "plant_sim.yaml"),
                          "-p", "duration:=0.2"), env, tmp_path / "plant.log") as plant:
        assert plant.wait(timeout=120) == 0, read_log(plant)
        assert "finished 200 steps" in read_log(plant)
        assert "csmc controller" in read_log(ctl)
        stop(ctl)
        stop(ref)


@pytest.mark.parametrize("module,params_file,override,name,rule", [
    ("exo_afoftsmc.controller.node", "afoftsmc.yaml", "afoftsmc.alpha:=1.5", "afoftsmc.alpha", "[0.0, 1.0]"),
    ("exo_afoftsmc.controller.node", "afoftsmc.yaml", "afoftsmc.beta_q:=2", "beta", "odd"),
    ("exo_afoftsmc.controller.node", "afoftsmc.yaml", "afoftsmc.sigma:=[2000.0, 0.6]", "sigma", "1 - sigma*dt"),
    ("exo_afoftsmc.controller.node", "csmc.yaml", "controller_type:=pid", "controller_type", "one of"),
    ("exo_afoftsmc.controller.node", "csmc.yaml", "csmc.bogus:=1.0", "csmc.bogus", "unknown"),
    ("exo_plant_sim.node", "plant_sim.yaml", "substeps:=0", "substeps", "[1, 1000]"),
    ("exo_plant_sim.node", "plant_sim.yaml", "damping:=[1.0]", "damping", "list of 2"),
    ("exo_reference.node", "reference.yaml", "gait.harmonics:=0", "gait.harmonics", "[1, 200]"),
])
def test_bad_parameter_exits_nonzero_naming_it(tmp_path, ros_domain, module, params_file, override, name, rule):
    import subprocess
    proc = subprocess.run(node_cmd(module, "--params-file", str(config_dir() / params_file), "-p", override),
                          env=ros_env(ros_domain), capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    text = proc.stdout + proc.stderr
    assert name in text and rule in text, text
    assert "Traceback" not in text, text
