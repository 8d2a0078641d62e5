"""The plant as a ros2_control robot (``time_mode: ros2_control``, config/robot_ros2_control.yaml)
over real DDS: the test process plays the controller, publishing std_msgs/Float64MultiArray on
/effort_controller/commands and reading /joint_states, both with SystemDefaultsQoS as
joint_state_broadcaster and JointGroupEffortController use them.

The robot runs at 1 kHz on the wall clock of a shared 2-core machine: timing is asserted only
within loose bounds; what must hold exactly (the held torque, the counts, the state the leg
reaches after k periods) is asserted exactly."""
from __future__ import annotations

import ast
import math
import re
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_system_default
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir, node_parameters
from exo_plant_sim.config import PLANT_PARAMS, initial_state, make_plant
from helpers import read_log, ros_env, running, stop, test_node, wait_for_line

ROBOT_YAML = config_dir() / "robot_ros2_control.yaml"
ROBOT = node_parameters(ROBOT_YAML, "exo_plant_sim")["ros2_control.joints"]
OURS = ["hip_flexion_r", "knee_flexion_r"]
EXTRA = [i for i, name in enumerate(ROBOT) if name not in OURS]
OURS_AT = [ROBOT.index(j) for j in OURS]
NAN, INF = math.nan, math.inf
TIMEOUT_S = 60.0


def robot_cmd(*params: str) -> list[str]:
    """exo_plant_sim with the robot config and ``-p`` overrides."""
    args = [x for p in params for x in ("-p", p)]
    return [sys.executable, "-m", "exo_plant_sim.node", "--ros-args", "--params-file",
            str(ROBOT_YAML), *args]


def stats_of(log: str) -> dict:
    """The robot's exit "stats: {...}" line."""
    match = re.search(r"stats: (\{.*\})", log)
    assert match, log[-3000:]
    return ast.literal_eval(match.group(1))


@dataclass(frozen=True)
class State:
    received: float
    stamp_ns: int
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]

    @property
    def torque(self) -> list[float]:
        return [self.effort[i] for i in OURS_AT]

    @property
    def x(self) -> np.ndarray:
        return np.array([self.position[i] for i in OURS_AT] + [self.velocity[i] for i in OURS_AT])


class Controller:
    """The test's stand-in for a controller talking to the robot."""

    def __init__(self, node, proc) -> None:
        self.node, self.proc = node, proc
        self.states: list[State] = []
        self.sub = node.create_subscription(JointState, ros_io.STATE_TOPIC, self._on_state,
                                            qos_profile_system_default)
        self.pub = node.create_publisher(Float64MultiArray, ros_io.GROUP_COMMAND_TOPIC,
                                         qos_profile_system_default)
        self.sent = 0
        self.ex = SingleThreadedExecutor(context=node.context)
        self.ex.add_node(node)

    def _on_state(self, msg: JointState) -> None:
        self.states.append(State(time.time(), ros_io.stamp_to_ns(msg.header.stamp),
                                 tuple(msg.name), tuple(msg.position), tuple(msg.velocity),
                                 tuple(msg.effort)))

    def spin_until(self, cond, timeout: float = TIMEOUT_S, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if self.proc.poll() is not None:
                raise AssertionError(f"robot exited ({self.proc.returncode}) while waiting for "
                                     f"{what}:\n{read_log(self.proc)[-3000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}\n{read_log(self.proc)[-3000:]}")
            self.ex.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)

    def wait_ready(self) -> None:
        """States arrive and the robot's command subscription is matched both ways."""
        self.spin_until(lambda: len(self.states) >= 10 and self.pub.get_subscription_count() >= 1,
                        what="the robot's states and its command subscription")
        self.spin_for(0.3)

    def send(self, values) -> float:
        """Publish one command; the wall time it was sent."""
        self.pub.publish(Float64MultiArray(data=[float(v) for v in values]))
        self.sent += 1
        return time.time()

    def send_until_applied(self, values, torque) -> int:
        """Send ``values`` (re-sent only if the robot shows nothing within 1 s: a best-effort
        reader may lose a sample); the index of the first state with ``torque`` applied."""
        for _ in range(5):
            n = len(self.states)
            self.send(values)
            try:
                self.spin_until(lambda: any(s.torque == torque for s in self.states[n:]), 1.0,
                                f"torque {torque}")
            except AssertionError:
                if self.proc.poll() is not None:
                    raise
                continue
            return n + next(i for i, s in enumerate(self.states[n:]) if s.torque == torque)
        raise AssertionError(f"the robot never applied {torque}")

    def finish(self) -> dict:
        """Wait for the robot's own end (exit 0) and return its stats."""
        self.spin_until(lambda: self.proc.poll() is not None, TIMEOUT_S, "the robot to finish")
        self.ex.remove_node(self.node)
        self.ex.shutdown()
        assert self.proc.wait() == 0, read_log(self.proc)[-3000:]
        return stats_of(read_log(self.proc))


