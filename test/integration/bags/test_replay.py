"""``exo_replay`` against a bag made by the real loop, over real DDS.

The controller check must reproduce the recorded commands exactly with the recorded gains
and must report a difference with other gains; playback must deliver every selected message
byte for byte and in order, on the remapped name when asked, once per loop. Only the rate
test looks at wall-clock time, with loose bounds.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from exo_afoftsmc.bags.reader import bag_info, read_messages, read_raw
from helpers import (REPO_ROOT, domain_id_for, read_log, ros_env, spawn, stop, test_node,
                     wait_until)

STATES = "/joint_states"
DURATION_S = 0.5
STEPS = 500
RUN_TIMEOUT_S = 300
SAMPLE_DIR = REPO_ROOT / "bags" / "sample"


def replay_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "exo_afoftsmc.bags.replay", *args]


def run_replay(domain: int, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(replay_cmd(*args), env=ros_env(domain), capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S, cwd=str(REPO_ROOT))


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """A 0.5 s CSMC run of the real nodes, recorded."""
    out = tmp_path_factory.mktemp("replay_run")
    domain = domain_id_for("replay-bag")
    cmd = [sys.executable, "-m", "exo_afoftsmc.studies.experiment", "--controller", "csmc",
           "--case", "nominal", "--duration", str(DURATION_S), "--output", str(out),
           "--domain-id", str(domain), "--no-report"]
    proc = subprocess.run(cmd, env=ros_env(domain), capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    path = out / "csmc_nominal"
    assert (path / "run.yaml").is_file()
    return path


def raw(bag_path: Path, topic: str = STATES) -> list[bytes]:
    return [m.data for m in read_raw(bag_path, [topic])]


def log_times(bag_path: Path, topic: str = STATES) -> list[int]:
    """Log times [ns] of ``topic`` relative to the bag's start."""
    start = bag_info(bag_path)["start_ns"]
    return [m.t_ns - start for m in read_raw(bag_path, [topic])]


def half_window(bag_path: Path) -> tuple[str, list[bytes]]:
    """A ``--duration`` ending at the middle distinct log time (log times are the recorder's
    clock, which may run in bursts), and the states it selects."""
    times = log_times(bag_path)
    distinct = sorted(set(times))
    assert len(distinct) > 1, "all states logged at one instant"
    duration_ns = distinct[len(distinct) // 2]
    once = [m.data for m, t in zip(read_raw(bag_path, [STATES]), times) if t < duration_ns]
    assert 0 < len(once) < len(times)
    return f"{duration_ns * 1e-9:.9f}", once


# ------------------------------------------------------------------ controller check

def max_delta(text: str) -> float:
    match = re.search(r"^(?:PASS|FAIL): max \|Δu\| = ([0-9.e+-]+) N·m", text, re.MULTILINE)
    assert match, text
    return float(match.group(1))


def test_check_controller_passes_on_its_own_run(bag, ros_domain):
    proc = run_replay(ros_domain, str(bag), "--check-controller", "--domain-id", str(ros_domain))
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    assert re.search(rf"^  steps compared: {STEPS}$", proc.stdout, re.MULTILINE), text
    assert re.search(r"^PASS", proc.stdout, re.MULTILINE), text
    assert max_delta(proc.stdout) <= 1e-6
    for joint in ("hip_flexion_r", "knee_flexion_r"):
        assert re.search(rf"{joint}: max \|Δu\| = .* at stamp .* RMS Δu = ", proc.stdout), text


def test_check_controller_fails_with_another_gain(bag, ros_domain):
    proc = run_replay(ros_domain, str(bag), "--check-controller", "--domain-id", str(ros_domain),
                      "--controller-param", "csmc.q_c:=80.0")
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    assert re.search(r"^FAIL", proc.stdout, re.MULTILINE), text
    assert re.search(rf"^  steps compared: {STEPS}$", proc.stdout, re.MULTILINE), text
    assert max_delta(proc.stdout) > 1e-3


def test_check_controller_tolerance_decides(bag, ros_domain):
    """The same difference passes under a tolerance above it."""
    proc = run_replay(ros_domain, str(bag), "--check-controller", "--domain-id", str(ros_domain),
                      "--controller-param", "csmc.q_c:=80.0", "--tolerance", "1000")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert max_delta(proc.stdout) > 1e-3


def test_check_controller_needs_to_know_the_controller(bag, tmp_path, ros_domain):
    copy = tmp_path / "no_run_info"
    shutil.copytree(bag, copy)
    (copy / "run.yaml").unlink()
    proc = run_replay(ros_domain, str(copy), "--check-controller", "--domain-id", str(ros_domain))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "run.yaml" in proc.stderr and "--controller" in proc.stderr
    assert "Traceback" not in proc.stderr
    named = run_replay(ros_domain, str(copy), "--check-controller", "--controller", "csmc",
                       "--domain-id", str(ros_domain))
    assert named.returncode == 0, named.stdout + named.stderr
    assert "PASS" in named.stdout


def test_check_controller_reports_a_refused_parameter(bag, ros_domain):
    proc = run_replay(ros_domain, str(bag), "--check-controller", "--domain-id", str(ros_domain),
                      "--controller-param", "csmc.bogus:=1.0")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "csmc.bogus" in proc.stderr and "Traceback" not in proc.stderr


def _children(pid: int, needle: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and needle in cmdline:
            found.append(int(entry.name))
    return found


def test_check_controller_interrupted_leaves_no_controller(bag, tmp_path, ros_domain):
    proc = spawn(replay_cmd(str(bag), "--check-controller", "--domain-id", str(ros_domain)),
                 ros_env(ros_domain), tmp_path / "replay.log")
    children: list[int] = []

    def controller_started() -> bool:
        children.extend(_children(proc.pid, "exo_afoftsmc.controller.node"))
        return bool(children)

    try:
        wait_until(controller_started, 60, "the controller process", proc)
        code = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 130, read_log(proc)
    assert "interrupted" in read_log(proc)
    wait_until(lambda: not Path(f"/proc/{children[0]}").exists(), 10, "the controller to be gone")


SAMPLE_BAGS = sorted(p.parent for p in SAMPLE_DIR.glob("*/metadata.yaml"))


@pytest.mark.skipif(not SAMPLE_BAGS, reason="no sample bag under bags/sample/")
@pytest.mark.parametrize("sample", SAMPLE_BAGS or [None], ids=lambda p: p.name if p else "none")
def test_check_controller_on_the_committed_samples(sample, ros_domain):
    proc = run_replay(ros_domain, str(sample), "--check-controller", "--domain-id", str(ros_domain))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"^PASS", proc.stdout, re.MULTILINE), proc.stdout
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec)
              for _, m in read_messages(sample, [STATES])}
    assert re.search(rf"^  steps compared: {len(stamps)}$", proc.stdout, re.MULTILINE), proc.stdout


