"""Rosbag2 bags with MCAP storage: write raw CDR, read it back fast, repair a bag cut short.

A bag is a directory holding ``metadata.yaml`` (rosbag2 format version 9) and one
``<name>_0.mcap`` file (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` channels, chunk
compression zstd or lz4, with chunk and message indexes, statistics and summary), the layout
``ros2 bag record`` produces on Jazzy, so ``ros2 bag info/play``, Foxglove, PlotJuggler, the
``mcap`` tools and ``rosbags`` all open it.

Crash safety: every finished chunk is handed to the operating system at once, so a recorder
killed with SIGKILL loses at most the chunk in progress (``chunk_size`` bytes of messages).
:func:`read_raw` reads such a bag up to its last complete chunk and :func:`repair_bag` rewrites
it into a complete one.

No rclpy here: message definitions and (de)serialisation come from the rosbags typestore of
ROS 2 Jazzy.
"""
from __future__ import annotations

import functools
import os
import struct
import threading
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from operator import itemgetter
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable, Iterator, Mapping, Sequence, Union

import lz4.frame
import yaml
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType
from mcap.writer import Writer as _McapWriter
from rosbags.typesys import Stores, get_typestore

from exo_afoftsmc.errors import BagError

__all__ = [
    "BagMessage",
    "BagWriter",
    "QOS_PRESETS",
    "bag_info",
    "dump_qos",
    "qos_profile",
    "read_messages",
    "read_raw",
    "repair_bag",
    "serialize",
    "typestore",
]

ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_IDENTIFIER = "mcap"
MCAP_PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_FILE = "metadata.yaml"
DAMAGED_SUFFIX = ".damaged"
DEFAULT_CHUNK_SIZE = 1 << 20
LIBRARY = f"exo_afoftsmc.bag_io; {LIBRARY_IDENTIFIER}"

_MAGIC = b"\x89MCAP0\r\n"
_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_U64 = struct.Struct("<Q")
_TIME_LIMIT = 1 << 64

QosSpec = Union[str, Mapping[str, Any], Sequence[Mapping[str, Any]]]
_RawMessage = tuple  # (log_time_ns, channel_id, sequence, publish_time_ns, data)


# --------------------------------------------------------------------------- QoS profiles

