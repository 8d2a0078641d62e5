"""Publishes the controller's internals message (a 22-entry JointState) at a given rate, for
the recorder figure. Same QoS as the nodes (``ros_io.LOOP_QOS``).

    python bench/publisher.py --rate HZ --count N [--topic T]    # rate 0 = as fast as it can
Prints one JSON line: messages sent, wall time, achieved rate.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from exo_afoftsmc.ros import ros_io  # noqa: E402

TOPIC = "/bench/recorder/internals"
GROUPS = ("q_d", "dq_d", "e1", "e2", "s", "frac", "u_eq", "u_sw", "u", "P", "u_out")
JOINTS = ("hip_flexion_r", "knee_flexion_r")


def internals_message(k: int) -> JointState:
    names = [f"{g}/{j}" for g in GROUPS for j in JOINTS]
    values = np.sin(np.arange(len(names)) + 0.001 * k)
    return ros_io.make_joint_state(k * 1_000_000, names, position=values)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, required=True)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--topic", default=TOPIC)
    ap.add_argument("--subscribers", type=int, default=1)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node(f"bench_publisher_{os.getpid()}")
    pub = node.create_publisher(JointState, args.topic, ros_io.LOOP_QOS)
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() < args.subscribers:
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscriber"}))
            return 1
        time.sleep(0.02)
    time.sleep(0.3)
    msgs = [internals_message(k) for k in range(min(args.count, 1000))]
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    t0 = time.perf_counter()
    for k in range(args.count):
        if period:
            due = t0 + k * period
            while True:
                lag = due - time.perf_counter()
                if lag <= 0:
                    break
                if lag > 0.002:
                    time.sleep(lag - 0.001)
        msg = msgs[k % len(msgs)]
        msg.header.stamp = ros_io.ns_to_stamp(k * 1_000_000)
        pub.publish(msg)
    wall = time.perf_counter() - t0
    acked = pub.wait_for_all_acked(Duration(seconds=30.0))
    print(json.dumps({"sent": args.count, "wall_s": wall, "rate": args.count / wall,
                      "acked": bool(acked), "target_rate": args.rate}))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
