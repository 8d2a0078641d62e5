"""Faults injected into the running loop (issue: safety). The real controller, reference,
recorder and plant run as processes over DDS; where a step-exact answer is needed the test
process itself plays the plant in lockstep (publish state k, wait for the command stamped k)."""
from __future__ import annotations

import os
import re
import signal
import sys
import time

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir
from exo_reference.gait import GaitReference
from helpers import (call_spinning, read_bag, read_log, ros_env, running, stop, test_node,
                     wait_for_line)

JOINTS = ["hip_flexion_r", "knee_flexion_r"]
LIMIT = np.array([100.0, 60.0])
T_NS = 1_000_000


def node_cmd(module, *args):
    return [sys.executable, "-m", module, "--ros-args", *args]


def cfg(name):
    return str(config_dir() / name)


class LockstepDriver:
    """The test plays the plant: publish a state, wait for the command with its stamp."""

    def __init__(self, node):
        self.node = node
        self.pub = node.create_publisher(JointState, ros_io.STATE_TOPIC, ros_io.LOOP_QOS)
        self.estop = node.create_publisher(Bool, ros_io.ESTOP_TOPIC, ros_io.LATCHED_QOS)
        self.traj = node.create_publisher(JointTrajectory, ros_io.REFERENCE_TOPIC, ros_io.LATCHED_QOS)
        self.commands: list[tuple[int, list[str], list[float]]] = []
        self.sub = node.create_subscription(JointState, ros_io.COMMAND_TOPIC, self._on_command,
                                            ros_io.LOOP_QOS)
        self.ex = SingleThreadedExecutor(context=node.context)
        self.ex.add_node(node)
        self.gait = GaitReference()

    def _on_command(self, msg):
        self.commands.append((ros_io.stamp_to_ns(msg.header.stamp), list(msg.name), list(msg.effort)))

    def spin_until(self, cond, timeout=60.0, what="condition"):
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
            self.ex.spin_once(timeout_sec=0.02)

    def spin_until_logged(self, proc, pattern, timeout=60.0):
        """Spins (so that DDS traffic flows) until ``proc``'s log has a line matching
        ``pattern``: the controller's own word that it has acted on an input."""
        regex = re.compile(pattern, re.MULTILINE)
        self.spin_until(lambda: regex.search(read_log(proc)) is not None, timeout,
                        f"a log line matching {pattern!r}")

    def wait_ready(self, ctl, latched_readers: int = 2):
        """The controller has the reference and listens; the recorder subscribes to the
        latched inputs."""
        self.spin_until(lambda: self.pub.get_subscription_count() >= 1
                        and self.sub.get_publisher_count() >= 1
                        and self.estop.get_subscription_count() >= latched_readers
                        and self.traj.get_subscription_count() >= latched_readers,
                        what="the controller to listen and the recorder to subscribe")
        self.spin_until_logged(ctl, r"reference received")

    def call(self, srv_type, name: str, request):
        return call_spinning(self.node, self.spin_until, srv_type, name, request)

    def state(self, k, names=JOINTS, position=None, velocity=None):
        q, dq, _ = self.gait.evaluate(np.array([k * 1e-3]))
        pos = list(q[0] + 0.01) if position is None else position
        vel = list(dq[0]) if velocity is None else velocity
        if names != JOINTS and position is None:
            order = [JOINTS.index(n) if n in JOINTS else 0 for n in names]
            pos, vel = [pos[i] for i in order], [vel[i] for i in order]
        msg = JointState(name=list(names), position=[float(v) for v in pos],
                         velocity=[float(v) for v in vel], effort=[])
        msg.header.stamp = ros_io.ns_to_stamp(k * T_NS)
        return msg

    def send(self, msg):
        n = len(self.commands)
        self.pub.publish(msg)
        stamp = ros_io.stamp_to_ns(msg.header.stamp)
        for _ in range(10):  # re-send like the plant does: a duplicate gets the same answer
            try:
                self.spin_until(lambda: any(c[0] == stamp for c in self.commands[n:]), 3.0,
                                f"the command for stamp {stamp}")
                break
            except AssertionError:
                self.pub.publish(msg)
        else:
            raise AssertionError(f"no command for stamp {stamp}")
        return np.array([c for c in self.commands[n:] if c[0] == stamp][-1][2])


