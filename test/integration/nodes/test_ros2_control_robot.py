"""exo_controller against a robot that speaks ros2_control on the wire (exo_plant_sim in
``time_mode: ros2_control``, config/robot_ros2_control.yaml): it starts without anybody
listening to its own topics, tracks in the robot's wall-clock time, and leaves the safe torque
as the command the robot holds after every way of stopping.

Real time on a shared 2-core machine: only loose bounds on timing; tracking is judged by the
robot's measured states against the reference gait, started where the controller placed it."""
from __future__ import annotations

import os
import re
import signal
import sys
import time

import numpy as np
import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.experimental import EventsExecutor
from rclpy.qos import qos_profile_system_default
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir
from exo_afoftsmc.studies.scenario import load_scenario
from exo_reference.config import gait_config
from exo_reference.gait import GaitReference
from helpers import call_spinning, read_log, ros_env, running, stop, test_node, wait_for_line

JOINTS = ["hip_flexion_r", "knee_flexion_r"]
ROBOT_JOINTS = ["hip_flexion_l", "knee_flexion_l", "ankle_angle_l", "ankle_angle_r",
                "knee_flexion_r", "hip_flexion_r"]
#: raises in the law's step after this many steps (the injected-exception case)
FAULT_AFTER = 1500
#: the gait exo_reference publishes with config/reference.yaml (an independent oracle of q_d)
REFERENCE = GaitReference(gait_config(load_scenario("csmc_hardware", "nominal").core("reference")))
_INJECT = (
    "import exo_afoftsmc.control.sliding_mode as sm\n"
    "orig = sm.Csmc.step\n"
    "calls = [0]\n"
    "def step(self, x, ref):\n"
    "    calls[0] += 1\n"
    f"    if calls[0] > {FAULT_AFTER}:\n"
    "        raise ZeroDivisionError('injected fault in the law')\n"
    "    return orig(self, x, ref)\n"
    "sm.Csmc.step = step\n"
    "from exo_afoftsmc.controller.node import main\n"
    "main()\n")


def cfg(name: str) -> str:
    return str(config_dir() / name)


def node_cmd(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, "--ros-args", *args]


def controller_cmd(law: str, *params: str, inject: bool = False) -> list[str]:
    head = [sys.executable, "-c", _INJECT] if inject else [sys.executable, "-m",
                                                          "exo_afoftsmc.controller.node"]
    return head + ["--ros-args", "--params-file", cfg(f"{law}_hardware.yaml"),
                   *(x for p in params for x in ("-p", p))]


class Probe:
    """The lab's view: the robot's /joint_states (what it measures and applies) and the group commands."""

    def __init__(self, node) -> None:
        self.node = node
        self.states: list[tuple[float, int, dict[str, tuple[float, float, float]]]] = []
        self.commands: list[tuple[float, list[float]]] = []
        node.create_subscription(JointState, ros_io.STATE_TOPIC, self._on_state,
                                 qos_profile_system_default)
        node.create_subscription(Float64MultiArray, ros_io.GROUP_COMMAND_TOPIC,
                                 lambda m: self.commands.append((time.time(), list(m.data))),
                                 qos_profile_system_default)
        self.ex = EventsExecutor(context=node.context)   # the cheapest: the machine is shared
        self.ex.add_node(node)

    def _on_state(self, m: JointState) -> None:
        values = {n: (p, v, e) for n, p, v, e in zip(m.name, m.position, m.velocity, m.effort)}
        self.states.append((time.time(), ros_io.stamp_to_ns(m.header.stamp), values))
        self.names = list(m.name)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)

    def spin_until(self, cond, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.ex.spin_once(timeout_sec=0.01)

    def effort(self, last: int = 1) -> np.ndarray:
        """The torque the robot applied, our joints, over the last ``last`` states."""
        return np.array([[s[2][j][2] for j in JOINTS] for s in self.states[-last:]])

    def tracking_errors(self, start_ns: int, since_ns: int) -> np.ndarray:
        """q_d − q of the robot's states from ``since_ns`` on, q_d the reference gait (as
        exo_reference publishes it) started at ``start_ns`` (the controller's log says when)."""
        picked = [s for s in self.states if s[1] >= since_ns]
        t = np.array([(s[1] - start_ns) * 1e-9 for s in picked])
        q = np.array([[s[2][j][0] for j in JOINTS] for s in picked])
        return REFERENCE.evaluate(t)[0] - q

    def call(self, srv_type, name: str, request):
        return call_spinning(self.node, self.spin_until, srv_type, name, request)

    def transition(self, transition_id: int) -> bool:
        return self.call(ChangeState, "/exo_controller/change_state",
                         ChangeState.Request(transition=Transition(id=transition_id))).success

    def lifecycle_state(self) -> str:
        return self.call(GetState, "/exo_controller/get_state", GetState.Request()).current_state.label

    def tracking(self) -> bool:
        return len(self.commands) > 200 and any(v != [0.0, 0.0] for _, v in self.commands[-50:])


@pytest.fixture
def robot(tmp_path, ros_domain):
    """Reference and robot running; yields (probe, env, start a controller)."""
    env = ros_env(ros_domain)
    with test_node("lab_probe", ros_domain) as node, \
         running(node_cmd("exo_reference.node", "--params-file", cfg("reference.yaml"),
                          "-p", "use_sim_time:=false", "-p", "duration:=60.0"),
                 env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_plant_sim.node", "--params-file", cfg("robot_ros2_control.yaml"),
                          "-p", "duration:=120.0"), env, tmp_path / "robot.log") as bot:
        probe = Probe(node)
        probe.spin_until(lambda: len(probe.states) > 100, 60, "the robot's joint states")
        yield probe, env, bot, ref
        stop(bot)
        stop(ref)


