"""Property-based test: random JointState and JointTrajectory messages fed to the controller
node's message handling (in process) never raise, and every torque it sends is finite and
within its limits."""
from __future__ import annotations


import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir
from exo_reference.gait import GaitReference
from exo_reference.trajectory import sample_points
from helpers import domain_id_for, node_in_process

LIMIT = np.array([100.0, 60.0])
NAMES = ["hip_flexion_r", "knee_flexion_r", "ankle_angle_r", "", "hip"]
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(min_value=-3.0, max_value=3.0))


@pytest.fixture(scope="module")
def controller():
    from exo_afoftsmc.controller.node import ControllerNode

    args = ["--ros-args", "--params-file", str(config_dir() / "afoftsmc.yaml"),
            "-p", "torque_limit:=[100.0, 60.0]", "-p", "torque_rate_limit:=[50000.0, 50000.0]"]
    with node_in_process(ControllerNode, domain_id_for("controller-fuzz"), args) as node:
        gait = GaitReference()
        times, q, dq, ddq = sample_points(gait, 0.0, 20.0, 0.01)
        node.on_reference(ros_io.make_trajectory(node.joints, times, q, dq, ddq))
        sent: list[np.ndarray] = []
        plain_send = node._send

        def capture(stamp, u, safe=False):
            sent.append(np.array(u, dtype=float))
            plain_send(stamp, u, safe)

        node._send = capture
        yield node, sent


@st.composite
def joint_states(draw):
    n = draw(st.integers(0, 4))
    names = draw(st.lists(st.sampled_from(NAMES), min_size=n, max_size=n))
    pos = draw(st.lists(floats, min_size=draw(st.integers(0, 4)), max_size=4))
    vel = draw(st.lists(floats, min_size=draw(st.integers(0, 4)), max_size=4))
    msg = JointState(name=names, position=pos, velocity=vel)
    ns = draw(st.integers(0, 25_000_000_000))
    msg.header.stamp = ros_io.ns_to_stamp(ns)
    return msg


@st.composite
def trajectories(draw):
    names = draw(st.lists(st.sampled_from(NAMES), min_size=0, max_size=3))
    points = []
    for _ in range(draw(st.integers(0, 5))):
        p = JointTrajectoryPoint()
        k = len(names) if draw(st.booleans()) else draw(st.integers(0, 3))
        p.positions = draw(st.lists(floats, min_size=k, max_size=k))
        p.velocities = draw(st.lists(floats, min_size=k, max_size=k))
        p.accelerations = draw(st.lists(floats, min_size=draw(st.integers(0, 3)), max_size=3))
        t = draw(st.floats(0.0, 30.0))
        p.time_from_start.sec = int(t)
        p.time_from_start.nanosec = int((t - int(t)) * 1e9)
        points.append(p)
    return JointTrajectory(joint_names=names, points=points)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(messages=st.lists(st.one_of(joint_states(), trajectories()), min_size=1, max_size=12))
def test_random_messages_never_crash_nor_make_a_bad_torque(controller, messages):
    node, sent = controller
    for msg in messages:
        if isinstance(msg, JointState):
            node.answer(msg)
        else:
            node.on_reference(msg)
    for u in sent:
        assert u.shape == (2,)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= LIMIT), u
    sent.clear()
    assert node.reference.ready


def test_the_fuzzed_handler_does_compute_real_commands(controller):
    node, sent = controller
    gait = GaitReference()
    node.estop, node.enabled, node.last_stamp, node.stale = False, True, -1, False
    times, q, dq, ddq = sample_points(gait, 0.0, 20.0, 0.01)
    node.on_reference(ros_io.make_trajectory(node.joints, times, q, dq, ddq, start_ns=10**9))
    q, dq, _ = gait.evaluate(np.array([18.5]))     # the trajectory starts at t = 1 s
    msg = JointState(name=list(node.joints), position=list(q[0] + 0.02), velocity=list(dq[0]))
    msg.header.stamp = ros_io.ns_to_stamp(int(19.5e9))
    node.answer(msg)
    assert sent and np.all(np.isfinite(sent[-1])) and np.any(sent[-1] != 0)
    sent.clear()
