"""The floor of the real-time figures: a bare 1 kHz wall-clock timer, nothing else.

Same executor and spin loop as the nodes, and the same missed-period rule as the plant's
realtime tick: at each tick, ``due = (now − t0) // T``; a tick that finds it is ``behind`` > 1
periods counts ``behind − 1`` missed periods. Also the tick's lateness against its due time.

    python bench/timer_probe.py --duration S [--thread-priority P]   # prints one JSON line

``--thread-priority`` runs the timer's thread at SCHED_FIFO P with memory locked, as the
nodes' ``thread_priority`` / ``lock_memory`` options do (exo_afoftsmc/base/realtime.py).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402

from exo_afoftsmc.ros import ros_io  # noqa: E402
from exo_afoftsmc.base.realtime import RealtimeConfig, apply  # noqa: E402

DT_NS = 1_000_000


class Probe(Node):
    def __init__(self, duration: float) -> None:
        super().__init__("bench_timer_probe")
        self.steps = int(round(duration * 1e9 / DT_NS))
        self.k = 0
        self.missed = 0
        self.late_ns = np.zeros(self.steps, dtype=np.int64)
        self.done = Future()
        self.t0 = time.monotonic_ns()
        self.create_timer(DT_NS / 1e9, self.tick)

    def tick(self) -> None:
        now = time.monotonic_ns()
        due = (now - self.t0) // DT_NS
        behind = int(due) - self.k
        if behind < 1:
            return
        self.missed += behind - 1
        if self.k < self.steps:
            self.late_ns[min(self.k, self.steps - 1)] = now - self.t0 - due * DT_NS
        self.k += behind
        if self.k >= self.steps:
            self.done.set_result(0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--thread-priority", type=int, default=0)
    args = ap.parse_args()
    rclpy.init()
    applied, warnings = apply(RealtimeConfig(thread_priority=args.thread_priority,
                                             lock_memory=args.thread_priority > 0,
                                             gc="freeze" if args.thread_priority else "default"))
    executor = ros_io.make_executor()
    probe = Probe(args.duration)
    executor.add_node(probe)
    try:
        ros_io.spin(executor, probe.done)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 1
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown()
    late = probe.late_ns[probe.late_ns > 0] / 1e3
    print(json.dumps({"steps": probe.steps, "missed_periods": probe.missed,
                      "miss_rate": probe.missed / probe.steps,
                      "tick_late_us_p50": float(np.percentile(late, 50)) if late.size else 0.0,
                      "tick_late_us_p99": float(np.percentile(late, 99)) if late.size else 0.0,
                      "tick_late_us_max": float(late.max()) if late.size else 0.0,
                      "realtime": applied, "warnings": warnings}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