@pytest.fixture
def controller_session(tmp_path, ros_domain):
    env = ros_env(ros_domain)
    with test_node("fault_driver", ros_domain) as node, \
         running(node_cmd("exo_reference.node", "--params-file", cfg("reference.yaml")), env, tmp_path / "ref.log") as ref, \
         running([sys.executable, "-m", "exo_afoftsmc.bags.record", "--output", str(tmp_path / "bag"),
                  "--ros-args", "-p", "use_sim_time:=false"], env, tmp_path / "rec.log") as rec, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", cfg("afoftsmc.yaml"),
                          "-p", "torque_limit:=[100.0, 60.0]", "-p", "time_jump_threshold:=0.01",
                          "-p", "recorders:=1"), env, tmp_path / "ctl.log") as ctl:
        wait_for_line(rec, "recording to")
        driver = LockstepDriver(node)
        driver.wait_ready(ctl)
        yield driver, ctl, rec, tmp_path
        stop(ctl)
        stop(ref)
        stop(rec)


def test_bad_input_never_reaches_the_motors(controller_session):
    d, ctl, rec, tmp = controller_session
    normal = [d.send(d.state(k)) for k in range(10)]
    assert all(np.all(np.isfinite(u)) for u in normal)
    # each bad state is answered with the safe torque (zero), counted, logged once per cause
    assert d.send(d.state(10, position=[float("nan"), 0.1])).tolist() == [0.0, 0.0]
    assert d.send(d.state(11, velocity=[0.1])).tolist() == [0.0, 0.0]
    assert d.send(d.state(12, names=["hip_flexion_r"], position=[0.1], velocity=[0.0])).tolist() == [0.0, 0.0]
    assert d.send(d.state(13, position=[float("inf"), 0.1])).tolist() == [0.0, 0.0]
    # reordered and extra joints are matched by name
    reordered = d.send(d.state(14, names=["knee_flexion_r", "hip_flexion_r"]))
    extra = d.send(d.state(15, names=["ankle_angle_r", "hip_flexion_r", "knee_flexion_r"],
                           position=None))
    assert np.all(np.isfinite(reordered)) and np.all(np.isfinite(extra)) and np.any(extra != 0)
    # a duplicate stamp is answered with the same command again; an older one is refused and
    # gets no answer: once the controller has logged the rejection, the answer to the next
    # state (same reliable, ordered topic) proves that none for the older one was sent
    again = d.send(d.state(15, position=[5.0, 5.0]))
    np.testing.assert_array_equal(again, extra)
    answers_to_14 = sum(c[0] == 14 * T_NS for c in d.commands)
    d.pub.publish(d.state(14))
    d.spin_until_logged(ctl, r"rejected \(out-of-order stamp\)")
    # a malformed trajectory is refused (logged) and the loop goes on with the old one
    bad = JointTrajectory(joint_names=JOINTS)
    bad.points = [JointTrajectoryPoint(positions=[0.0, 0.0], velocities=[0.0, 0.0], accelerations=[0.0, 0.0]),
                  JointTrajectoryPoint(positions=[0.0, 0.0], velocities=[0.0, 0.0], accelerations=[0.0, 0.0])]
    d.traj.publish(bad)
    d.spin_until_logged(ctl, r"rejected \(bad trajectory\)")
    assert np.any(d.send(d.state(16)) != 0)
    assert sum(c[0] == 14 * T_NS for c in d.commands) == answers_to_14
    assert [c for c in d.commands if c[0] == 14 * T_NS][-1][2] == reordered.tolist()
    # a huge offset makes the law ask for far more than the limit: saturated, finite
    big = d.send(d.state(17, position=[1.5, 1.9], velocity=[0.0, 0.0]))
    assert np.all(np.abs(big) <= LIMIT) and np.any(np.abs(big) == LIMIT)
    # a time reset (a stamp far enough back) clears the memory and is answered normally
    for k in range(18, 40):
        d.send(d.state(k))
    reset = d.send(d.state(0))
    assert np.all(np.isfinite(reset))
    d.send(d.state(1))
    log = read_log(ctl)
    for cause in ("bad joint state", "out-of-order stamp", "bad trajectory"):
        assert log.count(f"rejected ({cause})") == 1, cause
    assert "controller memory reset (time jumped back" in log
    for stamp, names, u in d.commands:
        assert names == JOINTS
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= LIMIT)


