"""What a ros2_control robot does with its joints and commands, without ROS.

The plant node's ``time_mode = ros2_control`` imitates a controller_manager running
``joint_state_broadcaster`` and ``effort_controllers/JointGroupEffortController`` (a
forward_command_controller, ros2_controllers jazzy). This module holds the parts of that
behaviour that are plain logic, so they can be tested without a ROS graph:

* :class:`RobotJoints`: the robot's joint list (URDF order, more joints than ours) and the
  order of the command's values;
* :class:`GroupCommand`: the controller's command buffer (the last command is applied forever,
  an all-NaN command is ignored, a wrong size refused) plus an optional robot-side watchdog;
* :class:`AgeStats`: the age of the command each update applies, in bounded memory;
* :func:`periods_due`: how many whole periods of wall time an update integrates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from exo_afoftsmc.base.errors import ParameterError

#: Causes of a refused command, as counted in the node's ``rejected`` stats.
ALL_NAN = "all NaN"
WRONG_SIZE = "wrong size"
NON_FINITE = "non-finite"
BEFORE_START = "before start"


class RobotJoints:
    """Where our two simulated joints sit in the robot's messages.

    ``joints`` are our joints (``joint_names``, hip then knee); ``robot_joints`` every joint
    the robot reports on ``/joint_states`` (parameter ``ros2_control.joints``), which must hold
    ours, each once; ``command_joints`` the order of a command's values (parameter
    ``ros2_control.command_joints``), which must be exactly our joints. ParameterError, naming
    the parameter, otherwise."""

    def __init__(self, joints: Sequence[str], robot_joints: Sequence[str],
                 command_joints: Sequence[str]) -> None:
        self.joints = list(joints)
        self.robot_joints = list(robot_joints)
        self.command_joints = list(command_joints)
        _check_robot_joints(self.joints, self.robot_joints)
        _check_command_joints(self.joints, self.command_joints)
        self.state_index = [self.robot_joints.index(j) for j in self.joints]
        self.command_index = [self.command_joints.index(j) for j in self.joints]

    def state_arrays(self, x: np.ndarray, effort: np.ndarray
                     ) -> tuple[list[float], list[float], list[float]]:
        """(position, velocity, effort) over the robot's joints: ours from the state
        x = [q, q̇] and the applied torque, every other joint 0.0."""
        n = len(self.robot_joints)
        position, velocity, torque = [0.0] * n, [0.0] * n, [0.0] * n
        for ours, i in enumerate(self.state_index):
            position[i] = float(x[ours])
            velocity[i] = float(x[2 + ours])
            torque[i] = float(effort[ours])
        return position, velocity, torque

    def command_to_joints(self, values: np.ndarray) -> np.ndarray:
        """A command's values (``command_joints`` order) in our joint order."""
        return np.asarray(values, dtype=float)[self.command_index]


def _check_robot_joints(joints: list[str], robot_joints: list[str]) -> None:
    duplicated = sorted({j for j in robot_joints if robot_joints.count(j) > 1})
    if duplicated:
        raise ParameterError("ros2_control.joints", f"each joint once (repeated: {duplicated})",
                             robot_joints)
    missing = [j for j in joints if j not in robot_joints]
    if missing:
        raise ParameterError("ros2_control.joints",
                             f"the robot's joints, including joint_names {joints} "
                             f"(missing: {missing})", robot_joints)


def _check_command_joints(joints: list[str], command_joints: list[str]) -> None:
    if len(command_joints) != len(joints) or set(command_joints) != set(joints):
        raise ParameterError("ros2_control.command_joints",
                             f"exactly the joints of joint_names {joints}, in any order",
                             command_joints)


@dataclass(frozen=True)
class Rejection:
    """A refused command: the cause counted and the text logged."""

    cause: str
    detail: str


@dataclass(frozen=True)
class Watchdog:
    """The robot-side command timeout at one update: ``expired`` while the newest accepted
    command is too old; ``started``/``ended`` on the updates where that changes."""

    expired: bool
    started: bool
    ended: bool


