"""The plain logic of the plant node's ros2_control mode: the robot's joint layout, the
JointGroupEffortController's command buffer and watchdog, command-age statistics, and the
periods an update integrates."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_plant_sim.ros2_control import (ALL_NAN, BEFORE_START, NON_FINITE, WRONG_SIZE, AgeStats,
                                        GroupCommand, RobotJoints, periods_due)

OURS = ["hip_flexion_r", "knee_flexion_r"]
ROBOT = ["hip_flexion_l", "knee_flexion_l", "ankle_angle_l", "ankle_angle_r", "knee_flexion_r",
         "hip_flexion_r"]
MS = 1_000_000


def layout(command_joints=OURS, robot=ROBOT):
    return RobotJoints(OURS, robot, command_joints)


# ------------------------------------------------------------------ joints

def test_state_arrays_put_our_joints_where_the_robot_has_them_and_zero_elsewhere():
    x = np.array([0.3, 0.4, -1.0, 2.0])
    position, velocity, effort = layout().state_arrays(x, np.array([10.0, -5.0]))
    assert position == [0.0, 0.0, 0.0, 0.0, 0.4, 0.3]
    assert velocity == [0.0, 0.0, 0.0, 0.0, 2.0, -1.0]
    assert effort == [0.0, 0.0, 0.0, 0.0, -5.0, 10.0]
    assert all(isinstance(v, float) for v in position + velocity + effort)


def test_only_our_joints_is_a_valid_robot():
    position, _, _ = RobotJoints(OURS, OURS, OURS).state_arrays(np.array([1.0, 2.0, 0, 0]), np.zeros(2))
    assert position == [1.0, 2.0]


def test_command_values_are_reordered_to_our_joints():
    reversed_ = layout(command_joints=["knee_flexion_r", "hip_flexion_r"])
    np.testing.assert_array_equal(reversed_.command_to_joints(np.array([-5.0, 10.0])), [10.0, -5.0])
    np.testing.assert_array_equal(layout().command_to_joints(np.array([10.0, -5.0])), [10.0, -5.0])


@pytest.mark.parametrize("robot, missing", [
    (["hip_flexion_l", "hip_flexion_r"], "knee_flexion_r"),
    ([], "hip_flexion_r"),
])
def test_robot_joints_must_hold_ours(robot, missing):
    with pytest.raises(ParameterError, match=missing) as info:
        layout(robot=robot)
    assert info.value.name == "ros2_control.joints"


def test_robot_joints_must_not_repeat():
    with pytest.raises(ParameterError, match="repeated") as info:
        layout(robot=ROBOT + ["hip_flexion_r"])
    assert info.value.name == "ros2_control.joints"


@pytest.mark.parametrize("command_joints", [
    ["hip_flexion_r"], ["hip_flexion_r", "knee_flexion_r", "ankle_angle_r"],
    ["hip_flexion_r", "ankle_angle_r"], ["hip_flexion_r", "hip_flexion_r"],
])
def test_command_joints_must_be_exactly_ours(command_joints):
    with pytest.raises(ParameterError, match="exactly the joints") as info:
        layout(command_joints=command_joints)
    assert info.value.name == "ros2_control.command_joints"


# ------------------------------------------------------------------ command buffer

def test_no_command_is_zero_torque_and_the_last_command_is_held_forever():
    group = GroupCommand(layout())
    assert group.value is None and group.torque().tolist() == [0.0, 0.0]
    assert group.age_ns(5 * MS) is None
    assert group.receive([10.0, -5.0], 1 * MS) is None
    for now in (2 * MS, 10**12):
        assert group.torque().tolist() == [10.0, -5.0]
        assert not group.watch(now).expired
    assert group.age_ns(3 * MS) == 2 * MS
    assert group.received == 1 and group.rejected == {}


def test_held_torque_is_a_copy():
    group = GroupCommand(layout())
    group.receive([1.0, 2.0], 0)
    group.torque()[0] = 99.0
    assert group.torque().tolist() == [1.0, 2.0]


@pytest.mark.parametrize("values, cause, text", [
    ([math.nan, math.nan], ALL_NAN, "NaN"),
    ([], ALL_NAN, "NaN"),
    ([math.nan, math.nan, math.nan], ALL_NAN, "NaN"),
    ([1.0, 2.0, 3.0], WRONG_SIZE, "command size (3) does not match number of interfaces (2)"),
    ([1.0], WRONG_SIZE, "command size (1) does not match number of interfaces (2)"),
    ([math.nan, 1.0], NON_FINITE, "non-finite"),
    ([math.inf, 1.0], NON_FINITE, "non-finite"),
    ([-math.inf, -math.inf], NON_FINITE, "non-finite"),
])
def test_bad_commands_are_refused_counted_and_the_previous_one_stays(values, cause, text):
    group = GroupCommand(layout())
    group.receive([10.0, -5.0], 1 * MS)
    rejection = group.receive(values, 2 * MS)
    assert rejection is not None and rejection.cause == cause and text in rejection.detail
    assert group.rejected == {cause: 1} and group.received == 2
    assert group.torque().tolist() == [10.0, -5.0]
    assert group.age_ns(3 * MS) == 2 * MS             # the age is the accepted command's


def test_commands_before_the_start_are_refused():
    group = GroupCommand(layout())
    rejection = group.receive([1.0, 2.0], 0, active=False)
    assert rejection.cause == BEFORE_START and group.value is None
    assert group.rejected == {BEFORE_START: 1} and group.received == 1


def test_watchdog_expires_once_per_silence_and_ends_on_a_new_command():
    group = GroupCommand(layout(), timeout_ns=50 * MS)
    assert not group.watch(10**9).expired               # no command yet: nothing to time out
    group.receive([10.0, -5.0], 0)
    assert group.watch(50 * MS) == group.watch(50 * MS)  # age == timeout: not yet
    first = group.watch(51 * MS)
    assert first.expired and first.started and not first.ended
    later = group.watch(500 * MS)
    assert later.expired and not later.started
    assert group.timeouts == 1
    group.receive([1.0, 1.0], 600 * MS)
    back = group.watch(601 * MS)
    assert not back.expired and back.ended and not back.started
    assert group.watch(700 * MS).expired and group.timeouts == 2


def test_a_refused_command_does_not_feed_the_watchdog():
    group = GroupCommand(layout(), timeout_ns=50 * MS)
    group.receive([10.0, -5.0], 0)
    group.receive([math.nan, math.nan], 40 * MS)
    assert group.watch(60 * MS).expired


def test_watchdog_off_by_default():
    group = GroupCommand(layout())
    group.receive([10.0, -5.0], 0)
    assert not group.watch(10**15).expired and group.timeouts == 0


# ------------------------------------------------------------------ ages

def test_age_quantiles_bound_the_exact_ones_within_the_resolution():
    rng = np.random.default_rng(1)
    ages_ns = np.concatenate([rng.integers(100_000, 1_500_000, 9_000),
                              rng.integers(3 * MS, 40 * MS, 1_000)])
    stats = AgeStats()
    for a in ages_ns:
        stats.add(int(a))
    exact_us = ages_ns / 1e3
    for q in (0.5, 0.99):
        true = np.quantile(exact_us, q, method="inverted_cdf")
        assert true <= stats.quantile_us(q) <= true * 1.0101
    assert stats.max_ns == ages_ns.max()
    summary = stats.summary()
    assert summary["command_age_us_max"] == round(ages_ns.max() / 1e3, 1)
    assert summary["stale_2ms_fraction"] == 0.1
    assert summary["command_age_us_p50"] <= summary["command_age_us_p99"] <= summary["command_age_us_max"]


def test_age_stats_edge_cases():
    empty = AgeStats()
    assert empty.summary() == {"command_age_us_p50": 0.0, "command_age_us_p99": 0.0,
                               "command_age_us_max": 0.0, "stale_2ms_fraction": 0.0}
    one = AgeStats()
    one.add(300)                                          # 0.3 µs: below the first bin
    assert one.quantile_us(0.5) == 0.3
    huge = AgeStats(top_s=10.0)
    huge.add(3600 * 10**9)                                # beyond the top bin: still counted
    assert huge.quantile_us(0.99) == 3600e6 and huge.stale == 1
    exact = AgeStats()
    exact.add(2 * MS)                                     # "older than 2 ms" is strict
    assert exact.stale == 0


# ------------------------------------------------------------------ periods

@pytest.mark.parametrize("now, k, due", [
    (0, 0, 0), (999_999, 0, 0), (1 * MS, 0, 1), (5_500_000, 2, 3), (5 * MS, 7, 0),
])
def test_periods_due_are_whole_periods_since_the_start(now, k, due):
    assert periods_due(10 * MS + now, 10 * MS, MS, k) == due
