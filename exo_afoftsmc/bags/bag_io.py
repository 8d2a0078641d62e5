"""Rosbag2 bags with MCAP storage, on rosbags and mcap: write raw CDR, read it, repair a bag cut short.

A bag is a directory holding ``metadata.yaml`` (rosbag2 format version 9) and one
``<name>.mcap`` file (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` channels, zstd or no chunk
compression, message and chunk indexes, statistics, summary), written by rosbags'
:class:`rosbags.rosbag2.Writer`, so ``ros2 bag info/play``, Foxglove, PlotJuggler, the ``mcap``
tools and ``rosbags`` all open it. Complete bags are read with rosbags'
:class:`rosbags.rosbag2.Reader` (log-time order, equal stamps in write order).

What is ours: crash safety and the repair of a bag cut short. Every finished chunk is handed to
the operating system at once, so a recorder killed with SIGKILL loses at most the chunk in
progress (``chunk_size`` bytes of messages). :func:`read_raw` reads such a bag (no summary,
maybe no metadata.yaml, a partial last chunk) with mcap's stream reader up to its last complete
chunk, and :func:`repair_bag` rewrites it into a complete one.

No rclpy here: message definitions and (de)serialisation come from the rosbags typestore of
ROS 2 Jazzy.
"""
from __future__ import annotations

import functools
import os
import shutil
import struct
import threading
from dataclasses import dataclass, field
from enum import Enum
from operator import itemgetter
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple, Sequence, TypeVar, Union

import yaml
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from rosbags.interfaces import (
    Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime,
)
from rosbags.rosbag2 import (
    CompressionFormat, CompressionMode, Reader, ReaderError, StoragePlugin, Writer, WriterError,
)
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from exo_afoftsmc.base.errors import BagError

__all__ = [
    "BagMessage", "BagWriter", "QOS_PRESETS", "bag_info", "deserialize", "qos_profile",
    "read_messages", "read_raw", "repair_bag", "serialize", "to_qos", "typestore",
]

METADATA_FILE = "metadata.yaml"
DAMAGED_SUFFIX = ".damaged"
DEFAULT_CHUNK_SIZE = 1 << 20
#: rosbags' McapWriter closes a chunk once it holds more than this; larger chunks are impossible.
MAX_CHUNK_SIZE = 1 << 20
COMPRESSIONS = ("zstd", "none")
_MAGIC = b"\x89MCAP0\r\n"
_TIME_LIMIT = 1 << 64
_REPAIR_DIR = ".repairing"
# What a damaged MCAP file makes rosbags' reader or mcap's stream reader raise.
_READ_ERRORS = (ReaderError, McapError, OSError, struct.error, ValueError, KeyError, IndexError,
                TypeError, RuntimeError, zstandard.ZstdError)

QosSpec = Union[str, Mapping[str, Any], Sequence[Mapping[str, Any]]]
EnumT = TypeVar("EnumT", bound=Enum)


# --------------------------------------------------------------------------- QoS profiles

_INFINITE_NS = 2**63 - 1  # rmw's infinite duration: {sec: 9223372036, nsec: 854775807}
_QOS_KEYS = (
    "history", "depth", "reliability", "durability", "deadline", "lifespan",
    "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions",
)

QOS_PRESETS: dict[str, dict[str, Any]] = {
    "reliable": {"history": "keep_last", "depth": 10, "reliability": "reliable",
                 "durability": "volatile"},
    "keep_all": {"history": "keep_all", "depth": 0, "reliability": "reliable",
                 "durability": "volatile"},
    "transient_local": {"history": "keep_last", "depth": 1, "reliability": "reliable",
                        "durability": "transient_local"},
    "sensor_data": {"history": "keep_last", "depth": 5, "reliability": "best_effort",
                    "durability": "volatile"},
}


