"""Helpers for launch-free integration tests: isolated ROS environments and node processes.

Each test runs its processes in its own ``ROS_DOMAIN_ID`` (see :func:`domain_id_for`) with
discovery limited to localhost, so tests can run in parallel. Nothing here waits on
wall-clock assumptions: every wait is for a condition, bounded by a generous timeout.
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
import uuid
import zlib
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from exo_afoftsmc.studies.experiment import with_fastdds_profiles

REPO_ROOT = Path(__file__).resolve().parents[2]
DOMAIN_RANGE = (100, 199)
STARTUP_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 60.0


def domain_id_for(name: str) -> int:
    """A ROS domain id in [100, 199] from ``name`` (e.g. the test's node id) and this process.

    The process id is mixed in so that two sessions running the same test at once do not
    share a graph.
    """
    low, high = DOMAIN_RANGE
    return low + zlib.crc32(f"{name}@{os.getpid()}".encode()) % (high - low + 1)


def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    """The current environment set up for an isolated ROS 2 graph and this repository."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
        RCUTILS_COLORIZED_OUTPUT="0",
        RCUTILS_LOGGING_BUFFERED_STREAM="0",
        PYTHONPATH=os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH")) if p),
    )
    env.update(extra)
    return with_fastdds_profiles(env)


class Crosstalk(AssertionError):
    """Messages from processes outside the test reached it (another run shares the domain)."""


def unique_token() -> str:
    """A short random token usable in ROS names (node names, markers in messages)."""
    return uuid.uuid4().hex[:10]


def python_main(module: str, *args: str) -> list[str]:
    """Command running ``module.main()`` with this interpreter (no console script needed)."""
    return [sys.executable, "-c", f"from {module} import main; main()", *args]


def spawn(cmd: Sequence[str], env: dict[str, str], log_path: str | Path) -> subprocess.Popen:
    """Starts ``cmd`` with stdout and stderr going to ``log_path`` (kept as ``proc.log_path``)."""
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(list(cmd), env=env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, cwd=str(REPO_ROOT),
                                start_new_session=True)
    proc.log_path = log_path  # type: ignore[attr-defined]
    return proc


def read_log(path_or_proc: str | Path | subprocess.Popen) -> str:
    """The text logged so far by a process from :func:`spawn` (or any log file)."""
    path = Path(getattr(path_or_proc, "log_path", path_or_proc))
    return path.read_text(errors="replace") if path.exists() else ""


def wait_until(condition: Callable[[], bool], timeout: float, what: str,
               proc: subprocess.Popen | None = None, poll_s: float = 0.05) -> None:
    """Waits for ``condition()``; fails on timeout, or early if ``proc`` exits meanwhile."""
    deadline = time.monotonic() + timeout
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited ({proc.returncode}) while waiting for {what}:"
                                 f"\n{read_log(proc)[-4000:]}")
        if time.monotonic() > deadline:
            tail = read_log(proc)[-4000:] if proc is not None else ""
            raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{tail}")
        time.sleep(poll_s)


def wait_for_line(path_or_proc: str | Path | subprocess.Popen, pattern: str,
                  timeout: float = STARTUP_TIMEOUT_S) -> re.Match[str]:
    """Waits until the log holds a line matching the regex ``pattern``; returns the match."""
    regex = re.compile(pattern, re.MULTILINE)
    proc = path_or_proc if isinstance(path_or_proc, subprocess.Popen) else None
    found: list[re.Match[str]] = []

    def matched() -> bool:
        match = regex.search(read_log(path_or_proc))
        if match:
            found.append(match)
        return match is not None

    wait_until(matched, timeout, f"a log line matching {pattern!r}", proc)
    return found[0]


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT,
         timeout: float = STOP_TIMEOUT_S) -> int:
    """Sends ``sig`` and waits for the exit code; kills the process and fails on timeout."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError(f"process ignored signal {sig} for {timeout} s:\n"
                             f"{read_log(proc)[-4000:]}") from None


@contextlib.contextmanager
def running(cmd: Sequence[str], env: dict[str, str], log_path: str | Path,
            ) -> Iterator[subprocess.Popen]:
    """:func:`spawn` as a context manager that never leaves the process behind."""
    proc = spawn(cmd, env, log_path)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def test_node(name: str, domain_id: int) -> Iterator[object]:
    """An rclpy node of the test process in its own context on ``domain_id``."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node(name, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


test_node.__test__ = False  # type: ignore[attr-defined]