def test_estop_and_enable_force_the_safe_torque_within_two_steps(controller_session):
    d, ctl, rec, tmp = controller_session
    for k in range(20):
        d.send(d.state(k))
    d.estop.publish(Bool(data=True))
    d.spin_until_logged(ctl, r"E-STOP")  # the controller has seen the e-stop (detection) ...
    after = [d.send(d.state(k)) for k in range(20, 40)]
    assert all(u.tolist() == [0.0, 0.0] for u in after)   # ... and the next step is safe
    d.estop.publish(Bool(data=False))
    d.spin_until_logged(ctl, r"e-stop cleared")
    resumed = [d.send(d.state(k)) for k in range(40, 50)]
    assert all(np.any(u != 0) for u in resumed)
    response = d.call(SetBool, "/exo_controller/enable", SetBool.Request(data=False))
    assert response.success
    assert all(d.send(d.state(k)).tolist() == [0.0, 0.0] for k in range(50, 60))
    d.call(SetBool, "/exo_controller/enable", SetBool.Request(data=True))
    assert all(np.any(d.send(d.state(k)) != 0) for k in range(60, 70))
    log = read_log(ctl)
    assert "E-STOP" in log and "controller memory reset (re-enabled)" in log
    stop(ctl)
    stop(rec)
    # the bag holds every command up to and after the fault, and the e-stop itself
    bag = read_bag(tmp / "bag")
    recorded = [(ros_io.stamp_to_ns(m.header.stamp), list(m.effort)) for _, m in bag["/exo_controller/effort_command"]]
    n = len(d.commands)
    assert recorded[:n] == [(c[0], c[2]) for c in d.commands]
    # then the final zero torque of the stop, answering the last state again
    assert recorded[n:] == [(d.commands[-1][0], [0.0, 0.0])] * 3
    assert [m.data for _, m in bag["/exo/estop"]] == [True, False]
    assert all(np.all(np.isfinite(u)) and np.all(np.abs(u) <= LIMIT) for _, u in recorded)


def test_lockstep_plant_stops_with_a_clear_error_when_the_controller_dies(tmp_path, ros_domain):
    env = ros_env(ros_domain)
    with running(node_cmd("exo_reference.node", "--params-file", cfg("reference.yaml"),
                          "-p", "duration:=30.1"), env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", cfg("csmc.yaml")),
                 env, tmp_path / "ctl.log") as ctl, \
         running(node_cmd("exo_plant_sim.node", "--params-file", cfg("plant_sim.yaml"),
                          "-p", "duration:=30.0", "-p", "lockstep_timeout:=2.0",
                          "-p", "resend_period:=0.5"), env, tmp_path / "plant.log") as plant:
        wait_for_line(plant, r"progress: 1\.000 s", timeout=120)
        ctl.kill()
        assert plant.wait(timeout=60) == 1
        stop(ref)
    log = read_log(tmp_path / "plant.log")
    assert re.search(r"no effort command for step \d+ within lockstep_timeout = 2.0 s", log)
    assert "re-sending state" in log


def test_realtime_plant_applies_the_safe_torque_when_commands_stop(tmp_path, ros_domain):
    env = ros_env(ros_domain)
    timeout_steps = 50
    with running([sys.executable, "-m", "exo_afoftsmc.bags.record", "--output", str(tmp_path / "bag"),
                  "--ros-args", "-p", "use_sim_time:=false"], env, tmp_path / "rec.log") as rec, \
         running(node_cmd("exo_reference.node", "--params-file", cfg("reference.yaml"),
                          "-p", "use_sim_time:=false", "-p", "duration:=4.2"), env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", cfg("csmc.yaml"),
                          "-p", "use_sim_time:=false", "-p", "recorders:=1",
                          "-p", "torque_limit:=[100.0, 60.0]"), env, tmp_path / "ctl.log") as ctl:
        wait_for_line(rec, "recording to")
        with running(node_cmd("exo_plant_sim.node", "--params-file", cfg("plant_sim.yaml"),
                              "-p", "time_mode:=realtime", "-p", "duration:=4.0",
                              "-p", "min_subscribers:=2", "-p", "clock_subscribers:=1",
                              "-p", f"command_timeout:={timeout_steps / 1000}"),
                     env, tmp_path / "plant.log") as plant:
            wait_for_line(plant, r"progress: 1\.000 s", timeout=120)
            ctl.kill()
            assert plant.wait(timeout=120) == 0, read_log(plant)
        stop(ref)
        stop(rec)
    bag = read_bag(tmp_path / "bag")
    efforts = np.array([m.effort for _, m in bag["/joint_states"]])
    assert np.all(np.isfinite(efforts)) and np.all(np.abs(efforts) <= LIMIT)
    # The plant's own record (state k carries the torque applied over step k-1): the last
    # command is held for the timeout, then the safe torque (zero) until the end. Judged from
    # the states alone: a SIGKILL can cut the controller's last commands from the bag.
    zero = np.all(efforts == 0.0, axis=1)
    first_zero = len(zero) - int(np.argmin(zero[::-1]))      # start of the final run of zeros
    assert first_zero < len(zero) - 100, "no safe torque at the end of the run"
    held = efforts[first_zero - 1]
    start = first_zero - 1
    while start > 0 and np.array_equal(efforts[start - 1], held):
        start -= 1
    held_steps = first_zero - start
    print(f"last command held {held_steps} steps, then the safe torque "
          f"(command_timeout {timeout_steps} steps)")
    assert np.any(held != 0.0)
    # the timeout counts from the held command's stamp, which lags the plant's step when the
    # controller was late before it died: the hold can be shorter, never (much) longer
    assert 1 <= held_steps <= timeout_steps + 5   # + a late tick or two