def _duration(name: str, value: Any) -> QosTime:
    if isinstance(value, Mapping) and set(value) == {"sec", "nsec"}:
        return QosTime(int(value["sec"]), int(value["nsec"]))
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return QosTime(*divmod(min(value, _INFINITE_NS), 10**9))
    raise BagError(f"qos.{name}", f"must be {{sec, nsec}} or nanoseconds >= 0, got {value!r}")


def _policy(enum: type[EnumT], name: str, value: Any) -> EnumT:
    try:
        return enum[str(value).upper()]
    except KeyError:
        allowed = [member.name.lower() for member in enum]
        raise BagError(f"qos.{name}", f"must be one of {allowed}, got {value!r}") from None


def to_qos(spec: str | Mapping[str, Any]) -> Qos:
    """rosbags' :class:`~rosbags.interfaces.Qos` of a preset name or a partial mapping.

    Presets: ``reliable``, ``keep_all``, ``transient_local``, ``sensor_data``. A mapping is laid
    over ``reliable``; policies are rmw strings (``keep_last``, ``best_effort`` ...), durations
    ``{sec, nsec}`` or integer nanoseconds (unset durations are infinite, as rmw reports them).
    """
    if isinstance(spec, str):
        if spec not in QOS_PRESETS:
            raise BagError(f"qos '{spec}'", f"unknown preset; choose from {sorted(QOS_PRESETS)}")
        spec = QOS_PRESETS[spec]
    unknown = set(spec) - set(_QOS_KEYS)
    if unknown:
        raise BagError("qos", f"unknown keys {sorted(unknown)}; allowed {list(_QOS_KEYS)}")
    p: dict[str, Any] = {**QOS_PRESETS["reliable"], "liveliness": "automatic", **spec}
    depth = p["depth"]
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise BagError("qos.depth", f"must be an integer >= 0, got {depth!r}")
    deadline, lifespan, lease = (_duration(key, p.get(key, _INFINITE_NS)) for key in
                                 ("deadline", "lifespan", "liveliness_lease_duration"))
    return Qos(_policy(QosHistory, "history", p["history"]), depth,
               _policy(QosReliability, "reliability", p["reliability"]),
               _policy(QosDurability, "durability", p["durability"]), deadline, lifespan,
               _policy(QosLiveliness, "liveliness", p["liveliness"]), lease,
               bool(p.get("avoid_ros_namespace_conventions", False)))


def qos_profile(spec: str | Mapping[str, Any]) -> dict[str, Any]:
    """The complete rosbag2 (format 9) QoS mapping of :func:`to_qos`."""
    return dump_qos_v9([to_qos(spec)])[0]


def _qos_list(profiles: QosSpec) -> list[Qos]:
    """One Qos per publisher: a preset, a mapping or a list of them."""
    return [to_qos(p) for p in ([profiles] if isinstance(profiles, (str, Mapping))
                                else profiles)]


# --------------------------------------------------------------------------- message types

@functools.cache
def typestore() -> Any:
    """The rosbags typestore of ROS 2 Jazzy (built once)."""
    return get_typestore(Stores.ROS2_JAZZY)


def normalize_msgtype(msgtype: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    parts = msgtype.strip().split("/")
    if len(parts) == 2:
        parts.insert(1, "msg")
    if len(parts) != 3 or not all(parts):
        raise BagError(msgtype, "a message type must read 'package/msg/Type'")
    return "/".join(parts)


def known_type(msgtype: str) -> bool:
    """Whether the Jazzy typestore defines ``msgtype`` (``pkg/msg/Type``)."""
    return msgtype in typestore().fielddefs


def _require_known_type(msgtype: str, topic: str) -> None:
    if not known_type(msgtype):
        raise BagError(topic, f"message type '{msgtype}' is not in the ROS 2 Jazzy typestore")


@functools.cache
def message_definition(msgtype: str) -> tuple[str, str]:
    """(full ros2msg definition text with its dependencies, RIHS01 type hash)."""
    store = typestore()
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)


def serialize(msg_obj: object, msgtype: str) -> bytes:
    """CDR bytes of a rosbags message object (as a ROS 2 publisher would put on the wire)."""
    msgtype = normalize_msgtype(msgtype)
    _require_known_type(msgtype, msgtype)
    return bytes(typestore().serialize_cdr(msg_obj, msgtype))