def endpoint_nodes(infos) -> set[str]:
    return {info.node_name for info in infos}


@pytest.mark.timeout(120)
def test_robot_states_carry_every_joint_stamped_with_the_wall_clock_and_no_clock(tmp_path, ros_domain):
    """The shipped config as is: the robot starts with nobody listening, publishes all its
    joints in URDF order, stamps in epoch seconds, strictly increasing, and no /clock."""
    with test_node("robot_probe", ros_domain) as node, \
         running(robot_cmd("duration:=30.0"), ros_env(ros_domain), tmp_path / "robot.log") as robot:
        wait_for_line(robot, r"starting at x0")
        ctl = Controller(node, robot)
        like_controller: list[JointState] = []
        node.create_subscription(JointState, ros_io.STATE_TOPIC, like_controller.append,
                                 ros_io.LOOP_QOS)
        own_pub = node.create_publisher(JointState, "/qos_probe", qos_profile_system_default)
        own_sub = node.create_subscription(JointState, "/qos_probe", lambda _: None,
                                           qos_profile_system_default)
        ctl.spin_until(lambda: len(ctl.states) >= 300 and len(like_controller) >= 10,
                       what="300 joint states")
        states = list(ctl.states)
        assert all(s.names == tuple(ROBOT) for s in states)
        stamps = np.array([s.stamp_ns for s in states])
        assert np.all(np.diff(stamps) > 0)
        offsets = stamps * 1e-9 - np.array([s.received for s in states])
        assert np.all(np.abs(offsets) < 5.0), f"stamps vs time.time(): {offsets.min()}..{offsets.max()} s"
        for s in states:
            assert all(s.position[i] == s.velocity[i] == s.effort[i] == 0.0 for i in EXTRA)
            assert all(math.isfinite(v) for v in s.position + s.velocity + s.effort)
        graph = {
            "clock": endpoint_nodes(node.get_publishers_info_by_topic(ros_io.CLOCK_TOPIC)),
            "states": node.get_publishers_info_by_topic(ros_io.STATE_TOPIC),
            "commands": node.get_subscriptions_info_by_topic(ros_io.GROUP_COMMAND_TOPIC),
            "joint state commands": endpoint_nodes(
                node.get_subscriptions_info_by_topic(ros_io.COMMAND_TOPIC)),
        }
        robot_pub = [i for i in graph["states"] if i.node_name == "exo_plant_sim"]
        robot_sub = [i for i in graph["commands"] if i.node_name == "exo_plant_sim"]
        assert robot_pub and robot_sub
        assert "exo_plant_sim" not in graph["clock"]
        assert "exo_plant_sim" not in graph["joint state commands"]
        # SystemDefaultsQoS resolved by the middleware exactly as for the test's own endpoints
        ctl.spin_until(lambda: node.get_publishers_info_by_topic("/qos_probe")
                       and node.get_subscriptions_info_by_topic("/qos_probe"), 10.0, "own endpoints")
        own_writer = node.get_publishers_info_by_topic("/qos_probe")[0].qos_profile
        own_reader = node.get_subscriptions_info_by_topic("/qos_probe")[0].qos_profile
        for field in ("reliability", "durability"):
            assert getattr(robot_pub[0].qos_profile, field) == getattr(own_writer, field)
            assert getattr(robot_sub[0].qos_profile, field) == getattr(own_reader, field)
        print(f"robot QoS: /joint_states writer {robot_pub[0].qos_profile.reliability.name}/"
              f"{robot_pub[0].qos_profile.durability.name}, commands reader "
              f"{robot_sub[0].qos_profile.reliability.name}/{robot_sub[0].qos_profile.durability.name}")
        node.destroy_publisher(own_pub)
        node.destroy_subscription(own_sub)
        ctl.ex.remove_node(node)
        ctl.ex.shutdown()
        assert stop(robot) == 0
    assert "stats: {'time_mode': 'ros2_control'" in read_log(robot)


