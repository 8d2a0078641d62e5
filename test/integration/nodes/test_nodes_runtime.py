"""Run-time parameter changes on the running controller, and the real-time mode."""
from __future__ import annotations

import os
import re
import sys
import time

import numpy as np
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir
from helpers import (call_service, read_bag, read_log, ros_env, run_experiment, running, stamps, stop,
                     test_node, wait_for_line)

JOINTS = ["hip_flexion_r", "knee_flexion_r"]
T_NS = 1_000_000


def node_cmd(module, *args):
    return [sys.executable, "-m", module, "--ros-args", *args]


def set_params(node, **values):
    req = SetParameters.Request()
    req.parameters = [Parameter(k.replace("__", "."), value=v).to_parameter_msg() for k, v in values.items()]
    return call_service(node, SetParameters, "/exo_controller/set_parameters", req).results


def test_runtime_gain_change_applies_next_step_and_bad_one_is_refused(tmp_path, ros_domain):
    """s = c1 e1 + e2 (CSMC surface, eq 50) recomputed from the published internals must use
    the new c after the change, and the old c before it."""
    env = ros_env(ros_domain)
    cfg = config_dir()
    with test_node("probe", ros_domain) as probe, \
         running(node_cmd("exo_reference.node", "--params-file", str(cfg / "reference.yaml"),
                          "-p", "duration:=60.1"), env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", str(cfg / "csmc.yaml")),
                 env, tmp_path / "ctl.log") as ctl, \
         running(node_cmd("exo_plant_sim.node", "--params-file", str(cfg / "plant_sim.yaml"),
                          "-p", "duration:=60.0",
                          "-p", "initial_offset:=[0.05, 0.05]"), env, tmp_path / "plant.log") as plant:
        got: list[JointState] = []
        probe.create_subscription(JointState, ros_io.INTERNALS_TOPIC, got.append, ros_io.LOOP_QOS)
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=probe.context)
        ex.add_node(probe)
        deadline = time.monotonic() + 120
        while len(got) < 200 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        ex.remove_node(probe)
        assert len(got) >= 200, read_log(plant) + read_log(ctl)

        bad = set_params(probe, csmc__q_c=-5.0)
        assert not bad[0].successful and "csmc.q_c" in bad[0].reason
        bad = set_params(probe, csmc__eps_c=[0.01])
        assert not bad[0].successful and "csmc.eps_c" in bad[0].reason
        ro = set_params(probe, controller_type="afoftsmc")
        assert not ro[0].successful
        ok = set_params(probe, csmc__c=[40.0, 30.0])
        assert ok[0].successful, ok[0].reason

        ex.add_node(probe)
        n_before = len(got)
        while len(got) < n_before + 300 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        ex.remove_node(probe)
        ex.shutdown()
        assert plant.poll() is None, "plant stopped: a bad change disturbed the loop?\n" + read_log(plant)
        stop(plant)
        stop(ctl)
        stop(ref)

    names = list(got[0].name)
    col = lambda g: [names.index(f"{g}/{j}") for j in JOINTS]  # noqa: E731
    vals = np.array([m.position for m in got])
    e1, e2, s = vals[:, col("e1")], vals[:, col("e2")], vals[:, col("s")]
    old = np.allclose(s, np.array([15.0, 10.0]) * e1 + e2, rtol=1e-9, atol=1e-12)
    assert not old  # the change must have taken effect
    is_new = np.all(np.isclose(s, np.array([40.0, 30.0]) * e1 + e2, rtol=1e-9, atol=1e-12), axis=1)
    is_old = np.all(np.isclose(s, np.array([15.0, 10.0]) * e1 + e2, rtol=1e-9, atol=1e-12), axis=1)
    switch = int(np.argmax(is_new))
    assert switch > 0 and np.all(is_old[:switch]) and np.all(is_new[switch:])
    assert "new gains applied" in read_log(tmp_path / "ctl.log")


