"""``exo_record``: records topics, as raw CDR, into a rosbag2 bag (MCAP storage).

Usage::

    exo_record [--output DIR] [--topics T [T ...]] [--compression zstd|none] [--ros-args ...]
    exo_record --repair BAG

Messages are never deserialised: each callback gets the serialized bytes (``raw=True``) and
hands them to :class:`~exo_afoftsmc.bags.writer.BagWriter`, stamped with the node clock (simulated
time under ``-p use_sim_time:=true``). Subscriptions are reliable and keep-all, so a 1 kHz
lockstep loop loses nothing. SIGINT, SIGTERM and the ``~/stop`` service
(std_srvs/Trigger) all close the bag cleanly and exit 0 (``~/status`` answers the per-topic
counts so far, as JSON); after a SIGKILL,
``exo_record --repair BAG`` recovers everything up to the last complete chunk.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
)
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from std_srvs.srv import Trigger

from exo_afoftsmc.bags.message_types import known_type, normalize_msgtype
from exo_afoftsmc.bags.repair import repair_bag
from exo_afoftsmc.bags.writer import COMPRESSIONS, DEFAULT_CHUNK_SIZE, MAX_CHUNK_SIZE, BagWriter
from exo_afoftsmc.base.errors import BagError
from exo_afoftsmc.ros.ros_io import StopRequest

NODE_NAME = "exo_record"
DEFAULT_TOPICS: dict[str, str] = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/exo_controller/effort_command": "sensor_msgs/msg/JointState",
    "/effort_controller/commands": "std_msgs/msg/Float64MultiArray",
    "/exo_reference/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "/exo_reference/joint_reference": "sensor_msgs/msg/JointState",
    "/exo_controller/internals": "sensor_msgs/msg/JointState",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/exo/estop": "std_msgs/msg/Bool",
    "/exo_reference/mode": "diagnostic_msgs/msg/DiagnosticArray",
}
LATCHED_TOPICS = frozenset({"/exo_reference/joint_trajectory", "/exo/estop", "/exo_reference/mode"})
GRAPH_POLL_S = 0.5
SPIN_PERIOD_S = 0.1
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 3.0
START_LOG = "recording to"


def default_output(now: datetime | None = None) -> Path:
    """``bags/<YYYYmmdd-HHMMSS>`` under the working directory."""
    return Path("bags") / (now or datetime.now()).strftime("%Y%m%d-%H%M%S")


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Arguments without the ``--ros-args`` part."""
    parser = argparse.ArgumentParser(
        prog="exo_record", description="Record topics (raw CDR) into a rosbag2 MCAP bag.")
    parser.add_argument("--output", "-o", type=Path, default=None,
                        help="bag directory to create (default bags/<YYYYmmdd-HHMMSS>)")
    parser.add_argument("--topics", "-t", nargs="+", default=None, metavar="TOPIC",
                        help="topics to record, optionally TOPIC:TYPE (default: the exo topics)")
    parser.add_argument("--compression", choices=COMPRESSIONS, default="zstd",
                        help="MCAP chunk compression (default zstd; rosbags writes no lz4)")
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, metavar="BYTES",
                        help="MCAP chunk size: the most a SIGKILL can lose (default and "
                             f"maximum {MAX_CHUNK_SIZE} bytes)")
    parser.add_argument("--repair", type=Path, default=None, metavar="BAG",
                        help="repair a bag cut short (no metadata.yaml / summary) and exit")
    return parser.parse_args(list(argv))


def parse_topics(specs: Sequence[str] | None) -> dict[str, str | None]:
    """Topic -> type (None: to be looked up in the graph). ``TOPIC:TYPE`` fixes the type."""
    if specs is None:
        return dict(DEFAULT_TOPICS)
    topics: dict[str, str | None] = {}
    for spec in specs:
        name, _, msgtype = spec.partition(":")
        if not name.startswith("/"):
            name = "/" + name
        if msgtype:
            msgtype = normalize_msgtype(msgtype)
            if not known_type(msgtype):
                raise BagError(spec, f"{msgtype} is not a ROS 2 Jazzy message type")
        topics[name] = msgtype or DEFAULT_TOPICS.get(name)
    return topics


def message_class(msgtype: str) -> type:
    """The rclpy message class of ``pkg/msg/Type``."""
    package, _, name = msgtype.rpartition("/")
    try:
        return getattr(importlib.import_module(package.replace("/", ".")), name)
    except (ImportError, AttributeError, ValueError):
        raise BagError(msgtype, "no such message type in this ROS installation") from None