@pytest.mark.timeout(120)
def test_a_command_sent_once_is_held(tmp_path, ros_domain):
    """The JointGroupEffortController applies the last command on every update, forever; its
    values follow ros2_control.command_joints (here knee first)."""
    with test_node("robot_held", ros_domain) as node, \
         running(robot_cmd("duration:=8.0", "min_subscribers:=1",
                           "ros2_control.command_joints:=[knee_flexion_r, hip_flexion_r]"),
                 ros_env(ros_domain), tmp_path / "robot.log") as robot:
        ctl = Controller(node, robot)
        ctl.wait_ready()
        before = list(ctl.states)
        assert all(s.torque == [0.0, 0.0] for s in before)        # no command: zero torque
        first = ctl.send_until_applied([-5.0, 10.0], [10.0, -5.0])
        ctl.spin_for(1.0)
        held = ctl.states[first:]
        assert all(s.torque == [10.0, -5.0] for s in held)
        assert (held[-1].stamp_ns - held[0].stamp_ns) * 1e-9 >= 0.5
        stats = ctl.finish()
    assert stats["held_command"] == [10.0, -5.0] and stats["held_command_source"] == "command"
    assert stats["commands_received"] == ctl.sent and stats["rejected"] == {}
    assert stats["command_timeouts"] == 0
    assert stats["command_age_us_max"] > 1e6                   # held well over a second


@pytest.mark.timeout(120)
def test_all_nan_is_ignored_and_wrong_sizes_and_non_finite_values_are_refused(tmp_path, ros_domain):
    with test_node("robot_bad", ros_domain) as node, \
         running(robot_cmd("duration:=10.0", "min_subscribers:=1"),
                 ros_env(ros_domain), tmp_path / "robot.log") as robot:
        ctl = Controller(node, robot)
        ctl.wait_ready()
        first = ctl.send_until_applied([10.0, -5.0], [10.0, -5.0])
        good = ctl.sent
        bad = [[NAN, NAN], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [NAN, 1.0], [INF, 0.0]]
        for values in bad:
            ctl.send(values)
            ctl.spin_for(0.1)
        ctl.spin_for(0.3)
        assert all(s.torque == [10.0, -5.0] for s in ctl.states[first:])
        ctl.send_until_applied([20.0, 5.0], [20.0, 5.0])        # still takes good commands
        stats = ctl.finish()
    log = read_log(tmp_path / "robot.log")
    assert log.count("command size (3) does not match number of interfaces (2)") == 1  # throttled
    assert "[ERROR]" in log.split("command size (3)")[0].splitlines()[-1]
    assert log.count("ignored a command of 2 NaN value(s)") == 1
    assert log.count("refused non-finite command") == 1
    assert stats["rejected"] == {"all NaN": 1, "wrong size": 3, "non-finite": 2}
    assert stats["commands_received"] == ctl.sent > good + len(bad)
    assert stats["held_command"] == [20.0, 5.0]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("timeout", [0.05, None], ids=["watchdog_50ms", "default_off"])