def test_realtime_mode_runs_5_s_and_reports_deadline_misses(tmp_path, ros_domain):
    """CSMC: AFOFTSMC's almost-deadbeat reaching law is not stable with the one-sample delay
    of real time (README, "Real time"), so the real-time mode is exercised with CSMC."""
    env = ros_env(ros_domain)
    cfg = config_dir()
    with running(node_cmd("exo_reference.node", "--params-file", str(cfg / "reference.yaml"),
                          "-p", "use_sim_time:=false", "-p", "duration:=5.2"), env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", str(cfg / "csmc.yaml"),
                          "-p", "use_sim_time:=false"), env, tmp_path / "ctl.log") as ctl, \
         running(node_cmd("exo_plant_sim.node", "--params-file", str(cfg / "plant_sim.yaml"),
                          "-p", "time_mode:=realtime", "-p", "duration:=5.0"), env, tmp_path / "plant.log") as plant:
        assert plant.wait(timeout=180) == 0, read_log(plant)
        stop(ctl)
        stop(ref)
    log = read_log(tmp_path / "plant.log")
    assert "finished 5000 steps" in log
    missed = int(re.search(r"'missed_periods': (\d+)", log).group(1))
    print(f"realtime: {missed} missed periods of 5000 ({missed / 50:.2f} %)")
    print(re.search(r"latency_us_p50': [0-9.]+, 'latency_us_p99': [0-9.]+, 'latency_us_max': [0-9.]+", log).group(0))
    assert missed < 0.5 * 5000


def test_realtime_mode_applies_a_command_from_the_tick_after_its_state(tmp_path, ros_domain):
    """The one-sample delay of hardware: the torque the plant reports over period k → k+1
    (the effort of state k+1) is the command answering state k−1 or older, never the answer to
    state k, which arrives during period k and is latched at tick k+1."""
    proc = run_experiment(tmp_path, "csmc", "mismatch", ros_domain, "--time-mode", "realtime",
                          "--duration", "2.0")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for role in ("plant", "controller"):       # exo_experiment's real-time loops run SCHED_FIFO
        log = read_log(tmp_path / "logs" / "csmc_mismatch" / f"{role}.log")
        assert "real-time options: {'thread_priority': 'SCHED_FIFO 50'" in log, role
    bag = read_bag(tmp_path / "csmc_mismatch")
    states, commands = bag["/joint_states"], bag["/exo_controller/effort_command"]
    answer = {int(k): tuple(m.effort) for k, (_, m) in zip(stamps(commands) // T_NS, commands)}
    answered = {u: k for k, u in sorted(answer.items(), reverse=True) if u != (0.0, 0.0)}
    applied = {int(k): tuple(m.effort) for k, (_, m) in zip(stamps(states) // T_NS, states)}
    assert len(answered) > 1000 and len(applied) > 1500, (len(answered), len(applied))
    too_new = [(k, answered[u]) for k, u in applied.items() if u in answered and answered[u] > k - 2]
    assert not too_new, f"(state, answered state) {too_new[:5]}: a command acted in its own period"
    unsent = [k for k, u in applied.items() if u not in answered and u != (0.0, 0.0)]
    assert not unsent, f"states {unsent[:5]}: a torque that no command carried was applied"
    # How often the answer came in time for the next tick depends on the machine (BENCHMARKS.md).
    in_time = sum(answered.get(u) == k - 2 for k, u in applied.items())
    assert in_time > 0.2 * len(applied), (in_time, len(applied))


def test_controller_applies_its_real_time_options_to_the_loop_thread(tmp_path, ros_domain):
    """thread_priority / lock_memory / cpu_affinity / gc as parameters: read back from the
    kernel for the node's main thread (the one that spins), bounded in time (the node idles
    waiting for a reference, blocked, not busy)."""
    cpu = min(os.sched_getaffinity(0))
    with running(node_cmd("exo_afoftsmc.controller.node", "--params-file", str(config_dir() / "csmc.yaml"),
                          "-p", "thread_priority:=10", "-p", "lock_memory:=true",
                          "-p", f"cpu_affinity:='{cpu}'", "-p", "gc:=freeze"),
                 ros_env(ros_domain), tmp_path / "ctl.log") as ctl:
        wait_for_line(tmp_path / "ctl.log", "controller configured", timeout=60)
        assert os.sched_getscheduler(ctl.pid) == os.SCHED_FIFO
        assert os.sched_getparam(ctl.pid).sched_priority == 10
        assert os.sched_getaffinity(ctl.pid) == {cpu}
        status = open(f"/proc/{ctl.pid}/status").read()
        assert int(re.search(r"VmLck:\s+(\d+)", status).group(1)) > 10_000
        stop(ctl)
    log = read_log(tmp_path / "ctl.log")
    assert "real-time options: {'thread_priority': 'SCHED_FIFO 10'" in log and "frozen (" in log