def deserialize(data: bytes, msgtype: str) -> object:
    """A rosbags message object from CDR bytes."""
    msgtype = normalize_msgtype(msgtype)
    _require_known_type(msgtype, msgtype)
    return typestore().deserialize_cdr(data, msgtype)


# --------------------------------------------------------------------------- writing

class _FlushingMcapWriter(McapWriter):
    """rosbags' MCAP storage writer with what rosbags 0.11.9 lacks for crash safety.

    Missing there: (1) finished chunks stay in the file object's user-space buffer, so a
    SIGKILL could lose several of them; here each is flushed to the OS. (2) The chunk size is
    fixed at 1 MiB; here a chunk is closed once it holds ``chunk_size`` bytes.
    """

    def __init__(self, path: Path, compression: CompressionMode, *, chunk_size: int) -> None:
        super().__init__(path, compression)
        self.chunk_size = chunk_size
        self.bio.flush()

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """Appends one message; closes the chunk once it holds ``chunk_size`` bytes."""
        super().write(connection, timestamp, data)
        if self.chunk.bio.tell() >= self.chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Writes the pending chunk and its message indexes, then hands them to the OS."""
        super().close_chunk()
        self.bio.flush()


def _check_options(where: Path, compression: str, chunk_size: int) -> None:
    if compression not in COMPRESSIONS:
        raise BagError(where, f"compression must be one of {list(COMPRESSIONS)} (rosbags "
                              f"writes zstd chunks or none), got {compression!r}")
    if (isinstance(chunk_size, bool) or not isinstance(chunk_size, int)
            or not 1 <= chunk_size <= MAX_CHUNK_SIZE):
        raise BagError(where, f"chunk_size must be an integer in [1, {MAX_CHUNK_SIZE}] (rosbags "
                              f"closes chunks at 1 MiB), got {chunk_size!r}")


def _open_writer(path: Path, compression: str, chunk_size: int,
                 custom_data: Mapping[str, str] | None = None) -> Writer:
    """An open rosbags Writer (format 9, MCAP) with the flushing storage plugin."""
    _check_options(path, compression, chunk_size)
    if path.is_dir() and not any(path.iterdir()):
        path.rmdir()
    try:
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    except WriterError:
        raise BagError(path, "already exists; refusing to overwrite a bag") from None
    writer.STORAGE_PLUGINS = {
        StoragePlugin.MCAP: functools.partial(_FlushingMcapWriter, chunk_size=chunk_size)}
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    for key, value in (custom_data or {}).items():
        writer.set_custom_data(str(key), str(value))
    try:
        writer.open()
    except (WriterError, OSError) as exc:
        raise BagError(path, f"cannot create the bag ({exc})") from None
    return writer


class BagWriter:
    """Writes one rosbag2 bag (MCAP storage) from raw CDR messages.

    ``path`` is the bag directory; it must not exist yet (an empty directory is accepted).
    ``compression`` is the MCAP chunk compression (``zstd`` or ``none``); at most
    ``chunk_size`` bytes of messages (at most 1 MiB) are held in memory, and lost if the process
    is killed. Use as a context manager, or call :meth:`close` (idempotent). Thread-safe.
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 custom_data: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self._writer = _open_writer(self.path, compression, chunk_size, custom_data)
        self.mcap_path: Path = self._writer.storage.path
        self._connections: dict[str, Connection] = {}
        self._lock = threading.Lock()
        self._closed = False

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        with self._lock:
            counts = self._writer.counts
            return {topic: counts[conn.id] for topic, conn in self._connections.items()}

    def add_topic(self, topic: str, msgtype: str, qos: QosSpec = "reliable", *,
                  type_hash: str | None = None) -> int:
        """Declares a topic; returns its MCAP channel id (the same id again for the same type).

        ``qos`` is the offered QoS stored in the bag: a preset name, a mapping, or a list of
        mappings (one per publisher), see :func:`qos_profile`. ``type_hash`` defaults to the
        RIHS01 hash of the Jazzy definition.
        """
        if not isinstance(topic, str) or not topic.startswith("/") or len(topic) < 2:
            raise BagError(topic, "a topic name must be absolute, like '/joint_states'")
        msgtype = normalize_msgtype(msgtype)
        _require_known_type(msgtype, topic)
        text, rihs01 = message_definition(msgtype)
        profiles = _qos_list(qos)
        with self._lock:
            self._check_open()
            known = self._connections.get(topic)
            if known is not None:
                if known.msgtype != msgtype:
                    raise BagError(topic, f"already added with type {known.msgtype}, "
                                          f"not {msgtype}")
                return known.id
            conn = self._writer.add_connection(topic, msgtype, msgdef=text,
                                               rihs01=type_hash or rihs01,
                                               offered_qos_profiles=profiles)
            self._connections[topic] = conn
            return conn.id

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """Appends one raw CDR message, stamped ``t_ns`` (log and publish time), as is."""
        with self._lock:
            conn = self._connections.get(topic)
            if (conn is None or self._closed or type(t_ns) is not int
                    or not 0 <= t_ns < _TIME_LIMIT
                    or not isinstance(data, (bytes, bytearray, memoryview))):
                self._reject(topic, t_ns, data)
            self._writer.write(conn, t_ns, data)

    def _reject(self, topic: str, t_ns: object, data: object) -> None:
        self._check_open()
        if topic not in self._connections:
            raise BagError(topic, f"topic not added to bag {self.path} (call add_topic)")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise BagError(topic, f"data must be raw CDR bytes, got {type(data).__name__}")
        raise BagError(topic, f"time stamp must be an int in [0, 2**64) ns, got {t_ns!r}")

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(self.path, "bag is closed")

    def close(self) -> None:
        """Writes the last chunk, summary, indexes and metadata.yaml. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.close()
            except BaseException:
                self._writer.abort()
                raise


# --------------------------------------------------------------------------- reading

class BagMessage(NamedTuple):
    """One recorded message: topic, type, log time (ns) and the raw CDR bytes (immutable; a
    named tuple because a bag holds millions and these are built fastest)."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