@pytest.mark.parametrize("law", ["csmc", "afoftsmc"])
def test_controller_starts_at_once_and_tracks_the_robot_for_10_s(robot, tmp_path, law):
    probe, env, bot, _ = robot
    with running(controller_cmd(law), env, tmp_path / "ctl.log") as ctl:
        got_ref = wait_for_line(ctl, r"\[(\d+\.\d+)\] \[exo_controller\]: reference received")
        first = wait_for_line(ctl, r"\[(\d+\.\d+)\] \[exo_controller\]: first command")
        started = float(first.group(1)) - float(got_ref.group(1))
        probe.spin_until(lambda: probe.commands, 30, "the first command at the robot")
        print(f"{law}: first command {started:.3f} s after the reference arrived")
        # Only discovery stands between the two (0.4-2 s here; unicast LOCALHOST discovery is
        # the slow part): a controller that waited for a consumer of its own topics would wait
        # forever, nobody here subscribes to them but the probe.
        assert started < 10.0
        start_ns = int(wait_for_line(ctl, r"trajectory starts at the state stamped (\d+) ns").group(1))
        probe.spin_for(10.0)
        assert ctl.poll() is None, read_log(ctl)
        assert probe.names == ROBOT_JOINTS        # the robot's order, extra joints included
        e = probe.tracking_errors(start_ns, start_ns + 2_000_000_000)   # after the pull-in from hanging
        assert len(e) > 1000, f"only {len(e)} states of the robot received"
        rmse = np.sqrt(np.mean(e ** 2, axis=0))
        print(f"{law}: {len(e)} states, RMSE {rmse.round(4).tolist()} rad, "
              f"max {np.abs(e).max(axis=0).round(4).tolist()} rad")
        # loose bound on the peak: on the shared 2-core machine a starved loop can hold a command
        # for 100-200 ms; a controller that does not track is at RMSE 0.5-1 rad (AFOFTSMC
        # without delay compensation, measured)
        assert np.all(rmse < 0.05) and np.all(np.abs(e).max(axis=0) < 0.35)
        assert np.all(np.abs(probe.effort(5000)) <= [120.0, 80.0])
        stop(ctl)
    assert "stamp 0 ns" in read_log(ctl)      # the JTC convention: start on receipt