_INFINITE = {"sec": 9223372036, "nsec": 854775807}
_POLICIES = {
    "history": ("keep_last", "keep_all", "system_default", "unknown"),
    "reliability": ("reliable", "best_effort", "system_default", "best_available", "unknown"),
    "durability": ("volatile", "transient_local", "system_default", "best_available", "unknown"),
    "liveliness": ("automatic", "manual_by_topic", "system_default", "best_available", "unknown"),
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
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


def _duration(name: str, value: Any) -> dict[str, int]:
    if isinstance(value, Mapping) and set(value) == {"sec", "nsec"}:
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        if value >= _INFINITE["sec"] * 10**9 + _INFINITE["nsec"]:
            return dict(_INFINITE)
        return {"sec": value // 10**9, "nsec": value % 10**9}
    raise BagError(f"qos.{name}", f"must be {{sec, nsec}} or nanoseconds >= 0, got {value!r}")


def qos_profile(spec: str | Mapping[str, Any]) -> dict[str, Any]:
    """A complete rosbag2 (format 9) QoS profile from a preset name or a partial mapping.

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
    merged: dict[str, Any] = {
        **QOS_PRESETS["reliable"], "deadline": _INFINITE, "lifespan": _INFINITE,
        "liveliness": "automatic", "liveliness_lease_duration": _INFINITE,
        "avoid_ros_namespace_conventions": False, **spec,
    }
    for name, allowed in _POLICIES.items():
        if merged[name] not in allowed:
            raise BagError(f"qos.{name}", f"must be one of {allowed}, got {merged[name]!r}")
    depth = merged["depth"]
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise BagError("qos.depth", f"must be an integer >= 0, got {depth!r}")
    for name in _DURATIONS:
        merged[name] = _duration(name, merged[name])
    merged["avoid_ros_namespace_conventions"] = bool(merged["avoid_ros_namespace_conventions"])
    return {key: merged[key] for key in _QOS_KEYS}


def dump_qos(profiles: QosSpec) -> str:
    """The ``offered_qos_profiles`` string rosbag2 stores: a YAML list of profiles."""
    if isinstance(profiles, (str, Mapping)):
        profiles = [profiles]
    return yaml.safe_dump([qos_profile(p) for p in profiles], sort_keys=False,
                          default_flow_style=False)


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


@functools.cache
def _definition(msgtype: str) -> tuple[str, str]:
    """(full ros2msg definition text with its dependencies, RIHS01 type hash)."""
    store = typestore()
    if msgtype not in store.fielddefs:
        raise BagError(msgtype, "message type not in the ROS 2 Jazzy typestore")
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)


def known_type(msgtype: str) -> bool:
    """Whether the Jazzy typestore defines ``msgtype`` (``pkg/msg/Type``)."""
    return msgtype in typestore().fielddefs


def _require_known_type(msgtype: str, topic: str) -> None:
    if msgtype not in typestore().fielddefs:
        raise BagError(topic, f"message type '{msgtype}' is not in the ROS 2 Jazzy typestore")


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


# --------------------------------------------------------------------------- metadata.yaml

@dataclass
class _TopicStat:
    """What metadata.yaml says of one topic."""

    name: str
    msgtype: str
    qos: str
    type_hash: str
    count: int = 0


def _bag_metadata(file_name: str, topics: Iterable[_TopicStat], start_ns: int, end_ns: int,
                  custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The rosbag2 ``BagMetadata`` mapping, format version 9, one MCAP file."""
    topics = list(topics)
    count = sum(t.count for t in topics)
    start, duration = (start_ns, end_ns - start_ns) if count else (0, 0)
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": STORAGE_IDENTIFIER,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                "serialization_format": MESSAGE_ENCODING,
                                "offered_qos_profiles": _qos_list(t.qos),
                                "type_description_hash": t.type_hash},
             "message_count": t.count}
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": dict(custom_data or {}),
        "ros_distro": ROS_DISTRO,
    }


def _qos_list(dumped: str) -> list[dict[str, Any]]:
    """The profiles of an ``offered_qos_profiles`` string (format 9 metadata holds a list)."""
    try:
        profiles = yaml.safe_load(dumped) if dumped else []
    except yaml.YAMLError:
        return []
    return profiles if isinstance(profiles, list) else []


def _dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=1 << 16)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _write_metadata_yaml(bag_dir: Path, metadata: Mapping[str, Any]) -> Path:
    path = bag_dir / METADATA_FILE
    _write_atomic(path, _dump_yaml({"rosbag2_bagfile_information": dict(metadata)}))
    return path


def _load_metadata_yaml(path: Path) -> dict[str, Any]:
    try:
        loaded = yaml.safe_load(path.read_text(encoding="utf-8"))
        info = loaded["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(path, f"unreadable rosbag2 metadata ({exc})") from None
    if not isinstance(info, dict):
        raise BagError(path, "rosbag2_bagfile_information is not a mapping")
    return info


# --------------------------------------------------------------------------- writing

class _DirectFile:
    """A new binary file without a user-space buffer: each write reaches the OS at once."""

    def __init__(self, path: Path) -> None:
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise BagError(path, "already exists; refusing to overwrite") from None
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
            self._pos += written
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self, sync: bool = True) -> None:
        if self._fd < 0:
            return
        if sync:
            os.fsync(self._fd)
        os.close(self._fd)
        self._fd = -1