@dataclass
class _Topic:
    """One topic of a bag as the readers see it."""

    name: str
    msgtype: str
    count: int = 0
    qos: list[Qos] = field(default_factory=list)
    type_hash: str = ""
    schema: str = ""


@dataclass
class _Contents:
    """What a bag holds: from rosbags' reader (complete) or a stream scan (cut short)."""

    root: Path
    mcap: Path
    has_metadata: bool
    complete: bool
    topics: dict[str, _Topic] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    compression: str = ""
    chunk_count: int = 0
    good_end: int = 0
    size: int = 0
    scanned: list[tuple[int, str, bytes]] = field(default_factory=list)
    reader: Reader | None = None

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


def _locate(path: str | Path) -> tuple[Path, Path, bool]:
    """(bag directory, its MCAP file, whether metadata.yaml is there)."""
    root = Path(path)
    if not root.exists():
        raise BagError(root, "no such bag (path does not exist)")
    if root.is_file():
        if root.suffix != ".mcap":
            raise BagError(root, "not a rosbag2 bag: expected a bag directory or an .mcap file")
        return root.parent, root, False
    found = sorted(root.glob("*.mcap"))
    if not found:
        raise BagError(root, "not a rosbag2 directory: no .mcap file")
    if len(found) > 1:
        raise BagError(root, f"several .mcap files (split bags are not supported): "
                             f"{[p.name for p in found]}")
    return root, found[0], (root / METADATA_FILE).is_file()


def _open_reader(mcap: Path, root: Path, has_metadata: bool) -> Reader | None:
    """rosbags' reader, open, or None when it cannot read the bag (a file cut short)."""
    reader = Reader(root if has_metadata else mcap)
    try:
        reader.open()
    except _READ_ERRORS:
        return None
    return reader