class GroupCommand:
    """JointGroupEffortController's command buffer, as the actuators see it.

    Like forward_command_controller, the newest accepted command is applied on every update
    until another one replaces it, without any time limit; before the first command the
    actuators get no command and apply zero torque. A command whose values are all NaN
    (also an empty one) is ignored, as the controller ignores its own "no command" marker;
    one of the wrong size is refused (the controller logs "command size (n) does not match
    number of interfaces (m)" and writes nothing). A command with some, not all, non-finite
    values is one ros2_control would write to the hardware; a simulated actuator cannot
    integrate it, so it is refused here as ``non-finite`` and the previous command stays.

    ``timeout_ns`` > 0 adds a watchdog ros2_control does not have (ros2_controllers#95): the
    node applies its safe torque while the newest accepted command is older than that.
    """

    def __init__(self, joints: RobotJoints, timeout_ns: int = 0) -> None:
        self.joints = joints
        self.timeout_ns = int(timeout_ns)
        self.value: np.ndarray | None = None
        self.arrived_ns: int | None = None
        self.received = 0
        self.rejected: dict[str, int] = {}
        self.timeouts = 0
        self._expired = False

    def receive(self, values: Sequence[float], now_ns: int,
                active: bool = True) -> Rejection | None:
        """Take a command's values (``command_joints`` order) arriving at ``now_ns``; the
        Rejection (already counted) if it is not applied. Before the robot runs
        (``active`` false) every command is refused, as by an inactive controller."""
        self.received += 1
        if not active:
            return self.refuse(BEFORE_START, "command received before the robot started")
        arr = np.asarray(list(values), dtype=float)
        expected = len(self.joints.command_joints)
        if np.all(np.isnan(arr)):
            return self.refuse(ALL_NAN, f"ignored a command of {arr.size} NaN value(s) "
                               "(forward_command_controller's \"no command\")")
        if arr.size != expected:
            return self.refuse(WRONG_SIZE, f"command size ({arr.size}) does not match number "
                               f"of interfaces ({expected})")
        if not np.all(np.isfinite(arr)):
            return self.refuse(NON_FINITE, f"refused non-finite command {arr.tolist()} "
                               "(ros2_control would write it; the simulated actuator cannot)")
        self.value = self.joints.command_to_joints(arr)
        self.arrived_ns = int(now_ns)
        return None

    def refuse(self, cause: str, detail: str) -> Rejection:
        """Count a refused command under ``cause``."""
        self.rejected[cause] = self.rejected.get(cause, 0) + 1
        return Rejection(cause, detail)

    def age_ns(self, now_ns: int) -> int | None:
        """Wall time since the newest accepted command arrived (None before the first)."""
        return None if self.arrived_ns is None else int(now_ns) - self.arrived_ns

    def watch(self, now_ns: int) -> Watchdog:
        """The watchdog's state at an update at ``now_ns``; counts each expiry once."""
        age = self.age_ns(now_ns)
        expired = self.timeout_ns > 0 and age is not None and age > self.timeout_ns
        started, ended = expired and not self._expired, self._expired and not expired
        self.timeouts += started
        self._expired = expired
        return Watchdog(expired, started, ended)

    def torque(self) -> np.ndarray:
        """The held command in our joint order (zero before any command)."""
        return np.zeros(len(self.joints.joints)) if self.value is None else self.value.copy()


class AgeStats:
    """Command ages [ns] at each update: quantiles from a log-spaced histogram (bins
    ``resolution`` wide relative to their value, from 1 µs to ``top_s``, the last one open),
    the exact maximum, and the number older than ``stale_ns``. Memory stays bounded however
    long the robot runs."""

    def __init__(self, stale_ns: int = 2_000_000, resolution: float = 0.01,
                 top_s: float = 1e6) -> None:
        self.stale_ns = int(stale_ns)
        self._log_step = math.log1p(resolution)
        self._bins = np.zeros(2 + int(math.log(top_s * 1e6) / self._log_step), dtype=np.int64)
        self.n = 0
        self.stale = 0
        self.max_ns = 0

    def _bin(self, age_us: float) -> int:
        if age_us < 1.0:
            return 0
        return min(1 + int(math.log(age_us) / self._log_step), self._bins.size - 1)

    def _upper_us(self, index: int) -> float:
        return math.inf if index == self._bins.size - 1 else math.exp(index * self._log_step)

    def add(self, age_ns: int) -> None:
        """Record one update's command age."""
        age_ns = max(int(age_ns), 0)
        self._bins[self._bin(age_ns / 1e3)] += 1
        self.n += 1
        self.stale += age_ns > self.stale_ns
        self.max_ns = max(self.max_ns, age_ns)

    def quantile_us(self, q: float) -> float:
        """An upper bound of the q-quantile [µs], within ``resolution`` of it (never above
        the maximum); 0.0 with no samples."""
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.n))
        index = int(np.searchsorted(np.cumsum(self._bins), rank))
        return min(self._upper_us(index), self.max_ns / 1e3)

    def summary(self, prefix: str = "command_age") -> dict[str, float]:
        """p50, p99 and max [µs] and the stale fraction, for the stats line."""
        stale_ms = self.stale_ns / 1e6
        return {f"{prefix}_us_p50": round(self.quantile_us(0.50), 1),
                f"{prefix}_us_p99": round(self.quantile_us(0.99), 1),
                f"{prefix}_us_max": round(self.max_ns / 1e3, 1),
                f"stale_{stale_ms:g}ms_fraction": round(self.stale / self.n, 4) if self.n else 0.0}


def periods_due(now_ns: int, t0_ns: int, period_ns: int, k: int) -> int:
    """Whole periods of wall time between step k and ``now_ns`` (the leg's clock started at
    ``t0_ns``): floor((now - t0) / T) - k, never negative."""
    return max(0, (int(now_ns) - int(t0_ns)) // int(period_ns) - int(k))