def _held_after(probe: Probe) -> np.ndarray:
    """The torque the robot applies 0.5 s after an action, and that it stays there. The probe's
    view of the 1 kHz states can lag behind on the loaded 2-core machine: up to 5 s more are
    given for the last 200 states it has to show one torque."""
    probe.spin_for(0.5)

    def constant() -> bool:
        recent = probe.effort(200)
        return bool(np.all(recent == recent[-1]))

    try:
        probe.spin_until(constant, 5.0, "one torque over the last 200 states")
    except AssertionError:
        pass
    held = probe.effort(200)
    assert np.all(held == held[-1]), "the robot's torque still changes"
    return held[-1]


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "exception", "deactivate", "disable"])
def test_the_robot_holds_the_safe_torque_after_every_stop(robot, tmp_path, how):
    probe, env, bot, _ = robot
    with running(controller_cmd("csmc", inject=how == "exception"), env, tmp_path / "ctl.log") as ctl:
        probe.spin_until(probe.tracking, 60, "tracking torques")
        probe.spin_for(0.3)
        before = probe.effort(300)
        assert np.any(before != 0.0)
        if how in ("SIGINT", "SIGTERM"):
            assert stop(ctl, getattr(signal, how)) == 0, read_log(ctl)
        elif how == "exception":
            wait_for_line(ctl, "FAULT in the control step")
        elif how == "deactivate":
            assert probe.transition(Transition.TRANSITION_DEACTIVATE)
            assert probe.lifecycle_state() == "inactive"
        else:
            assert probe.call(SetBool, "/exo_controller/enable", SetBool.Request(data=False)).success
        np.testing.assert_array_equal(_held_after(probe), [0.0, 0.0])
        if how not in ("SIGINT", "SIGTERM"):
            assert ctl.poll() is None, "the controller must stay up, commanding the safe torque"
            stop(ctl)
    log = read_log(ctl)
    assert "zero torque sent" in log
    if how == "exception":
        assert "ZeroDivisionError: injected fault in the law" in log


def test_lifecycle_transitions_without_autostart(robot, tmp_path):
    probe, env, bot, _ = robot
    with running(controller_cmd("csmc", "autostart:=false"), env, tmp_path / "ctl.log") as ctl:
        assert probe.lifecycle_state() == "unconfigured"
        probe.spin_for(1.0)
        assert probe.commands == [] and np.all(probe.effort(100) == 0.0)
        assert probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.lifecycle_state() == "inactive"
        probe.spin_until(lambda: len(probe.commands) > 100, 30, "the inactive controller's answers")
        assert all(v == [0.0, 0.0] for _, v in probe.commands)   # inactive: the safe torque
        assert probe.transition(Transition.TRANSITION_ACTIVATE)
        probe.spin_until(probe.tracking, 30, "tracking after activate")
        assert probe.transition(Transition.TRANSITION_DEACTIVATE)
        np.testing.assert_array_equal(_held_after(probe), [0.0, 0.0])
        assert probe.transition(Transition.TRANSITION_CLEANUP)
        assert probe.lifecycle_state() == "unconfigured"
        n = len(probe.commands)
        probe.spin_for(0.5)
        assert len(probe.commands) == n, "an unconfigured controller must not command"
        assert np.all(probe.effort(100) == 0.0)
        stop(ctl)


def test_robot_restart_is_a_time_jump_and_tracking_resumes_on_enable(robot, tmp_path):
    probe, env, bot, _ = robot
    with running(controller_cmd("csmc"), env, tmp_path / "ctl.log") as ctl:
        probe.spin_until(probe.tracking, 60, "tracking torques")
        bot.send_signal(signal.SIGKILL)
        bot.wait()
        time.sleep(1.0)
        wait_for_line(ctl, r"no joint state for 0\.05 s: safe torque")
        with running(node_cmd("exo_plant_sim.node", "--params-file", cfg("robot_ros2_control.yaml"),
                              "-p", "duration:=60.0"), env, tmp_path / "robot2.log") as bot2:
            n = len(probe.states)
            probe.spin_until(lambda: len(probe.states) > n + 500, 60, "the restarted robot")
            wait_for_line(ctl, "joint states are back; call ~/enable true to resume")
            probe.spin_for(0.3)
            assert np.all(probe.effort(200) == 0.0)     # manual recovery: safe until enabled
            assert probe.call(SetBool, "/exo_controller/enable", SetBool.Request(data=True)).success
            probe.spin_until(probe.tracking, 30, "tracking after ~/enable true")
            resumed_ns = probe.states[-1][1]
            start_ns = int(wait_for_line(ctl, r"trajectory starts at the state stamped (\d+) ns").group(1))
            probe.spin_for(4.0)
            e = probe.tracking_errors(start_ns, resumed_ns + 2_000_000_000)
            assert len(e) > 500 and np.all(np.sqrt(np.mean(e ** 2, axis=0)) < 0.05)
            stop(ctl)
            stop(bot2)
    log = read_log(ctl)
    assert re.search(r"controller memory reset \((joint states back|re-enabled)\)", log)