def test_controller_commands_the_safe_torque_when_states_stop(tmp_path, ros_domain):
    env = ros_env(ros_domain)
    with test_node("probe", ros_domain) as node, \
         running(node_cmd("exo_reference.node", "--params-file", cfg("reference.yaml"),
                          "-p", "use_sim_time:=false", "-p", "duration:=30.1"), env, tmp_path / "ref.log") as ref, \
         running(node_cmd("exo_afoftsmc.controller.node", "--params-file", cfg("csmc.yaml"),
                          "-p", "use_sim_time:=false", "-p", "state_timeout:=0.05"),
                 env, tmp_path / "ctl.log") as ctl, \
         running(node_cmd("exo_plant_sim.node", "--params-file", cfg("plant_sim.yaml"),
                          "-p", "time_mode:=realtime", "-p", "duration:=30.0"), env, tmp_path / "plant.log") as plant:
        got: list[tuple[float, list[float]]] = []
        node.create_subscription(Float64MultiArray, ros_io.GROUP_COMMAND_TOPIC,
                                 lambda m: got.append((time.monotonic(), list(m.data))), ros_io.LOOP_QOS)
        ex = SingleThreadedExecutor(context=node.context)
        ex.add_node(node)

        def spin_until(cond, timeout):
            end = time.monotonic() + timeout
            while not cond() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
            return cond()

        wait_for_line(plant, r"progress: 1\.000 s", timeout=120)
        assert spin_until(lambda: any(v != [0.0, 0.0] for _, v in got), 30)
        os.kill(plant.pid, signal.SIGSTOP)
        stopped = time.monotonic()
        n = len(got)
        assert spin_until(lambda: any(v == [0.0, 0.0] for _, v in got[n:]), 10), \
            "no safe torque after the plant stopped"
        first_safe = n + next(i for i, (_, v) in enumerate(got[n:]) if v == [0.0, 0.0])
        # the watchdog commands every period while states are missing: judge 50 of them
        assert spin_until(lambda: len(got) >= first_safe + 50, 10), \
            f"the watchdog sent {len(got) - first_safe} commands in 10 s"
        assert all(v == [0.0, 0.0] for _, v in got[first_safe:])
        detected = got[first_safe][0] - stopped
        print(f"safe torque {detected * 1e3:.0f} ms after the plant stopped (state_timeout 50 ms)")
        os.kill(plant.pid, signal.SIGCONT)
        n = len(got)
        assert spin_until(lambda: any(v != [0.0, 0.0] for _, v in got[n:]), 10), "no recovery"
        ex.remove_node(node)
        ex.shutdown()
        stop(plant)
        stop(ctl)
        stop(ref)
    log = read_log(tmp_path / "ctl.log")
    assert "no joint state for 0.05 s: safe torque" in log and "joint states are back" in log


