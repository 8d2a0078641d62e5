"""Per-topic streams of a run bag by stamp, and their alignment onto the state stamps.

A :class:`Stream` is one field of one topic (per message: its index in the bag, its stamp and
one value per joint); :func:`unique` keeps the first message of each stamp, :func:`align` reads
a stream at the states' stamps (NaN where it has none). The columns are always in the order of
the joints asked for, matched by name in every message.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from exo_afoftsmc.analysis.messages import (FLOAT64_ARRAY, GROUP_COMMAND_TOPIC, STATE_TOPIC,
                                            deserialize)
from exo_afoftsmc.bags.reader import BagMessage
from exo_afoftsmc.bags.joint_states import JointStateBlock
from exo_afoftsmc.base.errors import InputError

__all__ = ["Stream", "Unique", "align", "group_commands", "internals_by_group",
           "joint_columns", "median_step_ns", "stamp_gaps", "unique"]


@dataclass
class Stream:
    """Per-message stamps and (m, J) values of one topic field, in arrival order."""

    index: np.ndarray
    stamp_ns: np.ndarray
    values: np.ndarray
    skipped: int = 0

    @classmethod
    def empty(cls, joints: int) -> Stream:
        return cls(np.empty(0, np.int64), np.empty(0, np.int64), np.empty((0, joints)))

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


def _in_arrival_order(parts: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                      skipped: int = 0) -> Stream:
    """The (index, stamp_ns, values) parts of several blocks as one stream sorted by index."""
    index, stamp, values = (np.concatenate(a) for a in zip(*parts))
    order = np.argsort(index, kind="stable")
    return Stream(index[order], stamp[order], values[order], skipped)


def joint_columns(blocks: Iterable[JointStateBlock], joints: Sequence[str], array: str
                  ) -> Stream:
    """The ``array`` field of every message naming all ``joints``, columns in ``joints`` order.

    Messages lacking one of the joints are skipped (counted); a field whose length differs
    from the number of names reads as NaN.
    """
    parts, skipped = [], 0
    for block in blocks:
        if not all(j in block.names for j in joints):
            skipped += block.index.size
            continue
        data = getattr(block, array)
        if data.shape[1] == len(block.names):
            values = data[:, [block.names.index(j) for j in joints]]
        else:
            values = np.full((block.index.size, len(joints)), np.nan)
        parts.append((block.index, block.stamp_ns, values))
    if not parts:
        stream = Stream.empty(len(joints))
        stream.skipped = skipped
        return stream
    return _in_arrival_order(parts, skipped)


@dataclass(frozen=True)
class Unique:
    """A stream reduced to its first message per stamp, sorted by stamp."""

    stamp_ns: np.ndarray
    values: np.ndarray
    duplicates: int
    out_of_order: int


def unique(stream: Stream) -> Unique:
    """``stream`` reduced to its first message per stamp (counting duplicates, steps back)."""
    stamps, first = np.unique(stream.stamp_ns, return_index=True)
    out_of_order = int(np.count_nonzero(np.diff(stream.stamp_ns) < 0))
    return Unique(stamps, stream.values[first], len(stream) - stamps.size, out_of_order)


def align(target_ns: np.ndarray, source: Unique) -> np.ndarray:
    """Values of ``source`` at the stamps ``target_ns`` (NaN where it has no such stamp)."""
    out = np.full((target_ns.size, source.values.shape[1]), np.nan)
    if source.stamp_ns.size == 0:
        return out
    where = np.searchsorted(source.stamp_ns, target_ns)
    where = np.minimum(where, source.stamp_ns.size - 1)
    hit = source.stamp_ns[where] == target_ns
    out[hit] = source.values[where[hit]]
    return out


def median_step_ns(stamps: np.ndarray) -> int:
    """The control period [ns] as the median of the positive steps between ``stamps``."""
    steps = np.diff(stamps)
    steps = steps[steps > 0]
    if steps.size == 0:
        raise InputError(STATE_TOPIC, "fewer than two distinct state stamps: no step period")
    return int(np.median(steps))


def stamp_gaps(stamps: np.ndarray, step_ns: int) -> dict[str, int]:
    """Gaps (places where steps are missing), missing steps and stamps off the k·T grid."""
    diffs = np.diff(stamps)
    skipped = np.rint(diffs / step_ns).astype(np.int64) - 1
    gaps = skipped > 0
    off_grid = (stamps - stamps[0]) % step_ns != 0
    return {"gaps": int(np.count_nonzero(gaps)), "missing_steps": int(skipped[gaps].sum()),
            "off_grid": int(np.count_nonzero(off_grid))}


def internals_by_group(blocks: Sequence[JointStateBlock], joints: Sequence[str]
                       ) -> tuple[dict[str, Unique], int]:
    """Every internals group naming all joints, deduplicated by stamp; and message count."""
    per_group: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    total = 0
    for block in blocks:
        total += block.index.size
        if block.position.shape[1] != len(block.names):
            continue
        column = {name: i for i, name in reversed(list(enumerate(block.names)))}
        groups = dict.fromkeys(n.rsplit("/", 1)[0] for n in block.names if "/" in n)
        for group in groups:
            cols = [column.get(f"{group}/{j}") for j in joints]
            if None in cols:
                continue
            per_group.setdefault(group, []).append(
                (block.index, block.stamp_ns, block.position[:, cols]))
    return {group: unique(_in_arrival_order(parts)) for group, parts in per_group.items()}, total


def group_commands(messages: Sequence[BagMessage], state_log_ns: np.ndarray,
                   state_stamp_ns: np.ndarray, joints: int) -> Stream:
    """Float64MultiArray torques, each stamped with the last state logged before it."""
    index, stamps, values = [], [], []
    for i, message in enumerate(messages):
        data = np.asarray(deserialize(message.data, FLOAT64_ARRAY, GROUP_COMMAND_TOPIC).data,
                          dtype=float)
        at = int(np.searchsorted(state_log_ns, message.t_ns, side="right")) - 1
        if data.size != joints or at < 0:
            continue
        index.append(i)
        stamps.append(state_stamp_ns[at])
        values.append(data)
    if not values:
        return Stream.empty(joints)
    return Stream(np.asarray(index), np.asarray(stamps, dtype=np.int64), np.array(values))
