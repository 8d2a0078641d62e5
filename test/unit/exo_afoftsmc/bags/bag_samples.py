"""Sample messages and bags for the bag tests (imported as ``bag_samples``: the conftest of this
folder puts it on ``sys.path``).

Expected values come from the messages built here, from the ``mcap`` library's own view of an
intact file, or from ROS 2 Jazzy itself (type hashes as rclpy reports them).
"""
from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import rosx_introspection
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from exo_afoftsmc.bags.message_types import serialize, typestore
from exo_afoftsmc.bags.writer import BagWriter

JS = "sensor_msgs/msg/JointState"
F64 = "std_msgs/msg/Float64MultiArray"
CLOCK = "rosgraph_msgs/msg/Clock"
# As rclpy 7.1.6 (Jazzy) reports them in TopicEndpointInfo.topic_type_hash.
JAZZY_HASHES = {
    JS: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    F64: "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
    CLOCK: "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
}
T0 = 1_700_000_000_000_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"
ZSTD_FRAME_MAGIC = b"\x28\xb5\x2f\xfd"
STEP = 1_000_000
REPO_ROOT = Path(__file__).resolve().parents[4]
HERE = Path(__file__).resolve().parent


def _types():
    return typestore().types


def joint_state(i: int) -> bytes:
    t = _types()
    msg = t[JS](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=i // 1000, nanosec=(i % 1000) * 10**6),
            frame_id="leg"),
        name=["hip", "knee"], position=np.array([0.001 * i, -0.002 * i]),
        velocity=np.array([float(i), 1.0]), effort=np.array([0.5, -0.5 * i]))
    return serialize(msg, JS)


def effort_array(i: int) -> bytes:
    t = _types()
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    msg = t[F64](layout=layout, data=np.array([float(i), -float(i)]))
    return serialize(msg, F64)


def clock(i: int) -> bytes:
    t = _types()
    msg = t[CLOCK](clock=t["builtin_interfaces/msg/Time"](sec=i // 1000,
                                                         nanosec=(i % 1000) * 10**6))
    return serialize(msg, CLOCK)


def make_stream(n: int) -> list[tuple[str, int, bytes]]:
    """A 1 kHz loop: /clock, /joint_states, /effort every step, same stamp within a step."""
    stream = []
    for i in range(n):
        t = T0 + i * STEP
        stream += [("/clock", t, clock(i)), ("/joint_states", t, joint_state(i)),
                   ("/effort", t, effort_array(i))]
    return stream


TOPICS = {"/clock": (CLOCK, "reliable"), "/joint_states": (JS, "reliable"),
          "/effort": (F64, "transient_local")}


def write_bag(path: Path, stream, *, compression: str = "zstd", chunk_size: int = 1 << 20,
              topics=TOPICS) -> Path:
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as writer:
        for topic, (msgtype, qos) in topics.items():
            writer.add_topic(topic, msgtype, qos)
        for topic, t, data in stream:
            writer.write(topic, t, data)
    return path


CHUNK_COMPRESSION = {"zstd": "zstd", "none": ""}


def mcap_file(bag_dir: Path) -> Path:
    return bag_dir / f"{bag_dir.name}.mcap"


def chunk_ends_and_counts(mcap_path: Path) -> list[tuple[int, int]]:
    """(end offset, message count) of every chunk, from the mcap library's stream reader."""
    out = []
    with open(mcap_path, "rb") as handle:
        for chunk_index in make_reader(handle).get_summary().chunk_indexes:
            handle.seek(chunk_index.chunk_start_offset)
            record = next(StreamReader(handle, skip_magic=True, emit_chunks=True).records)
            count = sum(isinstance(r, McapMessage) for r in breakup_chunk(record))
            out.append((chunk_index.chunk_start_offset + chunk_index.chunk_length, count))
    return out


def cut_after_middle_chunk(intact: Path, crashed: Path, stream: list, past: int) -> list:
    """Writes ``intact``'s MCAP file, cut ``past`` bytes after the end of its middle chunk (as a
    killed writer leaves it), as the only file of the new bag directory ``crashed``; returns the
    messages of ``stream`` that the complete chunks hold."""
    data = mcap_file(intact).read_bytes()
    chunks = chunk_ends_and_counts(mcap_file(intact))
    cut = chunks[len(chunks) // 2][0] + past
    crashed.mkdir()
    mcap_file(crashed).write_bytes(data[:cut])
    return stream[:sum(n for end, n in chunks if end <= cut)]


def sample_fields(topic: str, i: int) -> dict[str, object]:
    """Message ``i`` of ``topic`` as the builders above make it, flattened the way PlotJuggler's
    parser names the fields (``/header/stamp/sec``, ``/position[0]`` ...)."""
    sec, nanosec = i // 1000, (i % 1000) * 10**6
    if topic == "/joint_states":
        return {"/header/stamp/sec": sec, "/header/stamp/nanosec": nanosec,
                "/header/frame_id": "leg", "/name[0]": "hip", "/name[1]": "knee",
                "/position[0]": 0.001 * i, "/position[1]": -0.002 * i,
                "/velocity[0]": float(i), "/velocity[1]": 1.0,
                "/effort[0]": 0.5, "/effort[1]": -0.5 * i}
    if topic == "/effort":
        return {"/layout/data_offset": 0, "/data[0]": float(i), "/data[1]": -float(i)}
    assert topic == "/clock", topic
    return {"/clock/sec": sec, "/clock/nanosec": nanosec}


def _flatten(value: object, key: str = ""):
    """A message object of mcap-ros2-support's decoder as flat PlotJuggler-style keys."""
    slots = getattr(type(value), "__slots__", None)
    if slots:
        for name in slots:
            yield from _flatten(getattr(value, name), f"{key}/{name}")
    elif isinstance(value, (list, tuple)):
        for k, item in enumerate(value):
            yield from _flatten(item, f"{key}[{k}]")
    else:
        yield key, value


def mcap_ros2_fields(mcap_path: Path) -> list[tuple[str, int, dict[str, object]]]:
    """(topic, log time, flat fields) of every message, decoded by mcap-ros2-support (the ROS 2
    decoder of Foxglove's mcap library) from the file's own ros2msg schemas, in log-time order."""
    with open(mcap_path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        return [(channel.topic, message.log_time, dict(_flatten(decoded)))
                for _, channel, message, decoded in reader.iter_decoded_messages()]


def plotjuggler_fields(mcap_path: Path) -> list[tuple[str, int, dict[str, object]]]:
    """(topic, log time, flat fields) of every message, parsed by PlotJuggler's own parser
    (rosx_introspection) from the file's own ros2msg schemas, in log-time order."""
    parsers: dict[int, object] = {}
    out = []
    with open(mcap_path, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            if channel.id not in parsers:
                assert schema.encoding == "ros2msg", schema.encoding
                parsers[channel.id] = rosx_introspection.Parser("", schema.name,
                                                                schema.data.decode())
            fields = msgpack.unpackb(parsers[channel.id].parse_to_msgpack(message.data),
                                     raw=False)
            out.append((channel.topic, message.log_time, fields))
    return out
