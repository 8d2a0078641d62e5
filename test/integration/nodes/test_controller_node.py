"""The controller node's state machine, in process (no timing involved): the watchdog's
damping, the latched fault of an exception in the law, the lifecycle modes, the reference's
time placement (joint_trajectory_controller's convention)."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir
from exo_reference.gait import GaitReference
from exo_reference.trajectory import sample_points
from helpers import domain_id_for, node_in_process

EPOCH_NS = 1_797_400_000_123_456_789     # a robot's wall-clock stamp
T_NS = 1_000_000


@pytest.fixture
def controller(request):
    from exo_afoftsmc.controller.node import ControllerNode

    args = ["--ros-args", "--params-file", str(config_dir() / "csmc_hardware.yaml"),
            "-p", "safe_torque:=damping", "-p", "safe_damping:=[2.0, 1.0]",
            "-p", "recovery:=auto", *getattr(request, "param", [])]
    with node_in_process(ControllerNode, domain_id_for(request.node.nodeid), args) as node:
        sent: list[tuple[int, np.ndarray]] = []
        group: list[list[float]] = []
        plain_send = node._send

        def capture(stamp, u, safe=False):
            sent.append((stamp, np.array(u, dtype=float)))
            plain_send(stamp, u, safe)

        node._send = capture
        plain_publish = node.pub_group.publish
        node.pub_group.publish = lambda m: (group.append(list(m.data)), plain_publish(m))
        gait = GaitReference()
        times, q, dq, ddq = sample_points(gait, 0.0, 20.0, 0.001)
        node.on_reference(ros_io.make_trajectory(node.joints, times, q, dq, ddq))  # stamp 0
        node.try_ready()
        yield node, sent, group, gait


def state(gait, t_gait: float, stamp_ns: int, offset: float = 0.01) -> JointState:
    q, dq, _ = gait.evaluate(np.array([t_gait]))
    msg = JointState(name=["ankle_angle_r", "knee_flexion_r", "hip_flexion_r"],
                     position=[0.0, q[0][1] + offset, q[0][0] + offset],
                     velocity=[0.0, dq[0][1], dq[0][0]], effort=[])
    msg.header.stamp = ros_io.ns_to_stamp(stamp_ns)
    return msg


def test_a_trajectory_stamped_0_starts_at_the_first_epoch_stamped_state(controller):
    node, sent, _, gait = controller
    assert node.listening and node.mode() == "running"
    for k in range(5):
        node.on_state(state(gait, k * 1e-3, EPOCH_NS + k * T_NS))
    assert node.reference.origin_ns == EPOCH_NS
    ref = node.reference.sample(EPOCH_NS + 3 * T_NS)
    np.testing.assert_allclose(ref.q, gait.evaluate(np.array([3e-3]))[0][0], atol=1e-12)
    assert len(sent) == 5 and all(np.any(u != 0) for _, u in sent)
    assert [s for s, _ in sent] == [EPOCH_NS + k * T_NS for k in range(5)]


def test_a_stamped_trajectory_starts_at_its_stamp(controller):
    node, sent, _, gait = controller
    node.on_state(state(gait, 0.0, EPOCH_NS))
    times, q, dq, ddq = sample_points(gait, 0.0, 5.0, 0.001)
    start = EPOCH_NS + 2_000_000_000          # a new gait from 2 s on (JTC: replaces from there)
    node.on_reference(ros_io.make_trajectory(node.joints, times, q, dq, ddq, start_ns=start))
    ref = node.reference.sample(start + 10 * T_NS)
    np.testing.assert_allclose(ref.q, gait.evaluate(np.array([0.01]))[0][0], atol=1e-12)


def test_the_watchdog_damps_with_the_last_measured_velocity(controller):
    node, sent, group, gait = controller
    node.on_state(state(gait, 0.0, EPOCH_NS))
    node.on_state(state(gait, 1e-3, EPOCH_NS + T_NS))
    dq = node.last_x[2:].copy()
    assert np.all(dq != 0)
    node.last_state_wall -= 1.0                 # no state for a second
    n = len(group)
    node.state_watchdog()
    assert node.mode() == "stale states"
    np.testing.assert_allclose(group[n], -np.array([2.0, 1.0]) * dq)


def test_an_exception_in_the_law_latches_a_fault_until_enabled(controller):
    node, sent, group, gait = controller
    from std_srvs.srv import SetBool

    node.on_state(state(gait, 0.0, EPOCH_NS))
    law_step = node.ctl.law.step
    node.ctl.law.step = lambda x, ref: 1 / 0
    node.on_state(state(gait, 1e-3, EPOCH_NS + T_NS))
    assert node.mode() == "fault" and "ZeroDivisionError" in node.stats()["fault"]
    node.ctl.law.step = law_step                # the law works again: still latched
    node.on_state(state(gait, 2e-3, EPOCH_NS + 2 * T_NS))
    x = node.last_x
    np.testing.assert_allclose(sent[-1][1], -np.array([2.0, 1.0]) * x[2:])   # safe: damping
    node.on_enable(SetBool.Request(data=True), SetBool.Response())
    node.on_state(state(gait, 3e-3, EPOCH_NS + 3 * T_NS))
    assert node.mode() == "running"
    assert not np.allclose(sent[-1][1], -np.array([2.0, 1.0]) * node.last_x[2:])


def test_deactivate_sends_zero_then_the_safe_torque_and_activate_resumes(controller):
    node, sent, group, gait = controller
    node.on_state(state(gait, 0.0, EPOCH_NS))
    n = len(group)
    node.trigger_deactivate()
    assert group[n:] == [[0.0, 0.0]] * 3 and node.mode() == "inactive"
    node.on_state(state(gait, 1e-3, EPOCH_NS + T_NS))
    np.testing.assert_allclose(sent[-1][1], -np.array([2.0, 1.0]) * node.last_x[2:])
    node.trigger_activate()
    node.on_state(state(gait, 2e-3, EPOCH_NS + 2 * T_NS))
    assert node.mode() == "running"
    n = len(group)
    node.trigger_deactivate()
    node.trigger_cleanup()
    assert node.mode() == "unconfigured" and group[n:] == [[0.0, 0.0]] * 6   # both send it


def test_a_big_forward_jump_is_a_time_reset(controller):
    node, sent, group, gait = controller
    node.on_state(state(gait, 0.0, EPOCH_NS))
    resets = node.events["time_resets"]
    node.on_state(state(gait, 5.0, EPOCH_NS + 5_000_000_000))
    assert node.events["time_resets"] == resets + 1
    assert np.any(sent[-1][1] != 0)


def test_states_skipped_between_answers_are_counted_from_the_stamps(controller):
    """Real time takes the newest state only: the states it never saw show as gaps in the
    stamps (3 missing here), reported as ``skipped_states``; a time reset is not a gap."""
    node, sent, _, gait = controller
    for k in (0, 1, 2, 5, 6, 8):
        node.on_state(state(gait, k * 1e-3, EPOCH_NS + k * T_NS))
    assert node.stats()["skipped_states"] == 3
    node.on_state(state(gait, 5.0, EPOCH_NS + 5_000_000_000))
    assert node.stats()["skipped_states"] == 3 and node.events["time_resets"] == 1