def _hash_of(msgtype: str, recorded: str) -> str:
    return recorded or (typestore().hash_rihs01(msgtype) if known_type(msgtype) else "")


def _contents(path: str | Path, keep_open: bool = False) -> _Contents:
    """What the bag at ``path`` holds; ``keep_open``: a complete bag's rosbags reader stays
    open in ``reader`` for :func:`_messages` (opening one parses YAML: it is not cheap)."""
    root, mcap, has_metadata = _locate(path)
    reader = _open_reader(mcap, root, has_metadata)
    if reader is None:
        return _scan(_Contents(root, mcap, has_metadata, complete=False))
    contents = _Contents(root, mcap, has_metadata, complete=True)
    try:
        for conn in reader.connections:
            topic = contents.topics.setdefault(conn.topic, _Topic(conn.topic, conn.msgtype))
            topic.count += conn.msgcount
            topic.qos = topic.qos or list(conn.ext.offered_qos_profiles)
            topic.type_hash = topic.type_hash or _hash_of(conn.msgtype, conn.digest)
            topic.schema = topic.schema or conn.msgdef.data
        if reader.message_count:
            contents.start_ns, contents.end_ns = reader.start_time, reader.end_time - 1
    except BaseException:
        reader.close()
        raise
    if keep_open:
        contents.reader = reader
    else:
        reader.close()
    return contents


def _scan(contents: _Contents) -> _Contents:
    """Reads a file cut short with mcap's stream reader, up to its last complete chunk."""
    contents.size = contents.mcap.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, _Topic] = {}
    with open(contents.mcap, "rb") as handle:
        if handle.read(8) != _MAGIC:
            raise BagError(contents.mcap, "not an MCAP file (bad magic)")
        handle.seek(0)
        try:
            for record in StreamReader(handle, emit_chunks=True).records:
                at_end = handle.tell() >= contents.size
                if isinstance(record, (DataEnd, Footer)) or (at_end and not _whole(record)):
                    break
                inner = breakup_chunk(record, True) if isinstance(record, Chunk) else [record]
                for item in inner:
                    if isinstance(item, Schema):
                        schemas[item.id] = item
                    elif isinstance(item, Channel) and item.id not in channels:
                        channels[item.id] = _channel_topic(item, schemas.get(item.schema_id))
                    elif isinstance(item, Message) and item.channel_id in channels:
                        topic = channels[item.channel_id]
                        topic.count += 1
                        contents.scanned.append((item.log_time, topic.name, item.data))
                if isinstance(record, Chunk):
                    contents.chunk_count += 1
                    contents.compression = contents.compression or record.compression
                contents.good_end = handle.tell()
        except _READ_ERRORS:
            pass
    for topic in channels.values():
        known = contents.topics.setdefault(topic.name, topic)
        if known is not topic:
            known.count += topic.count
    contents.scanned.sort(key=itemgetter(0))
    if contents.scanned:
        contents.start_ns, contents.end_ns = contents.scanned[0][0], contents.scanned[-1][0]
    return contents


def _whole(record: object) -> bool:
    """Whether a record the file ends in is complete (only a chunk can tell: its size)."""
    if not isinstance(record, Chunk):
        return False
    _, length = get_chunk_data_stream(record, validate_crc=True)
    return length == record.uncompressed_size


def _channel_topic(channel: Channel, schema: Schema | None) -> _Topic:
    meta = channel.metadata
    return _Topic(channel.topic, schema.name if schema else "",
                  qos=parse_qos(meta.get("offered_qos_profiles", "")),
                  type_hash=_hash_of(schema.name if schema else "",
                                     meta.get("topic_type_hash", "")),
                  schema=schema.data.decode() if schema else "")


def _wanted(contents: _Contents, topics: Iterable[str] | None) -> set[str] | None:
    if topics is None:
        return None
    wanted = {topics} if isinstance(topics, str) else set(topics)
    missing = sorted(wanted - set(contents.topics))
    if missing:
        raise BagError(missing[0], f"topic not in bag {contents.root} "
                                   f"(topics: {sorted(contents.topics)})")
    return wanted


