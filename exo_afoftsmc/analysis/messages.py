"""The topics of a run bag, their message types, and the messages on them that are not
JointStates (few per run, or only a fallback), decoded through the rosbags typestore: the
controller's diagnostics and the recorded reference trajectory.

JointStates (states, commands, internals: one or more per control step) go through the batched
decoder :func:`exo_afoftsmc.bags.joint_states.decode_joint_states` instead.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from exo_afoftsmc.bags.message_types import typestore
from exo_afoftsmc.base.errors import BagError, InputError

__all__ = [
    "COMMAND_TOPIC", "CONTROLLER_STATUS", "DIAGNOSTICS_TOPIC", "DIAGNOSTIC_ARRAY", "FLOAT64_ARRAY",
    "GROUP_COMMAND_TOPIC", "INTERNALS_TOPIC", "JOINT_STATE", "MODE_TOPIC", "NS", "REFERENCE_TOPIC",
    "SESSION_STATUS", "STATE_TOPIC", "TRAJECTORY", "controller_status", "deserialize",
    "sample_reference", "time_ns", "trajectory_sampler",
]

STATE_TOPIC = "/joint_states"
COMMAND_TOPIC = "/exo_controller/effort_command"
GROUP_COMMAND_TOPIC = "/effort_controller/commands"
INTERNALS_TOPIC = "/exo_controller/internals"
REFERENCE_TOPIC = "/exo_reference/joint_trajectory"
DIAGNOSTICS_TOPIC = "/diagnostics"
MODE_TOPIC = "/exo_reference/mode"
CONTROLLER_STATUS = "exo_controller: loop"
SESSION_STATUS = "exo_reference: session"

JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: Nanoseconds per second.
NS = 1_000_000_000


def deserialize(data: bytes, msgtype: str, topic: str) -> Any:
    """One CDR message of type ``msgtype``; BagError naming ``topic`` for bytes that are not."""
    try:
        return typestore().deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises several types for bad bytes
        raise BagError(topic, f"a message is not a valid {msgtype} ({exc})") from None


def controller_status(payloads: Sequence[bytes]) -> dict[str, str]:
    """Key/values of the controller's last diagnostic status (empty when it never reported)."""
    values: dict[str, str] = {}
    for data in payloads:
        for status in deserialize(data, DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC).status:
            if status.name == CONTROLLER_STATUS:
                values = {kv.key: kv.value for kv in status.values}
    return values


def time_ns(msg_time: Any) -> int:
    """A builtin_interfaces Time or Duration in nanoseconds."""
    return int(msg_time.sec) * NS + int(msg_time.nanosec)


def trajectory_sampler(payloads: Sequence[bytes], joints: Sequence[str], dt: float) -> Any:
    """A TrajectorySampler over every received trajectory, merged as the controller does."""
    from exo_reference.trajectory import TrajectorySampler

    sampler = None
    for data in payloads:
        msg = deserialize(data, TRAJECTORY, REFERENCE_TOPIC)
        names = list(msg.joint_names)
        missing = [j for j in joints if j not in names]
        if missing:
            raise InputError(REFERENCE_TOPIC,
                             f"missing joint(s) {missing} (trajectory has {names})")
        idx = [names.index(j) for j in joints]
        start = time_ns(msg.header.stamp)
        times = np.array([(start + time_ns(p.time_from_start)) * 1e-9 for p in msg.points])
        arrays = []
        for attr in ("positions", "velocities", "accelerations"):
            rows = [np.asarray(getattr(p, attr), dtype=float) for p in msg.points]
            if any(r.size != len(names) for r in rows):
                raise InputError(REFERENCE_TOPIC, f"points lack {attr} for every joint")
            arrays.append(np.array([r[idx] for r in rows]).reshape(len(rows), len(joints)))
        if sampler is None:
            sampler = TrajectorySampler(times, *arrays, dt)
        else:
            sampler.extend(times, *arrays)
    return sampler


def sample_reference(sampler: Any, stamps: np.ndarray, joints: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(q_d, dq_d) of ``sampler`` at ``stamps`` [ns], (len(stamps), joints) each; NaN where a
    stamp is outside the trajectory."""
    q_d = np.full((stamps.size, joints), np.nan)
    dq_d = np.full_like(q_d, np.nan)
    lo, hi = sampler.start, sampler.end - sampler.dt + 1e-9
    for k, t in enumerate(stamps * 1e-9):
        if lo <= t <= hi:
            sample = sampler.sample(t)
            q_d[k], dq_d[k] = sample.q, sample.dq
    return q_d, dq_d
