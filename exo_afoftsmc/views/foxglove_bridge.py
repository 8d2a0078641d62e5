"""``exo_foxglove``: the loop's topics, live, in the Foxglove app over the Foxglove WebSocket
protocol (subprotocol ``foxglove.websocket.v1``, served by the ``foxglove-sdk`` package).

In the app: "Open connection", Foxglove WebSocket, ``ws://HOST:PORT`` (default
ws://127.0.0.1:8765), then import the layout ``config/views/exo_afoftsmc.foxglove.json``.

Each topic is subscribed raw, as the recorder does (exo_afoftsmc/bags/record.py): the serialized
CDR is never decoded, and goes out as it came on a channel whose schema is the message's
ros2msg definition with the ``cdr`` encoding, so the app decodes the ROS messages itself.
Stamped with the node clock (simulated time under ``use_sim_time``), like the recorder.

Off the control path: a process of its own, and the loop's topics are read best effort with a
short keep-last queue, so a slow bridge drops samples and no publisher ever waits for it; the
latched topics (session mode, e-stop, trajectory) are reliable and transient-local, so a bridge
started late still gets them. A slow WebSocket client loses the oldest messages first
(``message_backlog``). Note for a lockstep run: the bridge subscribes to the internals, so the
controller counts it among its ``recorders`` and the plant among its ``min_subscribers``
(``exo_experiment --foxglove`` sets both).
"""
from __future__ import annotations

from typing import Callable

import foxglove
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from exo_afoftsmc.bags.message_types import definition
from exo_afoftsmc.bags.record import DEFAULT_TOPICS, LATCHED_TOPICS, message_class, parse_topics
from exo_afoftsmc.base.errors import BagError, ExoError, ParameterError
from exo_afoftsmc.base.param_spec import ParamSpec
from exo_afoftsmc.ros import ros_io

NODE_NAME = "exo_foxglove"
#: The recorder's topics but /clock: the bridge must not count among the plant's
#: clock_subscribers (the simulated time is in every stamp anyway).
BRIDGE_TOPICS = [t for t in DEFAULT_TOPICS if t != ros_io.CLOCK_TOPIC]
BRIDGE_PARAMS = [
    ParamSpec("host", "127.0.0.1", "address the WebSocket server listens on (0.0.0.0: every "
              "interface; the server has no authentication)"),
    ParamSpec("port", 8765, "TCP port of the WebSocket server (0: any free port, logged)", 0, 65535),
    ParamSpec("topics", BRIDGE_TOPICS,
              "topics to serve, TOPIC or TOPIC:TYPE (the exo topics need no type); one that "
              "serves the internals must also serve both command topics, or a controller with "
              "recorders > 0 waits for it", length=None),
    ParamSpec("queue_depth", 100, "keep-last depth of the best-effort subscriptions", 1, 100000),
    ParamSpec("message_backlog", 1024, "messages buffered per client; the oldest is dropped "
              "for a slow client", 1, 1000000),
]
#: What the loop's topics are read with: never a reason for a publisher to wait.
STREAM_QOS = dict(history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT,
                  durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
START_LOG = "serving Foxglove WebSocket on"


def ros2msg_schema(msgtype: str) -> foxglove.Schema:
    """The Foxglove schema of a ROS 2 message type: its full ros2msg definition (with the
    definitions it depends on, as in an MCAP bag)."""
    text, _ = definition(msgtype)
    return foxglove.Schema(name=msgtype, encoding="ros2msg", data=text.encode())


class FoxgloveBridge(Node):
    """The ``exo_foxglove`` node: one raw subscription and one Foxglove channel per topic."""

    prog = NODE_NAME

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.p = ros_io.declare_parameters(self, BRIDGE_PARAMS)
        try:
            topics = parse_topics(self.p["topics"])
        except BagError as exc:
            raise ParameterError("topics", "TOPIC or TOPIC:TYPE with a ROS 2 Jazzy type",
                                 str(exc)) from None
        untyped = sorted(t for t, msgtype in topics.items() if msgtype is None)
        if untyped:
            raise ParameterError("topics", "TOPIC:TYPE for a topic outside the exo topics",
                                 ", ".join(untyped))
        self.fox_context = foxglove.Context()
        self.channels = {topic: foxglove.Channel(topic, schema=ros2msg_schema(msgtype),
                                                 message_encoding="cdr", context=self.fox_context)
                         for topic, msgtype in topics.items()}
        try:
            self.server = foxglove.start_server(
                name=NODE_NAME, host=self.p["host"], port=self.p["port"],
                context=self.fox_context, message_backlog_size=self.p["message_backlog"])
        except Exception as exc:  # the SDK raises its own error type (address in use, ...)
            raise ExoError(f"{NODE_NAME}: cannot serve on {self.p['host']}:{self.p['port']}: "
                           f"{exc}") from None
        stream = QoSProfile(depth=self.p["queue_depth"], **STREAM_QOS)
        for topic, msgtype in topics.items():
            qos = LATCHED_QOS if topic in LATCHED_TOPICS else stream
            self.create_subscription(message_class(msgtype), topic, self._forward(topic), qos,
                                     raw=True)
        self.get_logger().info(f"{START_LOG} ws://{self.p['host']}:{self.server.port} "
                               f"({len(topics)} topics: {', '.join(topics)})")

    def _forward(self, topic: str) -> Callable[[bytes], None]:
        log = self.channels[topic].log
        now = self.get_clock().now

        def on_message(data: bytes) -> None:
            log(data, log_time=now().nanoseconds)

        return on_message

    def close(self) -> None:
        """Stops the server (its clients see the connection close)."""
        self.server.stop()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(ros_io.run_node(FoxgloveBridge, args, BRIDGE_PARAMS, __doc__))


if __name__ == "__main__":
    main()