def test_a_diverging_simulation_stops_with_a_clear_error(tmp_path, ros_domain):
    """Gains that make the law run away (δ = 1e9, ε = 1e-6) with no torque limit: the plant
    must stop the run with an error naming the step, never publish a non-finite state."""
    import subprocess
    proc = subprocess.run(
        [sys.executable, "-m", "exo_afoftsmc.studies.experiment", "--controller", "afoftsmc", "--duration", "0.5",
         "--output", str(tmp_path), "--domain-id", str(ros_domain), "--no-report",
         "-p", "controller:afoftsmc.delta=1e9", "-p", "controller:afoftsmc.epsilon=1.0e-6"],
        env=ros_env(ros_domain), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert re.search(r"simulation diverged at step \d+", proc.stderr), proc.stderr
    bag = read_bag(tmp_path / "afoftsmc_nominal")
    assert all(np.all(np.isfinite(m.position)) and np.all(np.isfinite(m.velocity))
               for _, m in bag["/joint_states"])


def test_plant_never_applies_a_bad_command(tmp_path, ros_domain):
    """The test plays the controller: for each state it first sends garbage stamped like the
    state (NaN, inf, wrong length, wrong joints), then nothing else. The plant must apply its
    safe torque (zero) for that step, count the cause, and every applied torque stay finite."""
    env = ros_env(ros_domain)
    garbage = [
        (JOINTS, [float("nan"), 1.0]), (JOINTS, [float("inf"), 0.0]), (JOINTS, [1.0]),
        (["hip_flexion_r", "ankle_angle_r"], [1.0, 1.0]), (JOINTS, [5.0, -3.0]),
    ]
    with test_node("fake_controller", ros_domain) as node, \
         running(node_cmd("exo_plant_sim.node", "--params-file", cfg("plant_sim.yaml"),
                          "-p", "start_on_reference:=false", "-p", "duration:=0.005",
                          "-p", "initial_position:=[0.3, 0.4]"), env, tmp_path / "plant.log") as plant:
        states: list[JointState] = []
        cmd = node.create_publisher(JointState, ros_io.COMMAND_TOPIC, ros_io.LOOP_QOS)
        node.create_subscription(JointState, ros_io.STATE_TOPIC, states.append, ros_io.LOOP_QOS)
        ex = SingleThreadedExecutor(context=node.context)
        ex.add_node(node)
        deadline = time.monotonic() + 120
        answered = 0
        while plant.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            if len(states) > answered and cmd.get_subscription_count() >= 1:
                names, effort = garbage[answered]
                msg = JointState(name=names, effort=effort)
                msg.header.stamp = states[answered].header.stamp
                cmd.publish(msg)
                answered += 1
        ex.remove_node(node)
        ex.shutdown()
        assert plant.wait(timeout=60) == 0, read_log(plant)
    assert answered == 5
    efforts = np.array([list(m.effort) for m in states])
    np.testing.assert_array_equal(efforts[1:5], np.zeros((4, 2)))   # the four bad ones: safe torque
    assert np.all(np.isfinite(efforts))
    log = read_log(tmp_path / "plant.log")
    assert log.count("rejected bad command") == 1 and "'bad command': 4" in log


def test_realtime_plant_takes_a_command_stamped_like_the_held_one(tmp_path, ros_domain):
    """A re-sent or final safe command answering the same state as the held one replaces it;
    only a strictly older stamp is refused."""
    env = ros_env(ros_domain)
    with test_node("resender", ros_domain) as node, \
         running(node_cmd("exo_plant_sim.node", "--params-file", cfg("plant_sim.yaml"),
                          "-p", "time_mode:=realtime", "-p", "duration:=20.0",
                          "-p", "start_on_reference:=false", "-p", "initial_position:=[0.3, 0.4]",
                          "-p", "command_timeout:=30.0"), env, tmp_path / "plant.log") as plant:
        states: list[JointState] = []
        node.create_subscription(JointState, ros_io.STATE_TOPIC, states.append, ros_io.LOOP_QOS)
        cmd = node.create_publisher(JointState, ros_io.COMMAND_TOPIC, ros_io.LOOP_QOS)
        ex = SingleThreadedExecutor(context=node.context)
        ex.add_node(node)

        def spin_until(cond, timeout=30.0):
            end = time.monotonic() + timeout
            while not cond() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
            return cond()

        def send(stamp, effort):
            msg = JointState(name=JOINTS, effort=effort)
            msg.header.stamp = stamp
            n = len(states)
            cmd.publish(msg)
            spin_until(lambda: len(states) > n + 50, 10.0)
            return [list(m.effort) for m in states[n + 50:]]

        assert spin_until(lambda: len(states) > 10 and cmd.get_subscription_count() >= 1, 60)
        stamp = states[-1].header.stamp
        assert all(e == [10.0, -5.0] for e in send(stamp, [10.0, -5.0]))
        assert all(e == [0.0, 0.0] for e in send(stamp, [0.0, 0.0]))        # same stamp: taken
        older = ros_io.ns_to_stamp(ros_io.stamp_to_ns(stamp) - T_NS)
        assert all(e == [0.0, 0.0] for e in send(older, [7.0, 7.0]))        # older: refused
        ex.remove_node(node)
        ex.shutdown()
        stop(plant)
    log = read_log(tmp_path / "plant.log")
    assert log.count("rejected stale stamp") == 1
