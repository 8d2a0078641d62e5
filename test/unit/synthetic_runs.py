"""Synthetic run bags built from known per-step arrays, and their metrics computed here in plain
Python, never by the code under test (shared by the tests of the bags and analysis layers; this
folder is on ``sys.path``)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest

from exo_afoftsmc.analysis.messages import (COMMAND_TOPIC, DIAGNOSTICS_TOPIC, GROUP_COMMAND_TOPIC,
                                            INTERNALS_TOPIC, REFERENCE_TOPIC, STATE_TOPIC)
from exo_afoftsmc.bags.message_types import serialize, typestore
from exo_afoftsmc.bags.writer import BagWriter
from exo_afoftsmc.control.metrics import JointMetrics

J = ("hip_flexion_r", "knee_flexion_r")
JS = "sensor_msgs/msg/JointState"
F64 = "std_msgs/msg/Float64MultiArray"
TRAJ = "trajectory_msgs/msg/JointTrajectory"
DIAG = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"
T_NS = 1_000_000
DT = 1e-3
AFOFTSMC_GROUPS = ("e1", "e2", "s", "frac", "u_eq", "u_sw", "u", "P")
CSMC_GROUPS = ("e1", "e2", "s", "u_eq", "u_sw", "u")
#: The repository's root (where a fresh interpreter finds the packages).
ROOT = Path(__file__).resolve().parents[2]


def msg_types():
    """The typestore's message classes, by type name."""
    return typestore().types


def ros_time(ns: int):
    """A builtin_interfaces/msg/Time of ``ns`` nanoseconds."""
    return msg_types()["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def joint_state(stamp_ns: int, names: Sequence[str], position=(), velocity=(), effort=(),
                frame_id: str = "") -> bytes:
    t = msg_types()
    msg = t[JS](header=t["std_msgs/msg/Header"](stamp=ros_time(stamp_ns), frame_id=frame_id),
                name=list(names), position=np.asarray(position, dtype=float),
                velocity=np.asarray(velocity, dtype=float), effort=np.asarray(effort, dtype=float))
    return serialize(msg, JS)


def float_array(values) -> bytes:
    t = msg_types()
    msg = t[F64](layout=t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                 data=np.asarray(values, dtype=float))
    return serialize(msg, F64)


def diagnostics(stamp_ns: int, controller: str) -> bytes:
    t = msg_types()
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0, name="exo_controller: loop", message="listening", hardware_id="exo",
        values=[kv(key="controller_type", value=controller), kv(key="steps", value="1")])
    other = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0, name="exo_plant_sim: loop", message="ok", hardware_id="exo",
        values=[kv(key="controller_type", value="bogus")])
    msg = t[DIAG](header=t["std_msgs/msg/Header"](stamp=ros_time(stamp_ns), frame_id=""),
                  status=[other, status])
    return serialize(msg, DIAG)


