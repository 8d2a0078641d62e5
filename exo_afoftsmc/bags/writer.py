"""Writing rosbag2 bags with MCAP storage from raw CDR, on rosbags' Writer, crash-safe.

A bag is a directory holding ``metadata.yaml`` (rosbag2 format version 9) and one
``<name>.mcap`` file (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` channels, zstd or no chunk
compression, message and chunk indexes, statistics, summary), written by rosbags'
:class:`rosbags.rosbag2.Writer`, so ``ros2 bag info/play``, Foxglove, PlotJuggler, the ``mcap``
tools and ``rosbags`` all open it.

What is ours: crash safety. Every finished chunk is handed to the operating system at once, so
a recorder killed with SIGKILL loses at most the chunk in progress (``chunk_size`` bytes of
messages); :mod:`exo_afoftsmc.bags.repair` makes the rest a complete bag again.
"""
from __future__ import annotations

import functools
import threading
from pathlib import Path
from typing import Mapping

from rosbags.interfaces import Connection
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter

from exo_afoftsmc.bags.message_types import definition, normalize_msgtype, require_known_type
from exo_afoftsmc.bags.qos import QosSpec, qos_list
from exo_afoftsmc.base.errors import BagError

__all__ = ["BagWriter", "COMPRESSIONS", "DEFAULT_CHUNK_SIZE", "MAX_CHUNK_SIZE", "open_writer"]

DEFAULT_CHUNK_SIZE = 1 << 20
#: rosbags' McapWriter closes a chunk once it holds more than this; larger chunks are impossible.
MAX_CHUNK_SIZE = 1 << 20
COMPRESSIONS = ("zstd", "none")
_TIME_LIMIT = 1 << 64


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


def open_writer(path: Path, compression: str, chunk_size: int,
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
        self._writer = open_writer(self.path, compression, chunk_size, custom_data)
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
        require_known_type(msgtype, topic)
        text, rihs01 = definition(msgtype)
        profiles = qos_list(qos)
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