def test_robot_side_command_timeout(tmp_path, ros_domain, timeout):
    """ros2_control.command_timeout 0.05: zero torque 50 ms after the last command, and the
    commands apply again when they are back. Off (the default): the torque stays."""
    params = ["duration:=8.0", "min_subscribers:=1"]
    if timeout:
        params.append(f"ros2_control.command_timeout:={timeout}")
    with test_node("robot_watchdog", ros_domain) as node, \
         running(robot_cmd(*params), ros_env(ros_domain), tmp_path / "robot.log") as robot:
        ctl = Controller(node, robot)
        ctl.wait_ready()
        n = len(ctl.states)
        sent = ctl.send([10.0, -5.0])
        ctl.spin_until(lambda: any(s.torque == [10.0, -5.0] for s in ctl.states[n:]), 5.0,
                       "the command applied")
        ctl.spin_for(1.0)
        after = ctl.states[n:]
        applied = next(i for i, s in enumerate(after) if s.torque == [10.0, -5.0])
        if timeout:
            zero = next(i for i, s in enumerate(after) if i > applied and s.torque == [0.0, 0.0])
            assert all(s.torque == [0.0, 0.0] for s in after[zero:])
            delay = after[zero].stamp_ns * 1e-9 - sent
            print(f"safe torque {delay * 1e3:.1f} ms after the command was sent (timeout 50 ms)")
            assert timeout < delay < timeout + 0.5
            ctl.send_until_applied([3.0, 4.0], [3.0, 4.0])
        else:
            assert all(s.torque == [10.0, -5.0] for s in after[applied:])
        stats = ctl.finish()
    log = read_log(tmp_path / "robot.log")
    if timeout:
        assert log.count("(ros2_control.command_timeout = 0.05 s): applying the safe torque") == 2
        assert "commands are back" in log
        assert stats["command_timeouts"] == 2                  # silent again until the end
        assert stats["held_command"] == [0.0, 0.0]
        assert stats["held_command_source"] == "safe torque (command timeout)"
    else:
        assert "applying the safe torque" not in log
        assert stats["command_timeouts"] == 0 and stats["held_command"] == [10.0, -5.0]


def offline_trajectory(overrides: dict, steps: int) -> np.ndarray:
    """States x(0..steps) of the same plant under zero torque."""
    values = {k: v for k, v in node_parameters(ROBOT_YAML, "exo_plant_sim").items()
              if k in {s.name for s in PLANT_PARAMS}}
    values.update(overrides)
    plant = make_plant(values, initial_state(values, None))
    xs = [plant.x.copy()]
    for _ in range(steps):
        xs.append(plant.step(np.zeros(2)).copy())
    return np.array(xs)