def _policy_name(policy: Any) -> str:
    return policy.name.lower()


def offered_qos(profile: QoSProfile) -> dict[str, Any]:
    """A publisher's QoS as the mapping :func:`exo_afoftsmc.bags.qos.qos_profile` takes."""
    return {
        "history": _policy_name(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy_name(profile.reliability),
        "durability": _policy_name(profile.durability),
        "deadline": profile.deadline.nanoseconds,
        "lifespan": profile.lifespan.nanoseconds,
        "liveliness": _policy_name(profile.liveliness),
        "liveliness_lease_duration": profile.liveliness_lease_duration.nanoseconds,
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def request_qos(topic: str, offers: Sequence[QoSProfile] = ()) -> QoSProfile:
    """Reliable, keep-all history (nothing dropped on the recorder side); transient-local
    for latched topics.

    When publishers are known, reliability and durability are lowered only as far as needed
    to match every one of them (what ``ros2 bag record`` does).
    """
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = (all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
               if offers else topic in LATCHED_TOPICS)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _requested_as_offer(qos: QoSProfile) -> dict[str, Any]:
    keep_all = qos.history == HistoryPolicy.KEEP_ALL
    return {"history": _policy_name(qos.history), "depth": 0 if keep_all else qos.depth,
            "reliability": _policy_name(qos.reliability),
            "durability": _policy_name(qos.durability)}


class Recorder(Node):
    """The ``exo_record`` node: one raw subscription per topic, all written to one bag."""

    def __init__(self, writer: BagWriter, topics: Mapping[str, str | None],
                 stop: StopRequest) -> None:
        super().__init__(NODE_NAME)
        self.writer = writer
        self._stop = stop
        self._requested: dict[str, QoSProfile] = {}
        self._types: dict[str, str] = {}
        self._pending = [t for t, msgtype in topics.items() if msgtype is None]
        for topic, msgtype in topics.items():
            if msgtype is not None:
                self._subscribe(topic, msgtype)
        self._graph_timer = self.create_timer(GRAPH_POLL_S, self._resolve_pending)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.create_service(Trigger, "~/status", self._on_status)
        self.get_logger().info(
            f"{START_LOG} {writer.path} ({writer.mcap_path.name}): topics "
            + ", ".join(f"{t} [{topics[t] or 'type from graph'}]" for t in topics))
        self._resolve_pending()

    def _subscribe(self, topic: str, msgtype: str) -> None:
        offers = [info.qos_profile for info in self._publisher_infos(topic)]
        qos = request_qos(topic, offers)
        self._requested[topic] = qos
        self._types[topic] = msgtype
        self.create_subscription(message_class(msgtype), topic, self._callback(topic), qos,
                                 raw=True)

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        write = self.writer.write
        now = self.get_clock().now
        registered = False

        def on_message(data: bytes) -> None:
            nonlocal registered
            if not registered:
                self._register(topic)
                registered = True
            write(topic, now().nanoseconds, data)

        return on_message

    def _publisher_infos(self, topic: str) -> list[Any]:
        try:
            return list(self.get_publishers_info_by_topic(topic))
        except (RuntimeError, InvalidHandle):
            return []

    def _register(self, topic: str) -> None:
        """Declares the topic in the bag with the QoS its publishers offer."""
        if topic in self.writer.counts:
            return
        infos = self._publisher_infos(topic)
        offers = [offered_qos(info.qos_profile) for info in infos]
        hashes = [str(info.topic_type_hash) for info in infos]
        type_hash = hashes[0] if hashes and hashes[0].startswith("RIHS01_") else None
        self.writer.add_topic(topic, self._types[topic],
                              offers or _requested_as_offer(self._requested[topic]),
                              type_hash=type_hash)

    def _resolve_pending(self) -> None:
        if not self._pending:
            self._graph_timer.cancel()
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in [t for t in self._pending if graph.get(t)]:
            self._pending.remove(topic)
            types = graph[topic]
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; using {types[0]}")
            if not known_type(types[0]):
                self.get_logger().error(f"not recording {topic}: {types[0]} is not a ROS 2 "
                                        "Jazzy message type known to the bag writer")
                continue
            self._subscribe(topic, types[0])
            self.get_logger().info(f"recording {topic} [{types[0]}]")

    def _on_stop(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._stop()
        response.success = True
        response.message = f"closing {self.writer.path}"
        return response

    def _on_status(self, _request: Trigger.Request,
                   response: Trigger.Response) -> Trigger.Response:
        response.success = True
        response.message = json.dumps({"path": str(self.writer.path),
                                       "counts": self.writer.counts,
                                       "pending": list(self._pending)})
        return response

    def finish(self) -> dict[str, int]:
        """Declares the silent topics too, closes the bag; returns the per-topic counts."""
        for topic in self._types:
            self._register(topic)
        for topic in self._pending:
            self.get_logger().warning(f"{topic} was never published: not in the bag")
        self.writer.close()
        counts = self.writer.counts
        return {topic: counts.get(topic, 0) for topic in self._types}


def make_executor() -> Executor:
    """The EventsExecutor when it can be built, else the SingleThreadedExecutor."""
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    except (ImportError, AttributeError, RuntimeError):
        return SingleThreadedExecutor()


def _spin(stop: StopRequest, executor: Executor) -> None:
    while not stop.requested and rclpy.ok():
        executor.spin_once(timeout_sec=SPIN_PERIOD_S)


def _drain(writer: BagWriter, executor: Executor) -> None:
    """Takes what already arrived: spins until nothing was written for DRAIN_QUIET_S."""
    start = time.monotonic()
    written, quiet_since = -1, start
    while rclpy.ok() and time.monotonic() - start < DRAIN_MAX_S:
        now_written = sum(writer.counts.values())
        if now_written != written:
            written, quiet_since = now_written, time.monotonic()
        elif time.monotonic() - quiet_since >= DRAIN_QUIET_S:
            return
        executor.spin_once(timeout_sec=SPIN_PERIOD_S / 2)


def _print_counts(path: Path, counts: Mapping[str, int]) -> None:
    print(f"exo_record: closed {path}: {sum(counts.values())} messages")
    for topic, count in counts.items():
        print(f"  {topic}: {count}")
    sys.stdout.flush()


def _repair(bag: Path) -> int:
    try:
        report = repair_bag(bag)
    except BagError as exc:
        print(f"exo_record: {exc}", file=sys.stderr)
        return 1
    state = "was already complete" if report["was_complete"] else "repaired"
    print(f"exo_record: {report['path']} {state}: {report['message_count']} messages")
    for topic, count in report["topics"].items():
        print(f"  {topic}: {count}")
    if report["damaged_copy"]:
        print(f"  damaged original kept as {report['damaged_copy']}")
    return 0


def _record(args: argparse.Namespace, ros_argv: list[str]) -> int:
    stop = StopRequest()
    stop.install()
    try:
        topics = parse_topics(args.topics)
        writer = BagWriter(args.output or default_output(), compression=args.compression,
                           chunk_size=args.chunk_size)
    except BagError as exc:
        print(f"exo_record: {exc}", file=sys.stderr)
        return 1
    with writer:
        try:
            _run_node(writer, topics, stop, ros_argv)
        except BagError as exc:
            print(f"exo_record: {exc}", file=sys.stderr)
            return 1
    return 0


def _run_node(writer: BagWriter, topics: Mapping[str, str | None], stop: StopRequest,
              ros_argv: list[str]) -> None:
    """Spins the recorder until asked to stop; the bag is closed before ROS shuts down."""
    recorder: Recorder | None = None
    executor: Executor | None = None
    try:
        rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
        recorder = Recorder(writer, topics, stop)
        executor = make_executor()
        executor.add_node(recorder)
        recorder.get_logger().info(f"spinning with {type(executor).__name__}")
        _spin(stop, executor)
        _drain(writer, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            counts = recorder.finish() if recorder is not None else {}
            writer.close()
            _print_counts(writer.path, counts)
        finally:
            if executor is not None:
                executor.shutdown()
            if recorder is not None:
                recorder.destroy_node()
            rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``exo_record``; ``argv`` defaults to ``sys.argv[1:]``."""
    ros_argv = [sys.argv[0] or NODE_NAME, *(sys.argv[1:] if argv is None else argv)]
    args = parse_args(remove_ros_args(ros_argv)[1:])
    if args.repair is not None:
        sys.exit(_repair(args.repair))
    sys.exit(_record(args, ros_argv))


if __name__ == "__main__":
    main()