# ------------------------------------------------------------------ playback

class Listener:
    """Raw reliable keep-all subscriptions of the test process on some topics."""

    def __init__(self, node, topics: dict[str, type]) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self.received: dict[str, list[bytes]] = {t: [] for t in topics}
        self.times: dict[str, list[float]] = {t: [] for t in topics}
        for topic, msg_type in topics.items():
            node.create_subscription(msg_type, topic, self._callback(topic), qos, raw=True)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

    def _callback(self, topic: str):
        def on_message(data: bytes) -> None:
            self.received[topic].append(data)
            self.times[topic].append(time.monotonic())
        return on_message

    def spin_while(self, condition, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while condition():
            assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
            self.executor.spin_once(timeout_sec=0.02)

    def play(self, proc: subprocess.Popen, expected: dict[str, int]) -> int:
        """Spins until the replay exits and every expected message is in; returns its code."""
        self.spin_while(lambda: proc.poll() is None, RUN_TIMEOUT_S, "the replay to end")
        try:
            self.spin_while(lambda: any(len(self.received[t]) < n for t, n in expected.items()),
                            10, f"{expected} messages")
        except AssertionError as exc:
            got = {t: len(v) for t, v in self.received.items()}
            raise AssertionError(f"{exc} (got {got}); replay exited {proc.returncode}:\n"
                                 f"{read_log(proc)}") from None
        settle = time.monotonic() + 0.3
        self.spin_while(lambda: time.monotonic() < settle, 5, "late extra messages")
        return proc.returncode

    def close(self) -> None:
        self.executor.shutdown()


def _joint_state():
    from sensor_msgs.msg import JointState
    return JointState


def test_fast_playback_delivers_every_message_byte_identical_in_order(bag, tmp_path, ros_domain):
    expected = raw(bag)
    with test_node("replay_listener", ros_domain) as node:
        listener = Listener(node, {STATES: _joint_state()})
        proc = spawn(replay_cmd(str(bag), "--topics", STATES, "--fast", "--wait-subscribers", "1",
                                "--domain-id", str(ros_domain)),
                     ros_env(ros_domain), tmp_path / "replay.log")
        try:
            code = listener.play(proc, {STATES: len(expected)})
        finally:
            listener.close()
    log = read_log(proc)
    assert code == 0, log
    assert len(expected) == STEPS
    assert listener.received[STATES] == expected
    assert re.search(rf"^  {STATES}: {STEPS}$", log, re.MULTILINE), log
    assert "max lag: n/a" in log


def test_paced_playback_at_double_rate(bag, tmp_path, ros_domain):
    expected = raw(bag)
    with test_node("replay_listener", ros_domain) as node:
        listener = Listener(node, {STATES: _joint_state()})
        proc = spawn(replay_cmd(str(bag), "--topics", STATES, "--rate", "2.0",
                                "--wait-subscribers", "1", "--domain-id", str(ros_domain)),
                     ros_env(ros_domain), tmp_path / "replay.log")
        try:
            code = listener.play(proc, {STATES: len(expected)})
        finally:
            listener.close()
    log = read_log(proc)
    assert code == 0, log
    assert listener.received[STATES] == expected
    wall = float(re.search(r"in ([0-9.]+) s wall", log).group(1))
    assert 0.2 < wall < 5.0, log
    assert "at rate 2:" in log
    times = listener.times[STATES]
    assert times[-1] - times[0] < 5.0
    assert re.search(r"max lag: [0-9.]+ ms", log), log


def test_remap_publishes_on_the_new_name(bag, tmp_path, ros_domain):
    expected = raw(bag)
    with test_node("replay_listener", ros_domain) as node:
        listener = Listener(node, {"/replayed": _joint_state(), STATES: _joint_state()})
        proc = spawn(replay_cmd(str(bag), "--topics", STATES, "--remap", f"{STATES}:=/replayed",
                                "--fast", "--wait-subscribers", "1",
                                "--domain-id", str(ros_domain)),
                     ros_env(ros_domain), tmp_path / "replay.log")
        try:
            code = listener.play(proc, {"/replayed": len(expected)})
        finally:
            listener.close()
    log = read_log(proc)
    assert code == 0, log
    assert listener.received["/replayed"] == expected
    assert listener.received[STATES] == []
    assert f"{STATES} -> /replayed: {STEPS}" in log


def test_loop_plays_the_window_the_given_number_of_times(bag, tmp_path, ros_domain):
    duration, once = half_window(bag)
    with test_node("replay_listener", ros_domain) as node:
        listener = Listener(node, {STATES: _joint_state()})
        proc = spawn(replay_cmd(str(bag), "--topics", STATES, "--loop", "2", "--duration", duration,
                                "--fast", "--wait-subscribers", "1",
                                "--domain-id", str(ros_domain)),
                     ros_env(ros_domain), tmp_path / "replay.log")
        try:
            code = listener.play(proc, {STATES: 2 * len(once)})
        finally:
            listener.close()
    log = read_log(proc)
    assert code == 0, log
    assert listener.received[STATES] == once + once
    assert "2 loop(s)" in log


def test_endless_loop_stops_cleanly_on_sigint(bag, tmp_path, ros_domain):
    duration, once = half_window(bag)
    with test_node("replay_listener", ros_domain) as node:
        listener = Listener(node, {STATES: _joint_state()})
        proc = spawn(replay_cmd(str(bag), "--topics", STATES, "--loop", "--duration", duration,
                                "--wait-subscribers", "1", "--domain-id", str(ros_domain)),
                     ros_env(ros_domain), tmp_path / "replay.log")
        try:
            listener.spin_while(lambda: len(listener.received[STATES]) < 3 * len(once), 60,
                                "three loops")
            code = stop(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            listener.close()
    log = read_log(proc)
    assert code == 0, log
    assert "interrupted after" in log
    assert listener.received[STATES][:3 * len(once)] == once * 3


def test_clock_from_bag_times(bag, tmp_path, ros_domain):
    from rosgraph_msgs.msg import Clock
    from rclpy.serialization import deserialize_message

    log_times = sorted({m.t_ns for m in read_raw(bag, [STATES])})
    with test_node("replay_listener", ros_domain) as node:
        listener = Listener(node, {"/clock": Clock, STATES: _joint_state()})
        proc = spawn(replay_cmd(str(bag), "--topics", STATES, "--clock", "--fast",
                                "--wait-subscribers", "1", "--domain-id", str(ros_domain)),
                     ros_env(ros_domain), tmp_path / "replay.log")
        try:
            code = listener.play(proc, {"/clock": len(log_times), STATES: STEPS})
        finally:
            listener.close()
    assert code == 0, read_log(proc)
    clocks = [deserialize_message(d, Clock).clock for d in listener.received["/clock"]]
    assert [c.sec * 10**9 + c.nanosec for c in clocks] == log_times


@pytest.mark.parametrize("args,named", [
    (["{missing}"], "no such bag"),
    (["{bag}", "--topics", "/nope"], "/nope"),
    (["{bag}", "--remap", "/joint_states=/x"], "FROM:=TO"),
    (["{bag}", "--remap", "/nope:=/x"], "/nope"),
    (["{bag}", "--remap", "/joint_states:=/bad//name"], "/bad//name"),
    (["{bag}", "--rate", "0"], "--rate"),
    (["{bag}", "--rate", "2", "--fast"], "--fast"),
    (["{bag}", "--start", "100"], "--start"),
    (["{bag}", "--loop", "0"], "--loop"),
    (["{bag}", "--topics", "/clock", "--clock"], "--clock"),
    (["{bag}", "--check-controller", "--remap", "/a:=/b"], "--remap"),
    (["{bag}", "--tolerance", "1"], "--tolerance"),
    (["{bag}", "--check-controller", "--controller-param", "csmc.q_c=80"], "NAME:=VALUE"),
    (["{bag}", "--check-controller", "--params-file", "{missing}.yaml"], "no such parameter file"),
])
def test_bad_input_exits_2_with_one_line(bag, tmp_path, ros_domain, args, named):
    values = {"bag": str(bag), "missing": str(tmp_path / "missing")}
    proc = run_replay(ros_domain, *[a.format(**values) for a in args],
                      "--domain-id", str(ros_domain))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert named in lines[0] and lines[0].startswith("exo_replay: ")
    assert proc.stdout == ""
