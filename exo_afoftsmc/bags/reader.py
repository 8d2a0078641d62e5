"""Reading rosbag2 bags with MCAP storage: contents, raw CDR in log-time order, decoded.

Complete bags are read with rosbags' :class:`rosbags.rosbag2.Reader` (log-time order, equal
stamps in write order). A bag cut short by a crash (no summary, maybe no metadata.yaml, a
partial last chunk) is scanned with mcap's stream reader up to its last complete chunk, and
read the same way; :mod:`exo_afoftsmc.bags.repair` makes it complete.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple

import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

from exo_afoftsmc.bags.message_types import require_known_type, type_hash, typestore
from exo_afoftsmc.base.errors import BagError

__all__ = ["METADATA_FILE", "BagContents", "BagMessage", "BagTopic", "bag_contents", "bag_info",
           "read_messages", "read_raw"]

METADATA_FILE = "metadata.yaml"
_MAGIC = b"\x89MCAP0\r\n"
# What a damaged MCAP file makes rosbags' reader or mcap's stream reader raise.
_READ_ERRORS = (ReaderError, McapError, OSError, struct.error, ValueError, KeyError, IndexError,
                TypeError, RuntimeError, zstandard.ZstdError)


class BagMessage(NamedTuple):
    """One recorded message: topic, type, log time (ns) and the raw CDR bytes (immutable; a
    named tuple because a bag holds millions and these are built fastest)."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


@dataclass
class BagTopic:
    """One topic of a bag as the readers see it."""

    name: str
    msgtype: str
    count: int = 0
    qos: list[Qos] = field(default_factory=list)
    type_hash: str = ""
    schema: str = ""


@dataclass
class BagContents:
    """What a bag holds: from rosbags' reader (complete) or a stream scan (cut short)."""

    root: Path
    mcap: Path
    has_metadata: bool
    complete: bool
    topics: dict[str, BagTopic] = field(default_factory=dict)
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

    def count_chunks(self) -> None:
        """Sets ``compression`` and ``chunk_count`` of a complete bag from its MCAP summary
        (a scan of a bag cut short sets them as it goes)."""
        if not self.complete:
            return
        with open(self.mcap, "rb") as handle:
            summary = SeekingReader(handle).get_summary()
        indexes = summary.chunk_indexes if summary else []
        self.compression = next((i.compression for i in indexes), "")
        self.chunk_count = len(indexes)

    def messages(self, wanted: set[str] | None = None) -> Iterator[BagMessage]:
        """The messages of the ``wanted`` topics (None: all) in log-time order; takes over and
        finally closes the open reader of a complete bag (``bag_contents(keep_open=True)``)."""
        types = {name: topic.msgtype for name, topic in self.topics.items()}
        if not self.complete:
            for t_ns, topic, data in self.scanned:
                if wanted is None or topic in wanted:
                    yield BagMessage(topic, types[topic], t_ns, data)
            return
        reader, self.reader = self.reader, None
        assert reader is not None, "bag_contents(keep_open=True) gives a complete bag's reader"
        try:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if conns:
                for conn, t_ns, data in reader.messages(connections=conns):
                    yield BagMessage(conn.topic, conn.msgtype, t_ns, data)
        finally:
            reader.close()

    def close(self) -> None:
        """Closes the reader kept open, if any (idempotent)."""
        if self.reader is not None:
            self.reader.close()
            self.reader = None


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


def bag_contents(path: str | Path, keep_open: bool = False) -> BagContents:
    """What the bag at ``path`` holds; ``keep_open``: a complete bag's rosbags reader stays
    open in ``reader`` for :meth:`BagContents.messages` (opening one parses YAML: it is not
    cheap)."""
    root, mcap, has_metadata = _locate(path)
    reader = _open_reader(mcap, root, has_metadata)
    if reader is None:
        return _scan(BagContents(root, mcap, has_metadata, complete=False))
    contents = BagContents(root, mcap, has_metadata, complete=True)
    try:
        for conn in reader.connections:
            topic = contents.topics.setdefault(conn.topic, BagTopic(conn.topic, conn.msgtype))
            topic.count += conn.msgcount
            topic.qos = topic.qos or list(conn.ext.offered_qos_profiles)
            topic.type_hash = topic.type_hash or type_hash(conn.msgtype, conn.digest)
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


def _scan(contents: BagContents) -> BagContents:
    """Reads a file cut short with mcap's stream reader, up to its last complete chunk."""
    contents.size = contents.mcap.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, BagTopic] = {}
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


def _channel_topic(channel: Channel, schema: Schema | None) -> BagTopic:
    meta = channel.metadata
    return BagTopic(channel.topic, schema.name if schema else "",
                  qos=parse_qos(meta.get("offered_qos_profiles", "")),
                  type_hash=type_hash(schema.name if schema else "",
                                     meta.get("topic_type_hash", "")),
                  schema=schema.data.decode() if schema else "")


def _wanted(contents: BagContents, topics: Iterable[str] | None) -> set[str] | None:
    if topics is None:
        return None
    wanted = {topics} if isinstance(topics, str) else set(topics)
    missing = sorted(wanted - set(contents.topics))
    if missing:
        raise BagError(missing[0], f"topic not in bag {contents.root} "
                                   f"(topics: {sorted(contents.topics)})")
    return wanted


def read_raw(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """The messages of a bag (all, or those of ``topics``) in log-time order, undecoded.

    ``path`` is the bag directory (or its .mcap file). Equal stamps keep their write order. A
    bag cut short by a crash is read up to its last complete chunk. Raises :class:`BagError` at
    once for a missing or foreign path and for a topic that is not in the bag. The bag file is
    open until the iterator is exhausted, closed or dropped.
    """
    contents = bag_contents(path, keep_open=True)
    try:
        wanted = _wanted(contents, topics)
    except BagError:
        contents.close()
        raise
    return contents.messages(wanted)


def read_messages(path: str | Path,
                  topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
    """Like :func:`read_raw`, each message paired with its rosbags (Jazzy) message object.

    Raises :class:`BagError` at once when a selected topic has a type unknown to the typestore.
    """
    contents = bag_contents(path, keep_open=True)
    try:
        wanted = _wanted(contents, topics)
        for name, topic in contents.topics.items():
            if wanted is None or name in wanted:
                require_known_type(topic.msgtype, name)
    except BagError:
        contents.close()
        raise
    return _decoded(contents.messages(wanted))


def _decoded(messages: Iterator[BagMessage]) -> Iterator[tuple[BagMessage, object]]:
    decode = typestore().deserialize_cdr
    for message in messages:
        yield message, decode(message.data, message.msgtype)


def bag_info(path: str | Path) -> dict[str, Any]:
    """What is in a bag: topics with type, count and QoS, time span, file state."""
    contents = bag_contents(path)
    contents.count_chunks()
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