@pytest.mark.timeout(120)
def test_the_leg_moves_in_wall_time(tmp_path, ros_domain):
    """Without a command the leg swings under gravity: each state the robot publishes is
    exactly the plant's state after some whole number k of periods, and k·T follows the
    stamps (loosely: 1 kHz Python on a shared machine). A torque then moves it off that
    path in its own direction."""
    dt, duration = 0.001, 4.0
    leg = {"start_on_reference": False, "initial_position": [0.3, 0.4], "disturbance": "none"}
    with test_node("robot_wall", ros_domain) as node, \
         running(robot_cmd(f"duration:={duration}", "min_subscribers:=1",
                           "start_on_reference:=false", "initial_position:=[0.3, 0.4]",
                           "disturbance:=none"), ros_env(ros_domain), tmp_path / "robot.log") as robot:
        ctl = Controller(node, robot)
        ctl.spin_until(lambda: len(ctl.states) >= 10, what="states")
        wall_start = time.monotonic()
        ctl.spin_for(1.5)
        free = list(ctl.states)
        wall_span = time.monotonic() - wall_start
        pushed_from = ctl.send_until_applied([30.0, 0.0], [30.0, 0.0])
        ctl.spin_for(0.6)
        pushed = ctl.states[pushed_from:]
        stats = ctl.finish()
    steps = int(round(duration / dt))
    xs = offline_trajectory(leg, steps)
    index = {tuple(x): k for k, x in enumerate(xs)}
    ks = np.array([index.get(tuple(s.x), -1) for s in free])
    assert np.all(ks >= 0), f"{np.sum(ks < 0)} of {len(ks)} states are off the plant's path"
    assert np.all(np.diff(ks) > 0)
    stamps = np.array([s.stamp_ns for s in free]) * 1e-9
    sim = (ks - ks[0]) * dt
    real = stamps - stamps[0]
    print(f"{len(free)} states, k·T vs stamps: max gap {np.abs(sim - real).max() * 1e3:.1f} ms; "
          f"stamps span {real[-1]:.3f} s, received over {wall_span:.3f} s")
    assert np.all(np.abs(sim - real) <= 0.02 + 0.01 * real)
    assert abs(real[-1] - wall_span) <= 0.3 * wall_span
    # the torque: hip flexes beyond where the free leg would be at the same time
    k_of = lambda s: ks[0] + int(round((s.stamp_ns * 1e-9 - stamps[0]) / dt))  # noqa: E731
    late = [s for s in pushed if (s.stamp_ns - pushed[0].stamp_ns) * 1e-9 >= 0.3
            and k_of(s) <= steps]
    assert late and all(s.x[0] - xs[k_of(s)][0] > 0.05 for s in late)
    assert all(s.torque == [30.0, 0.0] for s in pushed)
    # every period integrated once: by the updates (one each) or counted as missed
    assert stats["step"] == steps
    assert steps <= stats["updates"] - 1 + stats["missed_periods"] <= steps + 200
    assert 0.1 * steps <= stats["updates"] <= steps + 1
    print({k: stats[k] for k in ("updates", "missed_periods", "command_age_us_p50",
                                 "command_age_us_p99", "stale_2ms_fraction")})


@pytest.mark.timeout(120)
def test_start_on_reference_takes_the_first_point(tmp_path, ros_domain):
    """x0 = the first point's positions and velocities (by joint name), whatever its
    time_from_start: here 0.25 s, where sampling the reference at t = 0 would fail."""
    traj = ros_io.make_trajectory(["knee_flexion_r", "hip_flexion_r"], np.array([0.25, 0.5]),
                                  np.array([[0.4, 0.2], [0.5, 0.3]]),
                                  np.array([[0.1, -0.3], [0.0, 0.0]]), np.zeros((2, 2)))
    with test_node("robot_reference", ros_domain) as node, \
         running(robot_cmd("duration:=0.5", "start_on_reference:=true"),
                 ros_env(ros_domain), tmp_path / "robot.log") as robot:
        pub = node.create_publisher(JointTrajectory, ros_io.REFERENCE_TOPIC, ros_io.LATCHED_QOS)
        pub.publish(traj)
        assert robot.wait(timeout=TIMEOUT_S) == 0, read_log(robot)
    assert "starting at x0 = [0.2, 0.4, -0.3, 0.1]" in read_log(robot)


@pytest.mark.parametrize("param, name", [
    ("ros2_control.joints:=[hip_flexion_r, ankle_angle_r]", "ros2_control.joints"),
    ("ros2_control.command_joints:=[hip_flexion_r, ankle_angle_r]", "ros2_control.command_joints"),
    ("ros2_control.command_joints:=[hip_flexion_r, knee_flexion_r, ankle_angle_r]",
     "ros2_control.command_joints"),
    ("use_sim_time:=true", "use_sim_time"),
])
def test_robot_refuses_bad_parameters(tmp_path, ros_domain, param, name):
    with running(robot_cmd(param), ros_env(ros_domain), tmp_path / "robot.log") as robot:
        assert robot.wait(timeout=TIMEOUT_S) == 2
    assert f"invalid parameter '{name}'" in read_log(robot)