def _messages(contents: _Contents, wanted: set[str] | None) -> Iterator[BagMessage]:
    types = {name: topic.msgtype for name, topic in contents.topics.items()}
    if not contents.complete:
        for t_ns, topic, data in contents.scanned:
            if wanted is None or topic in wanted:
                yield BagMessage(topic, types[topic], t_ns, data)
        return
    reader, contents.reader = contents.reader, None
    assert reader is not None, "_contents(keep_open=True) gives a complete bag's reader"
    try:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if conns:
            for conn, t_ns, data in reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, t_ns, data)
    finally:
        reader.close()


def read_raw(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """The messages of a bag (all, or those of ``topics``) in log-time order, undecoded.

    ``path`` is the bag directory (or its .mcap file). Equal stamps keep their write order. A
    bag cut short by a crash is read up to its last complete chunk. Raises :class:`BagError` at
    once for a missing or foreign path and for a topic that is not in the bag. The bag file is
    open until the iterator is exhausted, closed or dropped.
    """
    contents = _contents(path, keep_open=True)
    try:
        wanted = _wanted(contents, topics)
    except BagError:
        _close(contents)
        raise
    return _messages(contents, wanted)


def read_messages(path: str | Path,
                  topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
    """Like :func:`read_raw`, each message paired with its rosbags (Jazzy) message object.

    Raises :class:`BagError` at once when a selected topic has a type unknown to the typestore.
    """
    contents = _contents(path, keep_open=True)
    try:
        wanted = _wanted(contents, topics)
        for name, topic in contents.topics.items():
            if wanted is None or name in wanted:
                _require_known_type(topic.msgtype, name)
    except BagError:
        _close(contents)
        raise
    return _decoded(_messages(contents, wanted))


def _close(contents: _Contents) -> None:
    if contents.reader is not None:
        contents.reader.close()
        contents.reader = None


def _decoded(messages: Iterator[BagMessage]) -> Iterator[tuple[BagMessage, object]]:
    decode = typestore().deserialize_cdr
    for message in messages:
        yield message, decode(message.data, message.msgtype)


def _summary_chunks(mcap: Path) -> tuple[str, int]:
    """(chunk compression, chunk count) from the summary of a complete MCAP file."""
    with open(mcap, "rb") as handle:
        summary = SeekingReader(handle).get_summary()
    indexes = summary.chunk_indexes if summary else []
    return next((i.compression for i in indexes), ""), len(indexes)


def bag_info(path: str | Path) -> dict[str, Any]:
    """What is in a bag: topics with type, count and QoS, time span, file state."""
    contents = _contents(path)
    if contents.complete:
        contents.compression, contents.chunk_count = _summary_chunks(contents.mcap)
    count = contents.message_count
    return {
        "path": str(contents.root),
        "file": str(contents.mcap),
        "complete": contents.complete,
        "has_metadata_yaml": contents.has_metadata,
        "compression": contents.compression,
        "chunk_count": contents.chunk_count,
        "message_count": count,
        "start_ns": contents.start_ns if count else 0,
        "end_ns": contents.end_ns if count else 0,
        "duration_ns": contents.end_ns - contents.start_ns if count else 0,
        "topics": {t.name: {"type": t.msgtype, "count": t.count,
                            "offered_qos_profiles": dump_qos_v9(t.qos),
                            "type_description_hash": t.type_hash}
                   for t in contents.topics.values()},
    }


# --------------------------------------------------------------------------- repair

def _embedded_metadata(mcap: Path) -> dict[str, Any] | None:
    """The rosbag2 metadata record of a complete MCAP file (what metadata.yaml holds)."""
    with open(mcap, "rb") as handle:
        for record in SeekingReader(handle).iter_metadata():
            if record.name == "rosbag2" and "serialized_metadata" in record.metadata:
                info = yaml.safe_load(record.metadata["serialized_metadata"])
                if isinstance(info, dict) and "topics_with_message_count" in info:
                    info["relative_file_paths"] = [mcap.name]
                    for entry in info.get("files") or []:
                        entry["path"] = mcap.name
                    return info
    return None


def _rewrite(contents: _Contents) -> tuple[Path, Path]:
    """Copies every readable message into a new complete bag beside the damaged file, keeps the
    damaged file as ``<file>.damaged``, moves the new MCAP file and metadata.yaml into the bag
    directory. Returns (new MCAP path, damaged copy)."""
    work = contents.root / _REPAIR_DIR
    shutil.rmtree(work, ignore_errors=True)
    target = work / contents.root.name
    writer = _open_writer(target, "zstd" if contents.compression else "none", DEFAULT_CHUNK_SIZE)
    try:
        conns = {}
        for topic in contents.topics.values():
            if not topic.type_hash:
                raise BagError(topic.name, f"cannot repair: type '{topic.msgtype}' has no "
                                           "recorded hash and is not in the Jazzy typestore")
            conns[topic.name] = writer.add_connection(
                topic.name, topic.msgtype, msgdef=topic.schema or message_definition(topic.msgtype)[0],
                rihs01=topic.type_hash, offered_qos_profiles=topic.qos)
        for message in _messages(contents, None):
            writer.write(conns[message.topic], message.t_ns, message.data)
        writer.close()
    except BaseException:
        writer.abort()
        shutil.rmtree(work, ignore_errors=True)
        raise
    final = contents.root / f"{contents.root.name}.mcap"
    damaged = _keep_damaged(contents.mcap)
    os.replace(target / f"{target.name}.mcap", final)
    if contents.mcap != final:
        contents.mcap.unlink()
    os.replace(target / METADATA_FILE, contents.root / METADATA_FILE)
    shutil.rmtree(work)
    return final, damaged


def _keep_damaged(original: Path) -> Path:
    damaged = original.with_name(original.name + DAMAGED_SUFFIX)
    n = 1
    while damaged.exists():
        damaged = original.with_name(f"{original.name}{DAMAGED_SUFFIX}.{n}")
        n += 1
    os.link(original, damaged)
    return damaged


def repair_bag(path: str | Path) -> dict[str, Any]:
    """Makes a bag cut short (no summary, no metadata.yaml, a partial last chunk) complete.

    Every message of the complete chunks is rewritten, in log-time order and byte for byte,
    into a new bag file ``<bag>.mcap`` with a new metadata.yaml; the damaged original is kept
    beside it as ``<file>.damaged``. A complete bag is left as it is (a missing metadata.yaml is
    written from the copy the MCAP file holds). Returns what was recovered.
    """
    contents = _contents(path, keep_open=True)
    try:
        if contents.complete:
            contents.compression, contents.chunk_count = _summary_chunks(contents.mcap)
        report: dict[str, Any] = {"path": str(contents.root), "file": str(contents.mcap),
                                  "was_complete": contents.complete, "damaged_copy": None,
                                  "bytes_dropped": 0 if contents.complete
                                  else contents.size - contents.good_end,
                                  "chunks_recovered": contents.chunk_count}
        rewrite = not contents.complete
        if contents.complete and not contents.has_metadata:
            metadata = _embedded_metadata(contents.mcap)
            rewrite = metadata is None
            if metadata is not None:
                text = yaml.safe_dump({"rosbag2_bagfile_information": metadata},
                                      sort_keys=False)
                (contents.root / METADATA_FILE).write_text(text, encoding="utf-8")
        if rewrite:
            final, damaged = _rewrite(contents)
            report.update(file=str(final), damaged_copy=str(damaged))
    finally:
        _close(contents)
    if rewrite:
        contents = _contents(contents.root)
    report.update(message_count=contents.message_count, start_ns=contents.start_ns,
                  duration_ns=contents.end_ns - contents.start_ns,
                  topics={t.name: t.count for t in contents.topics.values()})
    return report