def _check_options(where: Path, compression: str, chunk_size: int) -> None:
    if compression not in _COMPRESSIONS:
        raise BagError(where, f"compression must be one of {sorted(_COMPRESSIONS)}, "
                              f"got {compression!r}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise BagError(where, f"chunk_size must be a positive integer, got {chunk_size!r}")


class _McapFile:
    """One ros2-profile MCAP file being written, with per-topic message counts."""

    def __init__(self, path: Path, compression: str, chunk_size: int) -> None:
        _check_options(path, compression, chunk_size)
        self.path = path
        self.compression = compression
        self._file = _DirectFile(path)
        self._mcap = _McapWriter(self._file, chunk_size=chunk_size,
                                 compression=_COMPRESSIONS[compression],
                                 index_types=IndexType.ALL, use_chunking=True,
                                 use_statistics=True, use_summary_offsets=True)
        self._mcap.start(profile=MCAP_PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self.topics: dict[int, _TopicStat] = {}
        self.start_ns: int | None = None
        self.end_ns = 0

    def add_channel(self, stat: _TopicStat, schema_text: bytes) -> int:
        schema_id = self._schemas.get(stat.msgtype)
        if schema_id is None:
            schema_id = self._mcap.register_schema(stat.msgtype, SCHEMA_ENCODING, schema_text)
            self._schemas[stat.msgtype] = schema_id
        channel_id = self._mcap.register_channel(
            stat.name, MESSAGE_ENCODING, schema_id,
            {"offered_qos_profiles": stat.qos, "topic_type_hash": stat.type_hash})
        self.topics[channel_id] = stat
        return channel_id

    def add_message(self, channel_id: int, log_ns: int, data: bytes,
                    publish_ns: int | None = None, sequence: int | None = None) -> None:
        stat = self.topics[channel_id]
        if sequence is None:
            sequence = stat.count & 0xFFFFFFFF
        self._mcap.add_message(channel_id=channel_id, log_time=log_ns, data=data,
                               publish_time=log_ns if publish_ns is None else publish_ns,
                               sequence=sequence)
        stat.count += 1
        if self.start_ns is None or log_ns < self.start_ns:
            self.start_ns = log_ns
        if log_ns > self.end_ns:
            self.end_ns = log_ns

    def metadata(self, file_name: str, custom_data: Mapping[str, str] | None = None,
                 ) -> dict[str, Any]:
        return _bag_metadata(file_name, self.topics.values(), self.start_ns or 0, self.end_ns,
                             custom_data)

    def finish(self, metadata: Mapping[str, Any]) -> None:
        """Last chunk, the rosbag2 metadata record, summary, indexes, footer; then close."""
        self._mcap.flush()
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(dict(metadata))})
        self._mcap.finish()
        self._file.close()

    def abandon(self) -> None:
        self._file.close(sync=False)


