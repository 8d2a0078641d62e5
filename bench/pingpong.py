"""The rclpy/DDS floor of the lockstep loop: a bare JointState ping-pong.

``ping`` plays the plant (publishes a JointState with position, velocity and effort of two
joints, waits for the answer, publishes the next), ``pong`` plays the controller (answers
each state with a JointState carrying two efforts and the same stamp). Nothing else happens
per message: no control law, no integration, no recording, messages reused. Same QoS as the
nodes (``ros_io.LOOP_QOS``), same executor (``ros_io.make_executor``) driven the same way
(``ros_io.spin``, a spin_once loop). Each side reports its own CPU time over the timed
round trips, so the CPU cost of one message delivery (publish + take, all threads) is known.

    python bench/pingpong.py pong --count N [--warmup W] [--executor events|single]
    python bench/pingpong.py ping --count N [--warmup W] [--executor ...]   # prints JSON
    python bench/pingpong.py both --count N ...      # the two nodes in one process, one executor
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from exo_afoftsmc.ros import ros_io  # noqa: E402

STATE = "/bench/pingpong/state"
COMMAND = "/bench/pingpong/command"
JOINTS = ["hip_flexion_r", "knee_flexion_r"]
START_TIMEOUT_S = 30.0


class Pong(Node):
    """Answers every state; with ``count``, also measures its own CPU time over the timed
    round trips (those after ``warmup``), reported when it is stopped."""

    def __init__(self, count: int = 0, warmup: int = 0) -> None:
        super().__init__("bench_pong")
        self.reply = JointState(name=JOINTS, effort=[0.0, 0.0])
        self.first_ns = warmup * 1_000_000
        self.last_ns = (count + warmup - 1) * 1_000_000 if count else -1
        self.cpu0 = 0.0
        self.cpu_s: float | None = None
        self.pub = self.create_publisher(JointState, COMMAND, ros_io.LOOP_QOS)
        self.create_subscription(JointState, STATE, self.on_state, ros_io.LOOP_QOS)

    def on_state(self, msg: JointState) -> None:
        self.reply.header.stamp = msg.header.stamp
        self.pub.publish(self.reply)
        stamp = ros_io.stamp_to_ns(msg.header.stamp)
        if stamp == self.first_ns:
            self.cpu0 = _cpu_s()
        elif stamp == self.last_ns:
            self.cpu_s = _cpu_s() - self.cpu0


class Ping(Node):
    def __init__(self, count: int, warmup: int, deadline_s: float) -> None:
        super().__init__("bench_ping")
        self.count, self.warmup = count, warmup
        self.total = count + warmup
        self.state = JointState(name=JOINTS, position=[0.1, 0.2], velocity=[0.3, 0.4],
                                effort=[0.0, 0.0])
        self.rtt_ns = np.zeros(count, dtype=np.int64)
        self.k = 0
        self.sent_ns = 0
        self.t_first = self.t_last = 0
        self.cpu0 = 0.0
        self.done = Future()
        self.pub = self.create_publisher(JointState, STATE, ros_io.LOOP_QOS)
        self.create_subscription(JointState, COMMAND, self.on_command, ros_io.LOOP_QOS)
        self._deadline = time.monotonic() + deadline_s
        self._wait = self.create_timer(0.02, self.try_start, clock=ros_io.steady_clock())

    def try_start(self) -> None:
        if time.monotonic() > self._deadline:
            self.done.set_result(f"timed out at round trip {self.k} of {self.total}")
            return
        if self.k or self.pub.get_subscription_count() < 1 or self.count_publishers(COMMAND) < 1:
            return
        self._wait.cancel()
        self._wait = self.create_timer(1.0, self.watchdog, clock=ros_io.steady_clock())
        self.send()

    def watchdog(self) -> None:
        if time.monotonic() > self._deadline and not self.done.done():
            self.done.set_result(f"timed out at round trip {self.k} of {self.total}")

    def send(self) -> None:
        self.state.header.stamp = ros_io.ns_to_stamp(self.k * 1_000_000)
        self.sent_ns = time.perf_counter_ns()
        self.pub.publish(self.state)

    def on_command(self, msg: JointState) -> None:
        now = time.perf_counter_ns()
        if ros_io.stamp_to_ns(msg.header.stamp) != self.k * 1_000_000:
            return
        i = self.k - self.warmup
        if i == 0:
            self.t_first = now
            self.cpu0 = _cpu_s()
        if i >= 0:
            self.rtt_ns[i] = now - self.sent_ns
        self.k += 1
        if self.k >= self.total:
            self.t_last = now
            self.done.set_result("ok")
            return
        self.send()


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def make_executor(kind: str):
    return ros_io.make_executor() if kind == "events" else SingleThreadedExecutor()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("role", choices=("ping", "pong", "both"))
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--executor", choices=("events", "single"), default="events")
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args(argv)
    rclpy.init()
    executor = make_executor(args.executor)
    nodes: list[Node] = []
    try:
        pong = None
        if args.role in ("pong", "both"):
            pong = Pong(args.count if args.role == "pong" else 0, args.warmup)
            nodes.append(pong)
        ping = None
        if args.role in ("ping", "both"):
            ping = Ping(args.count, args.warmup, args.timeout)
            nodes.append(ping)
        for n in nodes:
            executor.add_node(n)
        ros_io.spin(executor, ping.done if ping else None)
        if ping is not None:
            if not ping.done.done() or ping.done.result() != "ok":
                print(json.dumps({"error": ping.done.result() if ping.done.done() else "stopped"}))
                return 1
            us = ping.rtt_ns / 1e3
            wall = (ping.t_last - ping.t_first) / 1e9
            print(json.dumps({
                "role": args.role, "executor": type(executor).__name__, "count": args.count,
                "rtt_us_median": float(np.median(us)), "rtt_us_p99": float(np.percentile(us, 99)),
                "rtt_us_mean": float(us.mean()), "rtt_us_max": float(us.max()),
                "per_step_us": wall / args.count * 1e6, "wall_s": wall,
                "cpu_s_this_process": _cpu_s() - ping.cpu0}))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if args.role == "pong":   # stopped (SIGINT) by whoever started it
            print(json.dumps({"role": "pong", "cpu_s_this_process": pong.cpu_s}), flush=True)
        for n in nodes:
            n.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