def trajectory(names: Sequence[str], times: np.ndarray, q: np.ndarray, dq: np.ndarray,
               ddq: np.ndarray) -> bytes:
    t = msg_types()
    points = []
    for k, tk in enumerate(times):
        ns = int(round(tk * 1e9))
        dur = t["builtin_interfaces/msg/Duration"](sec=ns // 10**9, nanosec=ns % 10**9)
        points.append(t["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=q[k].astype(float), velocities=dq[k].astype(float),
            accelerations=ddq[k].astype(float), effort=np.empty(0), time_from_start=dur))
    msg = t[TRAJ](header=t["std_msgs/msg/Header"](stamp=ros_time(0), frame_id=""),
                  joint_names=list(names), points=points)
    return serialize(msg, TRAJ)


class Scenario:
    """Known per-step arrays of a run (N steps, joints J)."""

    def __init__(self, n: int = 2000, seed: int = 1) -> None:
        rng = np.random.default_rng(seed)
        self.n = n
        k = np.arange(n)
        self.t = k * DT
        self.q = np.stack([0.5 * np.sin(2 * np.pi * 0.8 * self.t),
                           0.9 * np.sin(2 * np.pi * 0.8 * self.t + 1.0)], axis=1)
        self.dq = np.gradient(self.q, DT, axis=0)
        self.e = np.stack([0.05 * np.exp(-self.t / 0.2) + 0.002 * np.sin(7 * self.t),
                           -0.03 * np.exp(-self.t / 0.1) + 0.004 * np.cos(5 * self.t)], axis=1)
        self.q_d = self.q + self.e
        self.dq_d = self.dq + np.gradient(self.e, DT, axis=0)
        self.u = np.stack([8 * np.sin(3 * self.t), -4 * np.cos(2 * self.t)], axis=1) \
            + rng.normal(0.0, 0.3, (n, 2))
        self.s = rng.normal(0.0, 0.01, (n, 2))
        self.P = -np.expm1(-(self.s / 500.0) ** 4)

    def signal(self, group: str) -> np.ndarray:
        known = {"q_d": self.q_d, "dq_d": self.dq_d, "e1": self.e, "e2": self.dq_d - self.dq,
                 "s": self.s, "u": self.u, "P": self.P}
        return known.get(group, np.full((self.n, 2), 0.25))


def write_run_bag(path: Path, sc: Scenario, *, controller: str = "afoftsmc",
                  state_names: Sequence[str] = J, internals_names: Sequence[str] = J,
                  internals: bool = True, command: str = "joint_state",
                  duplicates: Sequence[int] = (), drop: Sequence[int] = (),
                  with_diagnostics: bool = True, custom_data: dict | None = None,
                  trajectory_msg: bytes | None = None, extra_state_msgs: int = 0,
                  extra: Sequence[tuple[str, str, str, int, bytes]] = ()) -> Path:
    """A bag as the lockstep loop records it; state k+1 reports u(k) as applied effort.

    ``duplicates``: steps whose state (with junk values) and command are sent a second time.
    ``drop``: steps with no state, command or internals at all.
    ``extra``: more messages (topic, type, qos, log time ns, CDR bytes), each logged after the
    step of its log time.
    """
    groups = ("q_d", "dq_d") + (AFOFTSMC_GROUPS if controller == "afoftsmc" else CSMC_GROUPS)
    labels = [f"{g}/{j}" for g in groups for j in internals_names]
    perm_state = [J.index(j) for j in state_names]
    perm_int = [J.index(j) for j in internals_names]
    with BagWriter(path, custom_data=custom_data) as w:
        w.add_topic(STATE_TOPIC, JS)
        if command in ("joint_state", "both"):
            w.add_topic(COMMAND_TOPIC, JS)
        if command in ("array", "both"):
            w.add_topic(GROUP_COMMAND_TOPIC, F64)
        if internals:
            w.add_topic(INTERNALS_TOPIC, JS)
        w.add_topic("/clock", CLOCK)
        if with_diagnostics:
            w.add_topic(DIAGNOSTICS_TOPIC, DIAG)
        if trajectory_msg is not None:
            w.add_topic(REFERENCE_TOPIC, TRAJ, "transient_local")
            w.write(REFERENCE_TOPIC, 0, trajectory_msg)
        for topic, msgtype, qos, _, _ in extra:
            w.add_topic(topic, msgtype, qos)
        pending = sorted(extra, key=lambda m: m[3])
        for k in range(sc.n):
            ns = k * T_NS
            while pending and pending[0][3] < ns:
                topic, _, _, log_ns, data = pending.pop(0)
                w.write(topic, log_ns, data)
            w.write("/clock", ns, serialize(msg_types()[CLOCK](clock=ros_time(ns)), CLOCK))
            if k in drop:
                continue
            applied = sc.u[k - 1] if k > 0 else np.zeros(2)
            state = joint_state(ns, state_names, sc.q[k][perm_state], sc.dq[k][perm_state],
                                applied[perm_state])
            copies = 2 if k in duplicates else 1
            for copy in range(copies):
                if copy:
                    state = joint_state(ns, state_names, [9.0, 9.0], [9.0, 9.0], [9.0, 9.0])
                w.write(STATE_TOPIC, ns, state)
                if internals and copy == 0:
                    values = np.concatenate([sc.signal(g)[k][perm_int] for g in groups])
                    w.write(INTERNALS_TOPIC, ns, joint_state(ns, labels, values))
                if command in ("joint_state", "both"):
                    w.write(COMMAND_TOPIC, ns, joint_state(ns, J, effort=sc.u[k]))
                if command in ("array", "both"):
                    w.write(GROUP_COMMAND_TOPIC, ns, float_array(sc.u[k]))
            if with_diagnostics and k % 1000 == 500:
                w.write(DIAGNOSTICS_TOPIC, ns, diagnostics(ns, controller))
        for i in range(extra_state_msgs):
            ns = (sc.n + i) * T_NS
            w.write(STATE_TOPIC, ns, joint_state(ns, ["other_joint"], [1.0], [1.0], [1.0]))
        for topic, _, _, log_ns, data in pending:
            w.write(topic, log_ns, data)
    return path


# --------------------------------------------------------------------------- independent numpy

def expected_metrics(t: np.ndarray, e: np.ndarray, u: np.ndarray, s: np.ndarray | None,
                     dt: float, band: float = 0.01, s_band: float = 0.01) -> list[dict]:
    out = []
    for j in range(e.shape[1]):
        ej, uj = e[:, j], u[:, j]
        settle = math.inf
        for k in range(len(ej)):
            if all(abs(x) < band for x in ej[k:]):
                settle = t[k]
                break
        out.append({
            "rmse": math.sqrt(sum(x * x for x in ej) / len(ej)),
            "mae": sum(abs(x) for x in ej) / len(ej),
            "mte": max(abs(x) for x in ej),
            "rms_torque": math.sqrt(sum(x * x for x in uj) / len(uj)),
            "peak_torque": max(abs(x) for x in uj),
            "chattering": sum(abs(uj[i + 1] - uj[i]) for i in range(len(uj) - 1))
            / (len(uj) * dt),
            "settle_time": settle,
            "band_fraction": (sum(1 for x in s[:, j] if abs(x) < s_band) / len(ej)
                              if s is not None else math.nan),
        })
    return out


def assert_metrics(got: Sequence[JointMetrics], want: Sequence[dict]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want):
        for key, value in w.items():
            if math.isnan(value):
                assert math.isnan(getattr(g, key)), key
            else:
                assert getattr(g, key) == pytest.approx(value, rel=1e-9, abs=1e-12), key


def run_python(code: str, timeout: float = 300) -> None:
    """Runs ``code`` in a fresh interpreter from the repository root; fails on a non-zero exit."""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=timeout, cwd=ROOT)
    assert result.returncode == 0, result.stderr


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