class BagWriter:
    """Writes one rosbag2 bag (MCAP storage) from raw CDR messages.

    ``path`` is the bag directory; it must not exist yet (an empty directory is accepted).
    ``compression`` is the MCAP chunk compression (``zstd``, ``lz4`` or ``none``); at most
    ``chunk_size`` bytes of messages are held in memory, and lost if the process is killed.
    Use as a context manager, or call :meth:`close` (idempotent). Thread-safe.
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 custom_data: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        _check_options(self.path, compression, chunk_size)
        self._claim_directory()
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._file = _McapFile(self.mcap_path, compression, chunk_size)
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self._closed = False

    def _claim_directory(self) -> None:
        if self.path.exists() and not (self.path.is_dir() and not any(self.path.iterdir())):
            raise BagError(self.path, "already exists; refusing to overwrite a bag")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(self.path, f"cannot create the bag directory ({exc})") from None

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
        return {stat.name: stat.count for stat in self._file.topics.values()}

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
        text, rihs01 = _definition(msgtype)
        stat = _TopicStat(topic, msgtype, dump_qos(qos), type_hash or rihs01)
        with self._lock:
            self._check_open()
            if topic in self._channels:
                return self._existing_channel(topic, msgtype)
            channel_id = self._file.add_channel(stat, text.encode())
            self._channels[topic] = channel_id
            return channel_id

    def _existing_channel(self, topic: str, msgtype: str) -> int:
        channel_id = self._channels[topic]
        known = self._file.topics[channel_id].msgtype
        if known != msgtype:
            raise BagError(topic, f"already added with type {known}, not {msgtype}")
        return channel_id

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """Appends one raw CDR message, stamped ``t_ns`` (log and publish time), as is."""
        with self._lock:
            channel_id = self._channels.get(topic)
            if (channel_id is None or self._closed or type(t_ns) is not int
                    or not 0 <= t_ns < _TIME_LIMIT
                    or not isinstance(data, (bytes, bytearray, memoryview))):
                self._reject(topic, t_ns, data)
            self._file.add_message(channel_id, t_ns, data)

    def _reject(self, topic: str, t_ns: object, data: object) -> None:
        self._check_open()
        if topic not in self._channels:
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
            metadata = self._file.metadata(self.mcap_path.name, self._custom_data)
            try:
                self._file.finish(metadata)
            except BaseException:
                self._file.abandon()
                raise
            _write_metadata_yaml(self.path, metadata)


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, type, log time (ns) and the raw CDR bytes."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


class _CorruptRecord(Exception):
    """A record of the MCAP file cannot be decoded."""


@dataclass
class _Segment:
    """A run of messages that is read at once: a chunk, or loose messages outside chunks."""

    offset: int
    start: int
    end: int
    channels: frozenset[int] | None = None
    preloaded: list[_RawMessage] | None = None


@dataclass
class _ChannelInfo:
    topic: str
    msgtype: str
    schema: bytes
    metadata: dict[str, str]


@dataclass
class _Layout:
    """Where the messages of one MCAP file are, from its summary or from a scan."""

    path: Path
    complete: bool
    channels: dict[int, _ChannelInfo] = field(default_factory=dict)
    segments: list[_Segment] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    compression: str = ""
    good_end: int = 0
    size: int = 0


@dataclass(frozen=True)
class _BagFiles:
    root: Path
    mcap: Path
    metadata: dict[str, Any] | None


def _locate(path: str | Path) -> _BagFiles:
    """The bag directory and its MCAP file, with metadata.yaml when present."""
    root = Path(path)
    if not root.exists():
        raise BagError(root, "no such bag (path does not exist)")
    if root.is_file():
        if root.suffix != ".mcap":
            raise BagError(root, "not a rosbag2 bag: expected a bag directory or an .mcap file")
        return _BagFiles(root.parent, root, None)
    meta_path = root / METADATA_FILE
    if meta_path.exists():
        return _from_metadata(root, _load_metadata_yaml(meta_path))
    found = sorted(root.glob("*.mcap"))
    if not found:
        raise BagError(root, "not a rosbag2 directory: no metadata.yaml and no .mcap file")
    if len(found) > 1:
        raise BagError(root, f"several .mcap files and no metadata.yaml: {[p.name for p in found]}")
    return _BagFiles(root, found[0], None)


def _from_metadata(root: Path, meta: dict[str, Any]) -> _BagFiles:
    storage = meta.get("storage_identifier")
    if storage != STORAGE_IDENTIFIER:
        raise BagError(root, f"storage '{storage}' is not supported (only mcap)")
    if meta.get("compression_mode"):
        raise BagError(root, f"rosbag2 {meta['compression_mode']} compression is not supported")
    files = meta.get("relative_file_paths") or []
    if len(files) != 1:
        raise BagError(root, f"expected exactly one storage file, metadata.yaml lists {files}")
    mcap_path = root / Path(files[0]).name
    if not mcap_path.is_file():
        raise BagError(mcap_path, "storage file listed in metadata.yaml is missing")
    return _BagFiles(root, mcap_path, meta)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise _CorruptRecord(f"unsupported chunk compression '{compression}'")


def _chunk_content(body: bytes) -> tuple[int, int, str, bytes]:
    """(start_ns, end_ns, compression, decompressed records) of a Chunk record body."""
    try:
        start, end, size, crc, name_len = _CHUNK_HEAD.unpack_from(body, 0)
        compression = body[32:32 + name_len].decode()
        (data_len,) = _U64.unpack_from(body, 32 + name_len)
        data = body[40 + name_len:40 + name_len + data_len]
        if len(data) != data_len:
            raise _CorruptRecord("chunk data is cut short")
        records = _decompress(compression, data, size)
    except (struct.error, UnicodeDecodeError, zstandard.ZstdError, RuntimeError) as exc:
        raise _CorruptRecord(f"chunk cannot be decoded ({exc})") from None
    if len(records) != size or (crc and zlib.crc32(records) != crc):
        raise _CorruptRecord("chunk size or CRC mismatch")
    return start, end, compression, records


def _parse_records(buf: bytes, wanted: frozenset[int] | None,
                   on_definition: Callable[[int, bytes], None] | None) -> list[_RawMessage]:
    """Messages (log, channel, sequence, publish, data) of a run of records, in file order."""
    messages: list[_RawMessage] = []
    append = messages.append
    unpack_record = _RECORD_HEAD.unpack_from
    unpack_message = _MESSAGE_HEAD.unpack_from
    message_op = Opcode.MESSAGE
    offset, size = 0, len(buf)
    try:
        while offset < size:
            opcode, length = unpack_record(buf, offset)
            body = offset + 9
            offset = body + length
            if opcode == message_op:
                channel, sequence, log_time, publish_time = unpack_message(buf, body)
                if wanted is None or channel in wanted:
                    append((log_time, channel, sequence, publish_time, buf[body + 22:offset]))
            elif on_definition is not None and opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                on_definition(opcode, buf[body:offset])
    except (struct.error, McapError, UnicodeDecodeError) as exc:
        raise _CorruptRecord(f"undecodable record ({exc})") from None
    if offset != size:
        raise _CorruptRecord("records overrun their chunk")
    return messages


class _Definitions:
    """Schemas and channels met while scanning a file without a usable summary."""

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, _ChannelInfo] = {}

    def add(self, opcode: int, body: bytes) -> None:
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(stream)
            self.schemas[schema.id] = schema
            return
        channel = Channel.read(stream)
        schema = self.schemas.get(channel.schema_id)
        if schema is None and channel.schema_id != 0:
            raise _CorruptRecord(f"channel {channel.topic} refers to an unknown schema")
        self.channels[channel.id] = _channel_info(channel, schema)


def _channel_info(channel: Channel, schema: Schema | None) -> _ChannelInfo:
    return _ChannelInfo(channel.topic, schema.name if schema else "",
                        schema.data if schema else b"", dict(channel.metadata))


def _read_record(handle: BinaryIO, offset: int, size: int) -> tuple[int, bytes] | None:
    """(opcode, body) of the record at ``offset``, or None if the file ends inside it."""
    if offset + 9 > size:
        return None
    handle.seek(offset)
    opcode, length = _RECORD_HEAD.unpack(handle.read(9))
    if offset + 9 + length > size:
        return None
    body = handle.read(length)
    return (opcode, body) if len(body) == length else None


def _check_magic(handle: BinaryIO, path: Path) -> None:
    if handle.read(8) != _MAGIC:
        raise BagError(path, "not an MCAP file (bad magic)")


def _layout_from_summary(handle: BinaryIO, path: Path, size: int) -> _Layout | None:
    """The layout read from the summary section, or None when the file has no usable one."""
    if size < 16 + 29:
        return None
    handle.seek(size - 8)
    if handle.read(8) != _MAGIC:
        return None
    handle.seek(0)
    try:
        summary = SeekingReader(handle).get_summary()
    except (McapError, struct.error, ValueError, KeyError, UnicodeDecodeError):
        return None
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    if stats.message_count and not summary.chunk_indexes:
        return None
    layout = _Layout(path, True, size=size, good_end=size,
                     counts=dict(stats.channel_message_counts),
                     start_ns=stats.message_start_time, end_ns=stats.message_end_time)
    for channel_id, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        layout.channels[channel_id] = _channel_info(channel, schema)
    for index in summary.chunk_indexes:
        channels = frozenset(index.message_index_offsets) or None
        layout.segments.append(_Segment(index.chunk_start_offset, index.message_start_time,
                                        index.message_end_time, channels))
        layout.compression = layout.compression or index.compression
    return layout


def _scan_layout(handle: BinaryIO, path: Path, size: int) -> _Layout:
    """The layout of a file read record by record, up to its first incomplete record."""
    layout = _Layout(path, False, size=size)
    scan = _Scan(layout)
    offset = 8
    while (record := _read_record(handle, offset, size)) is not None:
        opcode, body = record
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            break
        try:
            scan.record(offset, opcode, body)
        except _CorruptRecord:
            break
        offset += 9 + len(body)
    scan.close_loose()
    layout.good_end = offset
    layout.channels = scan.definitions.channels
    if layout.segments:
        layout.start_ns = min(s.start for s in layout.segments)
        layout.end_ns = max(s.end for s in layout.segments)
    return layout


class _Scan:
    """Builds a layout from records met one by one (chunks, or messages outside chunks)."""

    def __init__(self, layout: _Layout) -> None:
        self.layout = layout
        self.definitions = _Definitions()
        self.loose: list[_RawMessage] = []
        self.loose_offset = 0

    def record(self, offset: int, opcode: int, body: bytes) -> None:
        if opcode == Opcode.CHUNK:
            self.close_loose()
            start, end, compression, records = _chunk_content(body)
            messages = _parse_records(records, None, self.definitions.add)
            if messages:
                self._count(messages)
                channels = frozenset(m[1] for m in messages)
                self.layout.segments.append(_Segment(offset, start, end, channels))
            self.layout.compression = self.layout.compression or compression
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            messages = _parse_records(_RECORD_HEAD.pack(opcode, len(body)) + body, None,
                                      self.definitions.add)
            if messages and not self.loose:
                self.loose_offset = offset
            self._count(messages)
            self.loose.extend(messages)

    def _count(self, messages: list[_RawMessage]) -> None:
        counts = self.layout.counts
        for message in messages:
            counts[message[1]] = counts.get(message[1], 0) + 1

    def close_loose(self) -> None:
        if not self.loose:
            return
        times = [m[0] for m in self.loose]
        self.layout.segments.append(_Segment(self.loose_offset, min(times), max(times),
                                             frozenset(m[1] for m in self.loose), self.loose))
        self.loose = []


def _layout(path: Path) -> _Layout:
    try:
        size = path.stat().st_size
        with open(path, "rb") as handle:
            _check_magic(handle, path)
            return _layout_from_summary(handle, path, size) or _scan_layout(handle, path, size)
    except OSError as exc:
        raise BagError(path, f"cannot read ({exc})") from None


def _clusters(segments: list[_Segment]) -> Iterator[list[_Segment]]:
    """Groups of segments whose time ranges overlap; groups follow each other in time."""
    cluster: list[_Segment] = []
    max_end, max_offset = -1, -1
    for segment in sorted(segments, key=lambda s: (s.start, s.offset)):
        after = segment.start > max_end or (segment.start == max_end
                                            and segment.offset > max_offset)
        if cluster and after:
            yield cluster
            cluster = []
        cluster.append(segment)
        max_end = max(max_end, segment.end)
        max_offset = max(max_offset, segment.offset)
    if cluster:
        yield cluster


def _segment_messages(handle: BinaryIO, segment: _Segment, size: int,
                      wanted: frozenset[int] | None) -> list[_RawMessage]:
    if segment.preloaded is not None:
        return [m for m in segment.preloaded if wanted is None or m[1] in wanted]
    record = _read_record(handle, segment.offset, size)
    if record is None or record[0] != Opcode.CHUNK:
        raise _CorruptRecord(f"no chunk at offset {segment.offset}")
    return _parse_records(_chunk_content(record[1])[3], wanted, None)


def _iter_ordered(layout: _Layout, wanted: frozenset[int] | None) -> Iterator[_RawMessage]:
    """Raw messages in log-time order (ties in file order), one group of chunks in memory."""
    segments = [s for s in layout.segments
                if wanted is None or s.channels is None or s.channels & wanted]
    with open(layout.path, "rb") as handle:
        for cluster in _clusters(segments):
            messages: list[_RawMessage] = []
            for segment in sorted(cluster, key=lambda s: s.offset):
                try:
                    messages.extend(_segment_messages(handle, segment, layout.size, wanted))
                except _CorruptRecord as exc:
                    raise BagError(layout.path, str(exc)) from None
            messages.sort(key=itemgetter(0))
            yield from messages


def _open_layout(path: str | Path) -> tuple[_BagFiles, _Layout]:
    files = _locate(path)
    return files, _layout(files.mcap)


def _wanted_channels(files: _BagFiles, layout: _Layout,
                     topics: Iterable[str] | None) -> frozenset[int] | None:
    if topics is None:
        return None
    if isinstance(topics, str):
        topics = [topics]
    by_topic: dict[str, list[int]] = {}
    for channel_id, info in layout.channels.items():
        by_topic.setdefault(info.topic, []).append(channel_id)
    wanted: set[int] = set()
    for topic in topics:
        if topic not in by_topic:
            raise BagError(topic, f"topic not in bag {files.root} "
                                  f"(topics: {sorted(by_topic)})")
        wanted.update(by_topic[topic])
    return frozenset(wanted)


def read_raw(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """The messages of a bag (all, or those of ``topics``) in log-time order, undecoded.

    ``path`` is the bag directory (or its .mcap file). A bag cut short by a crash is read up to
    its last complete chunk. Raises :class:`BagError` at once for a missing or foreign path and
    for a topic that is not in the bag.
    """
    files, layout = _open_layout(path)
    wanted = _wanted_channels(files, layout, topics)
    return _bag_messages(layout, wanted)


def _bag_messages(layout: _Layout, wanted: frozenset[int] | None) -> Iterator[BagMessage]:
    names = {cid: (info.topic, info.msgtype) for cid, info in layout.channels.items()}
    for log_time, channel, _, _, data in _iter_ordered(layout, wanted):
        topic, msgtype = names[channel]
        yield BagMessage(topic, msgtype, log_time, data)


def read_messages(path: str | Path,
                  topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
    """Like :func:`read_raw`, each message paired with its rosbags (Jazzy) message object.

    Raises :class:`BagError` at once when a selected topic has a type unknown to the typestore.
    """
    files, layout = _open_layout(path)
    wanted = _wanted_channels(files, layout, topics)
    for channel_id, info in layout.channels.items():
        if wanted is None or channel_id in wanted:
            _require_known_type(info.msgtype, info.topic)
    return _decoded(_bag_messages(layout, wanted))


def _decoded(messages: Iterator[BagMessage]) -> Iterator[tuple[BagMessage, object]]:
    decode = typestore().deserialize_cdr
    for message in messages:
        yield message, decode(message.data, message.msgtype)


def _topic_stats(layout: _Layout) -> dict[int, _TopicStat]:
    return {cid: _TopicStat(info.topic, info.msgtype,
                            info.metadata.get("offered_qos_profiles", ""),
                            info.metadata.get("topic_type_hash", ""), layout.counts.get(cid, 0))
            for cid, info in sorted(layout.channels.items())}


def bag_info(path: str | Path) -> dict[str, Any]:
    """What is in a bag: topics with type, count and QoS, time span, file state."""
    files, layout = _open_layout(path)
    topics = {
        stat.name: {"type": stat.msgtype, "count": stat.count,
                    "offered_qos_profiles": _qos_list(stat.qos),
                    "type_description_hash": stat.type_hash}
        for stat in _topic_stats(layout).values()
    }
    count = sum(layout.counts.values())
    return {
        "path": str(files.root),
        "file": str(files.mcap),
        "complete": layout.complete,
        "has_metadata_yaml": files.metadata is not None,
        "compression": layout.compression,
        "chunk_count": len(layout.segments),
        "message_count": count,
        "start_ns": layout.start_ns if count else 0,
        "end_ns": layout.end_ns if count else 0,
        "duration_ns": layout.end_ns - layout.start_ns if count else 0,
        "topics": topics,
    }


# --------------------------------------------------------------------------- repair

def _bag_root_for_repair(path: str | Path) -> _BagFiles:
    root = Path(path)
    if root.is_dir() and (root / METADATA_FILE).exists():
        try:
            return _locate(root)
        except BagError:
            found = sorted(root.glob("*.mcap"))
            if len(found) == 1:
                return _BagFiles(root, found[0], None)
            raise
    return _locate(root)


def _rewrite(layout: _Layout, target: Path, final_name: str) -> dict[str, Any]:
    """Copies every readable message of ``layout`` into a new complete file at ``target``."""
    writer = _McapFile(target, layout.compression or "zstd", DEFAULT_CHUNK_SIZE)
    try:
        new_ids = {}
        for cid, stat in _topic_stats(layout).items():
            stat.count = 0
            new_ids[cid] = writer.add_channel(stat, layout.channels[cid].schema)
        for log_time, channel, sequence, publish_time, data in _iter_ordered(layout, None):
            writer.add_message(new_ids[channel], log_time, data, publish_time, sequence)
        metadata = writer.metadata(final_name)
        writer.finish(metadata)
    except BaseException:
        writer.abandon()
        target.unlink(missing_ok=True)
        raise
    return metadata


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
    into a new MCAP file that atomically replaces the damaged one; the damaged original is kept
    beside it as ``<file>.damaged``. metadata.yaml is (re)written. A complete bag is left as it
    is (only a missing metadata.yaml is written). Returns what was recovered.
    """
    files = _bag_root_for_repair(path)
    layout = _layout(files.mcap)
    report: dict[str, Any] = {"path": str(files.root), "file": str(files.mcap),
                              "was_complete": layout.complete, "damaged_copy": None,
                              "bytes_dropped": layout.size - layout.good_end
                              if not layout.complete else 0,
                              "chunks_recovered": len(layout.segments)}
    if layout.complete:
        metadata = _bag_metadata(files.mcap.name, _topic_stats(layout).values(), layout.start_ns,
                                 layout.end_ns)
        if files.metadata is None:
            _write_metadata_yaml(files.root, metadata)
    else:
        target = files.mcap.with_name(files.mcap.name + ".repairing")
        target.unlink(missing_ok=True)
        metadata = _rewrite(layout, target, files.mcap.name)
        report["damaged_copy"] = str(_keep_damaged(files.mcap))
        os.replace(target, files.mcap)
        _write_metadata_yaml(files.root, metadata)
    report.update(
        message_count=metadata["message_count"],
        start_ns=metadata["starting_time"]["nanoseconds_since_epoch"],
        duration_ns=metadata["duration"]["nanoseconds"],
        topics={t["topic_metadata"]["name"]: t["message_count"]
                for t in metadata["topics_with_message_count"]},
    )
    return report