@contextlib.contextmanager
def node_in_process(factory: Callable[[], object], domain_id: int, args: Sequence[str]) -> Iterator[object]:
    """A node class of the project built in this process, in its own context whose
    arguments are ``args`` (e.g. ``["--ros-args", "--params-file", F]``). The real-time
    options are turned off: they would apply to the test runner's own thread."""
    import rclpy
    import rclpy.node
    from rclpy.context import Context

    context = Context()
    in_process = ["-p", "thread_priority:=0", "-p", "lock_memory:=false", "-p", "gc:=default"]
    rclpy.init(context=context, domain_id=domain_id, args=["test", *args, *in_process])
    original = rclpy.node.Node.__init__

    def in_context(self, name, **kw):
        original(self, name, context=context, **kw)

    rclpy.node.Node.__init__ = in_context
    try:
        node = factory()
    finally:
        rclpy.node.Node.__init__ = original
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def wait_for_subscriber(node, publisher, node_name: str,
                        timeout: float = STARTUP_TIMEOUT_S) -> None:
    """Waits until ``node_name`` subscribes to the publisher's topic and every subscription
    the graph shows on it is matched to ``publisher`` (so nothing published is missed)."""
    topic = publisher.topic_name

    def matched() -> bool:
        infos = node.get_subscriptions_info_by_topic(topic)
        ours = any(info.node_name == node_name.lstrip("/").split("/")[-1] for info in infos)
        return ours and publisher.get_subscription_count() >= len(infos)

    wait_until(matched, timeout, f"{node_name} to subscribe to {topic}")


def call_service(node, srv_type, name: str, request=None, timeout: float = STARTUP_TIMEOUT_S):
    """Calls a service from ``node`` (waiting for it to appear) and returns the response."""
    from rclpy.executors import SingleThreadedExecutor

    client = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f"service {name} did not appear within {timeout} s")
        future = client.call_async(request if request is not None else srv_type.Request())
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        try:
            executor.spin_until_future_complete(future, timeout_sec=timeout)
        finally:
            executor.remove_node(node)
            executor.shutdown()
        if not future.done():
            raise AssertionError(f"service {name} did not answer within {timeout} s")
        return future.result()
    finally:
        node.destroy_client(client)


def call_spinning(node, spin_until, srv_type, name: str, request):
    """Calls a service from ``node`` whose executor ``spin_until(condition, timeout, what)``
    spins (for nodes that already belong to an executor)."""
    client = node.create_client(srv_type, name)
    spin_until(client.service_is_ready, STARTUP_TIMEOUT_S, f"service {name}")
    future = client.call_async(request)
    spin_until(future.done, STARTUP_TIMEOUT_S, f"the answer of {name}")
    node.destroy_client(client)
    return future.result()


def read_bag(path: str | Path) -> dict[str, list[object]]:
    """Messages of a bag per topic, as ``(BagMessage, message object)`` pairs."""
    from exo_afoftsmc.bags.reader import read_messages

    by_topic: dict[str, list[object]] = {}
    for message, decoded in read_messages(path):
        by_topic.setdefault(message.topic, []).append((message, decoded))
    return by_topic


def run_experiment(out: str | Path, controller: str, case: str, domain: int,
                   *extra: str) -> subprocess.CompletedProcess:
    """``exo_experiment`` for one controller and case, recording into ``out`` (no report)."""
    cmd = [sys.executable, "-m", "exo_afoftsmc.studies.experiment", "--controller", controller,
           "--case", case, "--output", str(out), "--domain-id", str(domain), "--no-report", *extra]
    return subprocess.run(cmd, env=ros_env(domain), capture_output=True, text=True, timeout=600)


#: the controller's final zero torque on stopping is sent this many times (controller_node)
FINAL_SENDS = 3


def step_commands(bag, steps: int, topic: str = "/exo_controller/effort_command") -> list:
    """The recorded commands of the ``steps`` loop steps; checks that what follows them is
    only the controller's final zero torque on stopping, answering the last state again."""
    msgs = bag[topic]
    final = msgs[steps:]
    assert len(final) == FINAL_SENDS, f"{len(final)} commands after step {steps} on {topic}"
    assert all(list(m.effort) == [0.0] * len(m.effort) for _, m in final)
    assert set(stamps(final).tolist()) == {int(stamps(msgs[steps - 1:steps])[0])}
    return msgs[:steps]


def stamps(msgs) -> np.ndarray:
    """Header stamps [ns] of ``(BagMessage, msg)`` pairs from :func:`read_bag`."""
    return np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs])


def by_name(msgs, field: str, names: Sequence[str]) -> np.ndarray:
    """Column ``field`` of JointState messages, joints ordered by ``names`` (matched by name)."""
    idx = [list(msgs[0][1].name).index(n) for n in names]
    return np.array([[getattr(m, field)[i] for i in idx] for _, m in msgs])


def assert_matches_offline(bag, offline, joints: Sequence[str]) -> np.ndarray:
    """The recorded loop equals the offline one (positions to 1e-9 rad, velocities to 1e-7,
    torques to 1e-6 relative); returns the recorded positions."""
    q = by_name(bag["/joint_states"], "position", joints)
    dq = by_name(bag["/joint_states"], "velocity", joints)
    u = by_name(step_commands(bag, len(offline.u)), "effort", joints)
    np.testing.assert_allclose(q, offline.x[:, :2], atol=1e-9)
    np.testing.assert_allclose(dq, offline.x[:, 2:], atol=1e-7)
    np.testing.assert_allclose(u, offline.u, atol=1e-6 * max(1.0, np.abs(offline.u).max()))
    return q
