"""Batched decoding of CDR-serialised sensor_msgs/JointState messages.

:func:`decode_joint_states` handles all messages of one layout (same names, same array lengths)
with a few numpy operations instead of deserialising them one by one: a 60 s run at 1 kHz holds
some 180 000 JointStates, too many to go through the rosbags typestore in the time an
interactive tool should take. Each block carries its messages' joint names, so a reader matches
columns by name, never by position.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from exo_afoftsmc.base.errors import BagError

__all__ = ["JointStateBlock", "decode_joint_states"]

_NS = 1_000_000_000
_ENCAPSULATIONS = {b"\x00\x01": "<", b"\x00\x00": ">"}
_FIELDS = ("position", "velocity", "effort")
_MAX_LAYOUTS_PER_LENGTH = 16


@dataclass(frozen=True)
class JointStateBlock:
    """JointState messages sharing one layout (names and array lengths), in arrival order.

    ``index`` (m,) says where each message was in the decoded sequence; ``stamp_ns`` (m,) is
    header.stamp in nanoseconds; ``position``, ``velocity``, ``effort`` are (m, n) float arrays,
    n the length of that array in these messages (0 when absent, else usually ``len(names)``).
    """

    index: np.ndarray
    names: tuple[str, ...]
    stamp_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class _Layout:
    """Where the parts of one JointState CDR message lie (absolute byte offsets)."""

    order: str
    names: tuple[str, ...]
    counts: tuple[int, int, int]
    starts: tuple[int, int, int]
    structure: np.ndarray


def _parse_layout(data: bytes) -> _Layout:
    """Layout of one JointState message; ValueError/struct.error when the bytes do not fit."""
    order = _ENCAPSULATIONS.get(bytes(data[0:2]))
    if order is None:
        raise ValueError(f"unsupported CDR encapsulation 0x{bytes(data[0:2]).hex()}")
    u32 = struct.Struct(order + "I")
    size = len(data)
    if size < 12:
        raise ValueError(f"{size} bytes is too short for a header")
    structure: list[int] = [0, 1]
    pos = 12

    def read_u32() -> int:
        nonlocal pos
        pos += -(pos - 4) % 4
        (value,) = u32.unpack_from(data, pos)
        structure.extend(range(pos, pos + 4))
        pos += 4
        return value

    def read_string() -> str:
        nonlocal pos
        length = read_u32()
        if pos + length > size:
            raise ValueError("a string runs past the end of the message")
        text = bytes(data[pos:pos + max(length - 1, 0)]).decode("utf-8")
        structure.extend(range(pos, pos + length))
        pos += length
        return text

    read_string()
    count = read_u32()
    if count > size:
        raise ValueError(f"name count {count} exceeds the message size")
    names = tuple(read_string() for _ in range(count))
    counts, starts = [], []
    for _ in _FIELDS:
        n = read_u32()
        if n:
            pos += -(pos - 4) % 8
        if pos + 8 * n > size:
            raise ValueError(f"an array of {n} doubles runs past the end of the message")
        counts.append(n)
        starts.append(pos)
        pos += 8 * n
    return _Layout(order, names, (counts[0], counts[1], counts[2]),
                   (starts[0], starts[1], starts[2]), np.asarray(structure, dtype=np.intp))


def _column_view(rows: np.ndarray, start: int, width: int, dtype: str) -> np.ndarray:
    return np.ascontiguousarray(rows[:, start:start + width]).view(dtype)


def _extract(rows: np.ndarray, layout: _Layout) -> tuple[np.ndarray, ...]:
    """(stamp_ns, position, velocity, effort) of rows that all have ``layout``."""
    order = layout.order
    sec = _column_view(rows, 4, 4, order + "i4")[:, 0].astype(np.int64)
    nsec = _column_view(rows, 8, 4, order + "u4")[:, 0].astype(np.int64)
    arrays = [_column_view(rows, start, 8 * n, order + "f8").astype(float)
              if n else np.empty((rows.shape[0], 0))
              for start, n in zip(layout.starts, layout.counts)]
    return (sec * _NS + nsec, *arrays)


def decode_joint_states(payloads: Sequence[bytes], source: str = "JointState"
                        ) -> list[JointStateBlock]:
    """Decodes CDR-serialised sensor_msgs/JointState messages, grouped by layout.

    Messages of equal byte length are stacked into one byte matrix; the first one's layout is
    parsed and every row whose structural bytes (string lengths and characters, array counts,
    encapsulation) equal it is decoded at once. Padding and trailing bytes are ignored (ROS 2
    writers leave them undefined). Blocks with the same names and array lengths are merged;
    they come ordered by their first message. Raises :class:`BagError` naming ``source`` and
    the message index for bytes that are not a JointState.
    """
    count = len(payloads)
    lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=count)
    pieces: dict[tuple[tuple[str, ...], tuple[int, int, int]], list[tuple[np.ndarray, ...]]] = {}
    for length in np.unique(lengths):
        members = np.flatnonzero(lengths == length)
        rows = np.frombuffer(b"".join(payloads[i] for i in members), dtype=np.uint8)
        rows = rows.reshape(members.size, int(length))
        remaining = np.arange(members.size)
        layouts_tried = 0
        while remaining.size:
            first = int(remaining[0])
            try:
                layout = _parse_layout(payloads[members[first]])
            except (ValueError, struct.error) as exc:
                raise BagError(source, f"message {members[first]} is not a valid "
                                       f"sensor_msgs/JointState CDR ({exc})") from None
            layouts_tried += 1
            if layouts_tried > _MAX_LAYOUTS_PER_LENGTH:
                matched = np.zeros(remaining.size, dtype=bool)
                matched[0] = True
            else:
                structural = rows[np.ix_(remaining, layout.structure)]
                matched = np.all(structural == structural[0], axis=1)
            chosen = remaining[matched]
            stamp, position, velocity, effort = _extract(rows[chosen], layout)
            pieces.setdefault((layout.names, layout.counts), []).append(
                (members[chosen], stamp, position, velocity, effort))
            remaining = remaining[~matched]
    blocks = []
    for (names, _), parts in pieces.items():
        index, stamp, position, velocity, effort = (np.concatenate(a) for a in zip(*parts))
        order = np.argsort(index, kind="stable")
        blocks.append(JointStateBlock(index[order], names, stamp[order], position[order],
                                      velocity[order], effort[order]))
    blocks.sort(key=lambda b: int(b.index[0]))
    return blocks
