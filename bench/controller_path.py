"""The controller's per-state path: state message in → command published (issue 13).

    python bench/controller_path.py [--tree NAME=DIR ...] [--rounds R] [--states N] [--law L]
    python bench/controller_path.py --worker DIR --law L --states N   (one block, internal)

The real ``ControllerNode`` and ``ReferenceNode`` run in one worker process; the worker calls
the node's ``answer`` (the state callback's body) on the states of the paper's nominal gait, so
that what is timed is the node's own path — conversion, reference sampling, law, safety filter,
message filling and the publishes — without the executor's take. A sink process subscribes to
the three outputs as the plant and a recorder do (reliable, the loop's QoS), so every publish
has a matched reader in another process. The figure is the node's own ``compute_ns`` (what its
``stats`` report as compute_us: state in → command published) and the whole call.

Each ``--tree`` (default: this repository as ``now``) is a checkout of the three packages; the
trees run in alternating blocks (R rounds × one block per tree), each block a fresh worker
process, all against the same sink, so that they share the machine's load. Prints one JSON line.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PYTHON, REPO, bench_domain, children, ros_env, start  # noqa: E402

WARMUP = 300


def worker(law: str, states: int) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    cfg = Path(os.environ.get("EXO_BENCH_TREE", REPO)) / "config"
    rclpy.init(args=["bench", "--ros-args", "--params-file", str(cfg / f"{law}.yaml"),
                     "--params-file", str(cfg / "reference.yaml"), "-p", "use_sim_time:=false",
                     "--log-level", "warn"])
    from exo_afoftsmc.ros import ros_io
    from exo_afoftsmc.controller.node import ControllerNode
    from exo_reference.node import ReferenceNode

    ctl, ref = ControllerNode(), ReferenceNode()
    ex = SingleThreadedExecutor()
    ex.add_node(ctl)
    ex.add_node(ref)
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not (
            ctl.listening and ctl.pub_cmd.get_subscription_count() > 0
            and ctl.pub_internals.get_subscription_count() > 0):
        ex.spin_once(timeout_sec=0.05)
    if not ctl.listening:
        raise RuntimeError("the controller did not start listening within 20 s")
    t = np.arange(states + WARMUP) * ctl.dt
    q, dq, _ = ref.gait.evaluate(t)
    msgs = [ros_io.make_joint_state(k * 1_000_000, ctl.joints, q[k] + 1e-3, dq[k])
            for k in range(len(t))]
    calls = np.empty(states, dtype=np.int64)
    for k, msg in enumerate(msgs):
        t0 = time.perf_counter_ns()
        ctl.answer(msg)
        if k >= WARMUP:
            calls[k - WARMUP] = time.perf_counter_ns() - t0
        ex.spin_once(timeout_sec=0)
    compute = ctl.compute_ns[WARMUP:ctl.steps] / 1e3
    if len(compute) != states:
        raise RuntimeError(f"{len(compute)} states answered by the law, {states} expected")
    out = {"compute_us": compute.tolist(), "call_us": (calls / 1e3).tolist()}
    ctl.destroy_node()
    ref.destroy_node()
    rclpy.try_shutdown()
    return out


SINK = """
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from exo_afoftsmc.ros import ros_io
rclpy.init()
n = Node("bench_sink")
for topic, kind in ((ros_io.COMMAND_TOPIC, JointState), (ros_io.GROUP_COMMAND_TOPIC, Float64MultiArray),
                    (ros_io.INTERNALS_TOPIC, JointState)):
    n.create_subscription(kind, topic, lambda m: None, ros_io.LOOP_QOS)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


def stats(values: list[float]) -> dict:
    a = np.asarray(values)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "n": int(a.size)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--states", type=int, default=2000)
    ap.add_argument("--law", default="afoftsmc")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--worker", metavar="DIR", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.law, args.states)))
        return 0
    trees = dict(t.split("=", 1) for t in args.tree) or {"now": str(REPO)}
    domain = args.domain_id if args.domain_id is not None else bench_domain(7)
    per_tree: dict[str, dict[str, list[float]]] = {n: {"compute_us": [], "call_us": []} for n in trees}
    with children():
        start([PYTHON, "-c", SINK], ros_env(domain))
        for _ in range(args.rounds):
            for name, tree in trees.items():
                env = ros_env(domain, PYTHONPATH=str(tree), EXO_BENCH_TREE=str(tree))
                proc = subprocess.run([PYTHON, __file__, "--worker", tree, "--law", args.law,
                                       "--states", str(args.states)], env=env, cwd=tree,
                                      capture_output=True, text=True, timeout=300)
                if proc.returncode != 0:
                    raise RuntimeError(f"worker {name} failed: {proc.stderr[-2000:]}")
                block = json.loads(proc.stdout.strip().splitlines()[-1])
                for key in per_tree[name]:
                    per_tree[name][key] += block[key]
    print(json.dumps({name: {k: stats(v) for k, v in d.items()} for name, d in per_tree.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
