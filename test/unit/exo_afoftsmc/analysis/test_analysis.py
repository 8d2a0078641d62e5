"""analysis + report: synthetic run bags built from known arrays, checked against numpy.

Every expected value is computed here from the arrays the bag was built from (or by rosbags /
rclpy for the CDR decoder), never by the code under test.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest
import yaml

from exo_afoftsmc.analysis import runs as analysis

from exo_afoftsmc.bags.message_types import serialize, typestore
from exo_afoftsmc.bags.writer import BagWriter
from exo_afoftsmc.base.errors import BagError
from exo_afoftsmc.control.metrics import JointMetrics
from exo_afoftsmc.analysis.report import CSV_COLUMNS, write_report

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


def _t():
    return typestore().types


def _time(ns: int):
    return _t()["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def joint_state(stamp_ns: int, names: Sequence[str], position=(), velocity=(), effort=(),
                frame_id: str = "") -> bytes:
    t = _t()
    msg = t[JS](header=t["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=frame_id),
                name=list(names), position=np.asarray(position, dtype=float),
                velocity=np.asarray(velocity, dtype=float), effort=np.asarray(effort, dtype=float))
    return serialize(msg, JS)


def float_array(values) -> bytes:
    t = _t()
    msg = t[F64](layout=t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                 data=np.asarray(values, dtype=float))
    return serialize(msg, F64)


def diagnostics(stamp_ns: int, controller: str) -> bytes:
    t = _t()
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0, name="exo_controller: loop", message="listening", hardware_id="exo",
        values=[kv(key="controller_type", value=controller), kv(key="steps", value="1")])
    other = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0, name="exo_plant_sim: loop", message="ok", hardware_id="exo",
        values=[kv(key="controller_type", value="bogus")])
    msg = t[DIAG](header=t["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=""),
                  status=[other, status])
    return serialize(msg, DIAG)


def trajectory(names: Sequence[str], times: np.ndarray, q: np.ndarray, dq: np.ndarray,
               ddq: np.ndarray) -> bytes:
    t = _t()
    points = []
    for k, tk in enumerate(times):
        ns = int(round(tk * 1e9))
        dur = t["builtin_interfaces/msg/Duration"](sec=ns // 10**9, nanosec=ns % 10**9)
        points.append(t["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=q[k].astype(float), velocities=dq[k].astype(float),
            accelerations=ddq[k].astype(float), effort=np.empty(0), time_from_start=dur))
    msg = t[TRAJ](header=t["std_msgs/msg/Header"](stamp=_time(0), frame_id=""),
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
        w.add_topic(analysis.STATE_TOPIC, JS)
        if command in ("joint_state", "both"):
            w.add_topic(analysis.COMMAND_TOPIC, JS)
        if command in ("array", "both"):
            w.add_topic(analysis.GROUP_COMMAND_TOPIC, F64)
        if internals:
            w.add_topic(analysis.INTERNALS_TOPIC, JS)
        w.add_topic("/clock", CLOCK)
        if with_diagnostics:
            w.add_topic(analysis.DIAGNOSTICS_TOPIC, DIAG)
        if trajectory_msg is not None:
            w.add_topic(analysis.REFERENCE_TOPIC, TRAJ, "transient_local")
            w.write(analysis.REFERENCE_TOPIC, 0, trajectory_msg)
        for topic, msgtype, qos, _, _ in extra:
            w.add_topic(topic, msgtype, qos)
        pending = sorted(extra, key=lambda m: m[3])
        for k in range(sc.n):
            ns = k * T_NS
            while pending and pending[0][3] < ns:
                topic, _, _, log_ns, data = pending.pop(0)
                w.write(topic, log_ns, data)
            w.write("/clock", ns, serialize(_t()[CLOCK](clock=_time(ns)), CLOCK))
            if k in drop:
                continue
            applied = sc.u[k - 1] if k > 0 else np.zeros(2)
            state = joint_state(ns, state_names, sc.q[k][perm_state], sc.dq[k][perm_state],
                                applied[perm_state])
            copies = 2 if k in duplicates else 1
            for copy in range(copies):
                if copy:
                    state = joint_state(ns, state_names, [9.0, 9.0], [9.0, 9.0], [9.0, 9.0])
                w.write(analysis.STATE_TOPIC, ns, state)
                if internals and copy == 0:
                    values = np.concatenate([sc.signal(g)[k][perm_int] for g in groups])
                    w.write(analysis.INTERNALS_TOPIC, ns, joint_state(ns, labels, values))
                if command in ("joint_state", "both"):
                    w.write(analysis.COMMAND_TOPIC, ns, joint_state(ns, J, effort=sc.u[k]))
                if command in ("array", "both"):
                    w.write(analysis.GROUP_COMMAND_TOPIC, ns, float_array(sc.u[k]))
            if with_diagnostics and k % 1000 == 500:
                w.write(analysis.DIAGNOSTICS_TOPIC, ns, diagnostics(ns, controller))
        for i in range(extra_state_msgs):
            ns = (sc.n + i) * T_NS
            w.write(analysis.STATE_TOPIC, ns, joint_state(ns, ["other_joint"], [1.0], [1.0], [1.0]))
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


# --------------------------------------------------------------------------- load + metrics

@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario()


@pytest.fixture(scope="module")
def plain_bag(tmp_path_factory, scenario) -> Path:
    return write_run_bag(tmp_path_factory.mktemp("bags") / "afo", scenario,
                         custom_data={"case": "nominal"})


def test_arrays_come_back_as_written(plain_bag, scenario):
    run = analysis.load_run(plain_bag)
    assert run.joints == J
    assert run.controller == "afoftsmc"
    assert run.case == "nominal"
    assert run.steps == scenario.n
    assert run.dt == pytest.approx(DT)
    np.testing.assert_array_equal(run.stamp_ns, np.arange(scenario.n) * T_NS)
    np.testing.assert_allclose(run.t, scenario.t, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(run.q, scenario.q)
    np.testing.assert_array_equal(run.dq, scenario.dq)
    np.testing.assert_array_equal(run.q_d, scenario.q_d)
    np.testing.assert_array_equal(run.dq_d, scenario.dq_d)
    np.testing.assert_array_equal(run.u_cmd, scenario.u)
    np.testing.assert_array_equal(run.u_applied[:-1], scenario.u[:-1])
    assert np.isnan(run.u_applied[-1]).all()
    np.testing.assert_array_equal(run.s, scenario.s)
    np.testing.assert_array_equal(run.P, scenario.P)
    assert set(run.signals) == {"q_d", "dq_d", *AFOFTSMC_GROUPS}
    assert run.reference_source == "internals"
    assert run.counts["state_duplicates"] == 0 and run.counts["gaps"] == 0
    assert run.diagnostics["controller_type"] == "afoftsmc"


def test_metrics_equal_independent_computation(plain_bag, scenario):
    run = analysis.load_run(plain_bag)
    got = analysis.run_metrics(run, error_band=0.01, sliding_band=0.005)
    want = expected_metrics(scenario.t, scenario.e, scenario.u, scenario.s, DT, 0.01, 0.005)
    assert_metrics(got, want)
    assert 0.0 < got[0].settle_time < 1.0


def test_duplicates_and_gaps_are_counted_and_left_out(tmp_path, scenario):
    duplicates, drop = (10, 11, 500), (100, 700, 701, 702)
    bag = write_run_bag(tmp_path / "gappy", scenario, duplicates=duplicates, drop=drop)
    run = analysis.load_run(bag)
    assert run.counts["state_duplicates"] == len(duplicates)
    assert run.counts["command_duplicates"] == len(duplicates)
    assert run.counts["gaps"] == 2
    assert run.counts["missing_steps"] == len(drop)
    keep = np.setdiff1d(np.arange(scenario.n), drop)
    assert run.steps == keep.size
    np.testing.assert_array_equal(run.stamp_ns, keep * T_NS)
    np.testing.assert_array_equal(run.q, scenario.q[keep])
    assert any("duplicate" in w for w in run.warnings)
    assert any("gaps" in w for w in run.warnings)
    want = expected_metrics(scenario.t[keep], scenario.e[keep], scenario.u[keep],
                            scenario.s[keep], DT)
    got = analysis.run_metrics(run)
    for key in ("rmse", "mae", "mte", "rms_torque", "peak_torque", "band_fraction"):
        for g, w in zip(got, want):
            assert getattr(g, key) == pytest.approx(w[key], rel=1e-9)
    # Where a step is missing, u_applied has no state k+1 to read from.
    assert np.isnan(run.u_applied[np.flatnonzero(keep == 99)[0]]).all()


def test_joints_matched_by_name_when_bag_order_is_reversed(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "reversed", scenario, state_names=J[::-1],
                        internals_names=J[::-1])
    run = analysis.load_run(bag)
    assert run.joints == J
    np.testing.assert_array_equal(run.q, scenario.q)
    np.testing.assert_array_equal(run.q_d, scenario.q_d)
    np.testing.assert_array_equal(run.s, scenario.s)
    np.testing.assert_array_equal(run.u_applied[:-1], scenario.u[:-1])
    swapped = analysis.load_run(bag, joints=J[::-1])
    assert swapped.joints == J[::-1]
    np.testing.assert_array_equal(swapped.q, scenario.q[:, ::-1])
    np.testing.assert_array_equal(swapped.u_cmd, scenario.u[:, ::-1])
    assert_metrics(analysis.run_metrics(swapped),
                   expected_metrics(scenario.t, scenario.e[:, ::-1], scenario.u[:, ::-1],
                                    scenario.s[:, ::-1], DT))


def test_states_of_other_joints_are_skipped(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "foreign", scenario, extra_state_msgs=5)
    run = analysis.load_run(bag)
    assert run.counts["state_foreign"] == 5
    assert run.steps == scenario.n


def test_reference_from_trajectory_when_no_internals(tmp_path):
    sc = Scenario(n=1500)
    coef = np.array([[0.1, -0.2], [0.3, 0.5], [-0.4, 0.2], [0.2, -0.1], [0.0, 0.05],
                     [-0.01, 0.0]])  # a quintic per joint: the sampler reproduces it exactly
    powers = np.arange(6)

    def poly(t, d):
        c = coef.copy()
        for _ in range(d):
            c = (c * powers[:, None])[1:]
            c = np.vstack([c, np.zeros((6 - c.shape[0], 2))])
        return np.vander(np.atleast_1d(t), 6, increasing=True) @ c

    times = np.arange(0.0, 1.75, 0.05)
    sc.q_d = poly(sc.t, 0)
    sc.dq_d = poly(sc.t, 1)
    sc.e = sc.q_d - sc.q
    traj = trajectory(J[::-1], times, poly(times, 0)[:, ::-1], poly(times, 1)[:, ::-1],
                      poly(times, 2)[:, ::-1])
    bag = write_run_bag(tmp_path / "real_exo", sc, internals=False, with_diagnostics=False,
                        trajectory_msg=traj, custom_data={"controller": "CSMC"})
    run = analysis.load_run(bag)
    assert run.reference_source == "trajectory"
    assert run.controller == "csmc"
    assert run.s is None and run.P is None
    np.testing.assert_allclose(run.q_d, sc.q_d, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.dq_d, sc.dq_d, rtol=0, atol=1e-8)
    metrics = analysis.run_metrics(run)
    assert all(math.isnan(m.band_fraction) for m in metrics)
    want = expected_metrics(sc.t, sc.e, sc.u, None, DT)
    for g, w in zip(metrics, want):
        assert g.rmse == pytest.approx(w["rmse"], rel=1e-8)
        assert g.mte == pytest.approx(w["mte"], rel=1e-8)


def test_trajectory_shorter_than_run_leaves_steps_out(tmp_path):
    sc = Scenario(n=1200)
    times = np.arange(0.0, 1.0001, 0.1)
    zeros = np.zeros((times.size, 2))
    traj = trajectory(J, times, zeros + 0.1, zeros, zeros)
    bag = write_run_bag(tmp_path / "short_ref", sc, internals=False, trajectory_msg=traj)
    run = analysis.load_run(bag)
    # The sampler covers [0, 1.0 - dt]: stamps 0 .. 999 ms.
    assert run.steps == 1000
    assert run.counts["no_reference"] == 200
    np.testing.assert_allclose(run.q_d, 0.1, atol=1e-12)


def test_float64_array_commands_are_matched_to_states(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "array_cmd", scenario, command="array")
    run = analysis.load_run(bag)
    assert run.command_source == analysis.GROUP_COMMAND_TOPIC
    np.testing.assert_array_equal(run.u_cmd, scenario.u)
    assert run.joints == J  # from the internals' u group


def test_run_yaml_sidecar_overrides_custom_data(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "meta", scenario, controller="csmc",
                        custom_data={"case": "nominal", "seed": "3"})
    (bag / "run.yaml").write_text(yaml.safe_dump({"case": {"name": "mismatch"}, "memory": 100}))
    run = analysis.load_run(bag)
    assert run.case == "mismatch"
    assert run.metadata["seed"] == "3" and run.metadata["memory"] == 100
    assert run.controller == "csmc"


# --------------------------------------------------------------------------- errors

def test_missing_joint_states_is_an_error(tmp_path):
    with BagWriter(tmp_path / "no_states") as w:
        w.add_topic(analysis.COMMAND_TOPIC, JS)
        w.write(analysis.COMMAND_TOPIC, 0, joint_state(0, J, effort=[1.0, 2.0]))
    with pytest.raises(BagError, match="/joint_states") as info:
        analysis.load_run(tmp_path / "no_states")
    assert "no_states" in str(info.value)


def test_missing_commands_is_an_error(tmp_path):
    with BagWriter(tmp_path / "no_cmd") as w:
        w.add_topic(analysis.STATE_TOPIC, JS)
        w.add_topic(analysis.COMMAND_TOPIC, JS)
        for k in range(3):
            w.write(analysis.STATE_TOPIC, k * T_NS, joint_state(k * T_NS, J, [0, 0], [0, 0]))
    with pytest.raises(BagError, match="no effort commands"):
        analysis.load_run(tmp_path / "no_cmd")


def test_no_reference_is_an_error(tmp_path):
    sc = Scenario(n=50)
    bag = write_run_bag(tmp_path / "no_ref", sc, internals=False)
    with pytest.raises(BagError, match="reference"):
        analysis.load_run(bag)


def test_not_a_bag_and_missing_path(tmp_path):
    (tmp_path / "plain").mkdir()
    with pytest.raises(BagError, match="not a rosbag2"):
        analysis.load_run(tmp_path / "plain")
    with pytest.raises(BagError, match="no such bag"):
        analysis.load_run(tmp_path / "absent")


def test_joints_absent_from_states_is_an_error(plain_bag):
    with pytest.raises(BagError, match="ankle"):
        analysis.load_run(plain_bag, joints=["ankle", "hip_flexion_r"])


def test_wrong_state_type_is_an_error(tmp_path):
    with BagWriter(tmp_path / "wrong_type") as w:
        w.add_topic(analysis.STATE_TOPIC, F64)
        w.write(analysis.STATE_TOPIC, 0, float_array([1.0]))
    with pytest.raises(BagError, match="expected sensor_msgs/msg/JointState"):
        analysis.load_run(tmp_path / "wrong_type")


# --------------------------------------------------------------------------- CDR decoder

def _random_message(rng: np.random.Generator, names: list[str], frame: str,
                    lengths: tuple[int, int, int]):
    t = _t()
    sec = int(rng.integers(-2**31, 2**31))
    nsec = int(rng.integers(0, 10**9))
    arrays = [rng.normal(0, 10, n) * 10.0 ** rng.integers(-300, 300, n) for n in lengths]
    return t[JS](header=t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame),
        name=names, position=arrays[0], velocity=arrays[1], effort=arrays[2])


def _random_layouts(rng: np.random.Generator, count: int) -> list[tuple]:
    alphabet = list("abcdefghijklmnopqrstuvwxyz_/0123456789") + ["é", "ß", "→"]
    layouts = []
    for _ in range(count):
        names = ["".join(rng.choice(alphabet, int(rng.integers(0, 13))))
                 for _ in range(int(rng.integers(0, 6)))]
        frame = "".join(rng.choice(alphabet, int(rng.integers(0, 10))))
        lengths = tuple(int(rng.choice([len(names), 0, int(rng.integers(0, 7))]))
                        for _ in range(3))
        layouts.append((names, frame, lengths))
    return layouts


def _check_decoded(blocks, expected: Sequence) -> None:
    seen = np.zeros(len(expected), dtype=bool)
    for block in blocks:
        for row, i in enumerate(block.index):
            msg = expected[i]
            assert not seen[i]
            seen[i] = True
            assert block.names == tuple(msg.name)
            assert block.stamp_ns[row] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            for field in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(block, field)[row], getattr(msg, field))
    assert seen.all()


def test_decoder_equals_rosbags_on_random_joint_states():
    rng = np.random.default_rng(7)
    layouts = _random_layouts(rng, 40)
    store = typestore()
    payloads, expected = [], []
    for _ in range(600):
        names, frame, lengths = layouts[int(rng.integers(len(layouts)))]
        msg = _random_message(rng, names, frame, lengths)
        little = bool(rng.random() < 0.85)
        data = bytes(store.serialize_cdr(msg, JS, little_endian=little))
        payloads.append(data)
        expected.append(store.deserialize_cdr(data, JS))
    blocks = analysis.decode_joint_states(payloads)
    _check_decoded(blocks, expected)
    assert len(blocks) < len(payloads) / 4  # layouts were grouped, not decoded one by one


def test_decoder_ignores_padding_and_trailing_bytes():
    rng = np.random.default_rng(11)
    store = typestore()
    payloads, expected = [], []
    for names, frame, lengths in _random_layouts(rng, 12):
        msg = _random_message(rng, names, frame, lengths)
        clean = bytearray(store.serialize_cdr(msg, JS))
        reference = store.deserialize_cdr(bytes(clean), JS)
        for i in range(2, len(clean)):
            if clean[i] != 0:
                continue
            probe = bytearray(clean)
            probe[i] = 0xA5
            try:
                changed = store.deserialize_cdr(bytes(probe), JS)
            except Exception:
                continue
            if (changed.name == reference.name and changed.header.frame_id == reference.header.frame_id
                    and all(np.array_equal(getattr(changed, f), getattr(reference, f))
                            for f in ("position", "velocity", "effort"))
                    and changed.header.stamp == reference.header.stamp):
                clean[i] = int(rng.integers(1, 256))
        for extra in (0, 3, 8):
            payloads.append(bytes(clean) + bytes(rng.integers(0, 256, extra, dtype=np.uint8)))
            expected.append(reference)
    _check_decoded(analysis.decode_joint_states(payloads), expected)


def test_decoder_equals_rclpy_serialisation():
    import rclpy.serialization as serialization      # the ROS install must work: no skip
    import sensor_msgs.msg as sensor_msgs
    rng = np.random.default_rng(5)
    payloads, expected = [], []
    for names, frame, lengths in _random_layouts(rng, 30):
        msg = sensor_msgs.JointState()
        msg.header.stamp.sec = int(rng.integers(0, 2**31))
        msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
        msg.header.frame_id = frame
        msg.name = names
        msg.position, msg.velocity, msg.effort = (rng.normal(0, 1, n).tolist() for n in lengths)
        payloads.append(bytes(serialization.serialize_message(msg)))
        expected.append(msg)
    for block in analysis.decode_joint_states(payloads):
        for row, i in enumerate(block.index):
            msg = expected[i]
            assert block.names == tuple(msg.name)
            assert block.stamp_ns[row] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            for field in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(block, field)[row],
                                              np.asarray(getattr(msg, field)))


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00\x01", b"\x00\x07\x00\x00" + bytes(40),
                                  joint_state(0, J, [1.0, 2.0])[:-9]])
def test_decoder_rejects_malformed_bytes(data):
    with pytest.raises(BagError, match="message 0"):
        analysis.decode_joint_states([data], "/joint_states")


# --------------------------------------------------------------------------- report + figures

@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, scenario, plain_bag):
    other = write_run_bag(tmp_path_factory.mktemp("bags2") / "csmc", scenario,
                          controller="csmc", custom_data={"case": "nominal"})
    return [analysis.load_run(plain_bag), analysis.load_run(other)]


def test_report_files_header_and_rows(tmp_path, two_runs, scenario):
    metrics = [analysis.run_metrics(r) for r in two_runs]
    paths = write_report(two_runs, metrics, tmp_path / "rep", "Synthetic")
    assert set(paths) == {"report", "csv"}
    with open(paths["csv"], newline="") as handle:
        rows = list(csv.reader(handle))
    header = ["controller", "case", "joint", "rmse", "mae", "mte", "rms_torque", "peak_torque",
              "chattering", "settle_time", "band_fraction", "steps", "bag"]
    assert rows[0][:len(header)] == header
    assert list(CSV_COLUMNS[:len(header)]) == header
    assert len(rows) == 1 + 2 * len(J)
    want = expected_metrics(scenario.t, scenario.e, scenario.u, scenario.s, DT)
    for row, (controller, j) in zip(rows[1:], [("afoftsmc", 0), ("afoftsmc", 1), ("csmc", 0),
                                               ("csmc", 1)]):
        record = dict(zip(rows[0], row))
        assert record["controller"] == controller and record["case"] == "nominal"
        assert record["joint"] == J[j]
        assert int(record["steps"]) == scenario.n
        for key, value in want[j].items():
            assert float(record[key]) == pytest.approx(value, rel=1e-12), key
    text = paths["report"].read_text()
    assert text.startswith("# Synthetic")
    assert "Table 1" in text
    assert "0.0056" in text and "0.0075" in text  # the paper's AFOFTSMC RMSE beside ours
    assert "0.0370 †" in text and "impossible" in text  # FTSMC hip MAE flagged
    assert "Side by side" in text
    assert "No figures drawn." in text


def test_report_rejects_mismatched_metrics(tmp_path, two_runs):
    from exo_afoftsmc.base.errors import InputError
    with pytest.raises(InputError):
        write_report(two_runs, [analysis.run_metrics(two_runs[0])], tmp_path, "x")


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_figures_are_non_empty_pngs(tmp_path, two_runs):
    files = analysis.write_figures(two_runs, tmp_path / "figs")
    names = {p.name for p in files}
    assert names == set(analysis.FIGURE_FILES.values())
    for path in files:
        width, height = _png_size(path)
        assert width > 300 and height > 300
        assert path.stat().st_size > 10_000
    paths = write_report(two_runs, [analysis.run_metrics(r) for r in two_runs], tmp_path / "figs",
                         "x", figures=files)
    text = paths["report"].read_text()
    for name in names:
        assert f"]({name})" in text


def test_no_gain_figure_without_afoftsmc(tmp_path, two_runs):
    files = analysis.write_figures(two_runs[1:], tmp_path)
    assert analysis.FIGURE_FILES["adaptive_gain"] not in {p.name for p in files}
    assert analysis.FIGURE_FILES["sliding"] in {p.name for p in files}


def test_envelope_keeps_extremes():
    t = np.arange(100_000) * 1e-3
    y = np.sin(t) + (np.arange(t.size) == 54_321) * 5.0
    tp, yp = analysis._envelope(t, y, buckets=500)
    assert tp.size <= 2 * 500 + 200
    assert yp.max() == y.max() and yp.min() == y.min()
    assert np.all(np.diff(tp) >= 0)


def test_analysis_runs_without_rclpy(plain_bag, tmp_path):
    import subprocess
    import sys
    code = ("import sys\n"
            "from exo_afoftsmc.analysis import analyze, report, runs as analysis\n"
            f"run = analysis.load_run({str(plain_bag)!r})\n"
            f"analysis.write_figures([run], {str(tmp_path)!r})\n"
            "report.write_report([run], [analysis.run_metrics(run)], "
            f"{str(tmp_path)!r}, 'x')\n"
            "assert not [m for m in sys.modules if m.split('.')[0] == 'rclpy'], 'rclpy imported'\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300, cwd=Path(__file__).resolve().parents[4])
    assert result.returncode == 0, result.stderr
