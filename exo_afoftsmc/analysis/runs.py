"""Offline analysis of a run bag: the bag as per-step arrays, the metrics, the paper's figures.

Pure Python and numpy (no rclpy), so a bag recorded on a real exoskeleton can be analysed on any
machine. :func:`load_run` reads a rosbag2 bag written by :mod:`exo_afoftsmc.bags.bag_io` (or by
``ros2 bag record``) into a :class:`Run`: one row per control step k, the state x(k) from
``/joint_states``, the reference sample x_d(k), the commanded torque u(k) answering that state,
and, when the controller published them, its internals (e1, e2, s, u_eq, u_sw, u, frac, P).
Joints are matched by name in every message, never by position.

JointState messages are decoded by :func:`decode_joint_states`, a CDR reader that handles all
messages of one layout (same names, same array lengths) with a few numpy operations: a 60 s run
at 1 kHz holds some 180 000 JointStates, too many to deserialise one by one in the time an
interactive tool should take. Other types (trajectory, diagnostics, Float64MultiArray) are few
or only a fallback and go through the rosbags typestore.

When the bag has the reference's session topic ``/exo_reference/mode`` (one DiagnosticArray per
transition of its standing/starting/walking/stopping state machine, stamped with the time of the
transition), :attr:`Run.modes` lists the transitions; :func:`step_modes`, :func:`mode_intervals`
and :func:`mode_metrics` give the mode of every step, the intervals of one mode and the metrics
per mode. The figures mark each transition.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml

from exo_afoftsmc.bags import reader as bag_io
from exo_afoftsmc.base.errors import BagError, ExoError, InputError
from exo_afoftsmc.control.metrics import (JointMetrics, band_fraction, joint_metrics, mae, mte, rmse,
                                   settle_time)

__all__ = [
    "COMMAND_TOPIC", "DIAGNOSTICS_TOPIC", "GROUP_COMMAND_TOPIC", "INTERNALS_TOPIC", "MODE_TOPIC",
    "REFERENCE_TOPIC", "STATE_TOPIC", "FIGURE_FILES", "MODES", "SESSION_STATUS", "UNKNOWN_MODE",
    "JointStateBlock", "ModeChange", "ModeInterval", "Run", "decode_joint_states", "load_run",
    "mode_intervals", "mode_metrics", "run_labels", "run_metrics", "step_modes", "write_figures",
]

STATE_TOPIC = "/joint_states"
COMMAND_TOPIC = "/exo_controller/effort_command"
GROUP_COMMAND_TOPIC = "/effort_controller/commands"
INTERNALS_TOPIC = "/exo_controller/internals"
REFERENCE_TOPIC = "/exo_reference/joint_trajectory"
DIAGNOSTICS_TOPIC = "/diagnostics"
MODE_TOPIC = "/exo_reference/mode"
CONTROLLER_STATUS = "exo_controller: loop"
SESSION_STATUS = "exo_reference: session"
SIDECAR_FILE = "run.yaml"

JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: File name of each figure, by what it shows.
FIGURE_FILES = {
    "tracking": "fig3_tracking.png",
    "torque": "fig4_control_inputs.png",
    "error": "fig5_tracking_errors.png",
    "sliding": "fig6_sliding_variables.png",
    "adaptive_gain": "fig_adaptive_gain.png",
}

#: The modes of the reference's session state machine, in their usual order.
MODES = ("standing", "starting", "walking", "stopping")
#: The mode of the steps before the first recorded transition.
UNKNOWN_MODE = "unknown"

_NS = 1_000_000_000
_MODE_TEXTS = ("mode", "previous", "reason")
_MODE_NUMBERS = ("gait_time", "cadence", "rom", "step_height")
_LEVEL_OK = 0
_ENCAPSULATIONS = {b"\x00\x01": "<", b"\x00\x00": ">"}
_FIELDS = ("position", "velocity", "effort")
_MAX_LAYOUTS_PER_LENGTH = 16
_PLOT_BUCKETS = 1500
_MODE_SHADES = {"standing": "0.55", "starting": "tab:green", "stopping": "tab:orange"}
_OTHER_MODE_SHADE = "tab:purple"
_UNSHADED_MODES = ("walking", UNKNOWN_MODE)


# --------------------------------------------------------------------------- CDR of JointState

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


# --------------------------------------------------------------------------- streams by stamp

@dataclass
class _Stream:
    """Per-message stamps and (m, J) values of one topic field, in arrival order."""

    index: np.ndarray
    stamp_ns: np.ndarray
    values: np.ndarray
    skipped: int = 0

    @classmethod
    def empty(cls, joints: int) -> _Stream:
        return cls(np.empty(0, np.int64), np.empty(0, np.int64), np.empty((0, joints)))

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


def _joint_columns(blocks: Iterable[JointStateBlock], joints: Sequence[str], array: str
                   ) -> _Stream:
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
        stream = _Stream.empty(len(joints))
        stream.skipped = skipped
        return stream
    index, stamp, values = (np.concatenate(a) for a in zip(*parts))
    order = np.argsort(index, kind="stable")
    return _Stream(index[order], stamp[order], values[order], skipped)


@dataclass(frozen=True)
class _Unique:
    """A stream reduced to its first message per stamp, sorted by stamp."""

    stamp_ns: np.ndarray
    values: np.ndarray
    duplicates: int
    out_of_order: int


def _unique(stream: _Stream) -> _Unique:
    stamps, first = np.unique(stream.stamp_ns, return_index=True)
    out_of_order = int(np.count_nonzero(np.diff(stream.stamp_ns) < 0))
    return _Unique(stamps, stream.values[first], len(stream) - stamps.size, out_of_order)


def _align(target_ns: np.ndarray, source: _Unique) -> np.ndarray:
    """Values of ``source`` at the stamps ``target_ns`` (NaN where it has no such stamp)."""
    out = np.full((target_ns.size, source.values.shape[1]), np.nan)
    if source.stamp_ns.size == 0:
        return out
    where = np.searchsorted(source.stamp_ns, target_ns)
    where = np.minimum(where, source.stamp_ns.size - 1)
    hit = source.stamp_ns[where] == target_ns
    out[hit] = source.values[where[hit]]
    return out


def _step_ns(stamps: np.ndarray) -> int:
    steps = np.diff(stamps)
    steps = steps[steps > 0]
    if steps.size == 0:
        raise InputError(STATE_TOPIC, "fewer than two distinct state stamps: no step period")
    return int(np.median(steps))


def _stamp_gaps(stamps: np.ndarray, step_ns: int) -> dict[str, int]:
    """Gaps (places where steps are missing), missing steps and stamps off the k·T grid."""
    diffs = np.diff(stamps)
    skipped = np.rint(diffs / step_ns).astype(np.int64) - 1
    gaps = skipped > 0
    off_grid = (stamps - stamps[0]) % step_ns != 0
    return {"gaps": int(np.count_nonzero(gaps)), "missing_steps": int(skipped[gaps].sum()),
            "off_grid": int(np.count_nonzero(off_grid))}


# --------------------------------------------------------------------------- the run

@dataclass(frozen=True)
class ModeChange:
    """One transition of the reference's session state machine, read from :data:`MODE_TOPIC`.

    ``stamp_ns`` is the message's header.stamp (the time of the transition, in the time base of
    the state stamps); ``t`` the same on the run's ``t`` axis [s], i.e. relative to the first
    analysed step. It is negative for a transition before that step (kept, not clamped: its mode
    holds for the steps that follow until the next transition). ``forced`` is True when the
    status level is not OK (an e-stop or a controller fault forced the transition).
    ``gait_time`` [s since the gait's start], ``cadence``, ``rom`` and ``step_height`` are the
    values the reference reported with it.
    """

    stamp_ns: int
    t: float
    mode: str
    previous: str
    reason: str
    forced: bool
    gait_time: float
    cadence: float
    rom: float
    step_height: float


@dataclass(frozen=True)
class ModeInterval:
    """A maximal stretch of consecutive analysed steps in one mode (rows start … stop − 1).

    ``t_start`` is the ``t`` of its first step, ``t_end`` that of its last step plus one control
    period (so an interval of one step lasts T).
    """

    mode: str
    start: int
    stop: int
    t_start: float
    t_end: float

    @property
    def steps(self) -> int:
        return self.stop - self.start

    @property
    def duration(self) -> float:
        """t_end − t_start [s]."""
        return self.t_end - self.t_start


@dataclass
class Run:
    """One analysed run: per-step arrays over the N steps that have a state, a command and a
    reference, plus where they came from.

    Rows are steps k (stamps ``stamp_ns``, ``t`` in s from the first analysed step), columns
    the ``joints`` in that order. ``u_cmd`` is the torque commanded in answer to state k;
    ``u_applied`` the torque the plant reports having applied over step k (the effort of the
    state stamped k+1; NaN where that state is missing). ``signals`` holds every internals group
    (e1, e2, s, u_eq, u_sw, u, frac, P ...) aligned to the steps (NaN where missing); ``s`` and
    ``P`` are shortcuts (None without internals). ``counts`` has message and stamp bookkeeping
    (duplicates, gaps, missing_steps, off_grid, unanswered, no_reference ...). ``modes`` are the
    session's mode transitions sorted by stamp (empty when the bag has no :data:`MODE_TOPIC`).
    """

    bag: Path
    controller: str
    joints: tuple[str, ...]
    dt: float
    stamp_ns: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_d: np.ndarray
    dq_d: np.ndarray
    u_cmd: np.ndarray
    u_applied: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    case: str | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict[str, str] = field(default_factory=dict)
    reference_source: str = ""
    command_source: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    modes: tuple[ModeChange, ...] = ()

    @property
    def name(self) -> str:
        """The bag directory's name."""
        return self.bag.name

    @property
    def t(self) -> np.ndarray:
        """Time of each step from the first analysed step [s]."""
        if self.stamp_ns.size == 0:
            return np.empty(0)
        return (self.stamp_ns - self.stamp_ns[0]) * 1e-9

    @property
    def steps(self) -> int:
        return int(self.stamp_ns.size)

    @property
    def duration(self) -> float:
        """N·T [s]."""
        return self.steps * self.dt

    @property
    def e1(self) -> np.ndarray:
        """Tracking error q_d − q [rad]."""
        return self.q_d - self.q

    @property
    def s(self) -> np.ndarray | None:
        return self.signals.get("s")

    @property
    def P(self) -> np.ndarray | None:  # noqa: N802 (the paper's symbol)
        return self.signals.get("P")


def _read_yaml_mapping(path: Path, warnings: list[str]) -> dict[str, Any]:
    try:
        loaded = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        warnings.append(f"{path.name} unreadable, ignored ({exc})")
        return {}
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        warnings.append(f"{path.name} is not a mapping, ignored")
        return {}
    return loaded


def _bag_metadata(root: Path, warnings: list[str]) -> dict[str, Any]:
    """custom_data of metadata.yaml, overlaid with the sidecar run.yaml when present."""
    merged: dict[str, Any] = {}
    meta_path = root / bag_io.METADATA_FILE
    if meta_path.is_file():
        info = _read_yaml_mapping(meta_path, warnings).get("rosbag2_bagfile_information")
        custom = info.get("custom_data") if isinstance(info, dict) else None
        if isinstance(custom, dict):
            merged.update(custom)
    sidecar = root / SIDECAR_FILE
    if sidecar.is_file():
        merged.update(_read_yaml_mapping(sidecar, warnings))
    return merged


def _case_name(metadata: Mapping[str, Any]) -> str | None:
    case = metadata.get("case")
    if isinstance(case, dict):
        case = case.get("name")
    return None if case in (None, "") else str(case)


def _deserialize(data: bytes, msgtype: str, topic: str) -> Any:
    try:
        return bag_io.typestore().deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises several types for bad bytes
        raise BagError(topic, f"a message is not a valid {msgtype} ({exc})") from None


def _controller_status(payloads: Sequence[bytes]) -> dict[str, str]:
    """Key/values of the controller's last diagnostic status (empty when it never reported)."""
    values: dict[str, str] = {}
    for data in payloads:
        for status in _deserialize(data, DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC).status:
            if status.name == CONTROLLER_STATUS:
                values = {kv.key: kv.value for kv in status.values}
    return values


def _stamp(msg_time: Any) -> int:
    return int(msg_time.sec) * _NS + int(msg_time.nanosec)


def _session_change(status: Any, where: str, stamp_ns: int, origin_ns: int) -> ModeChange:
    """The transition one session status reports; BagError naming ``where`` when malformed."""
    values = {kv.key: kv.value for kv in status.values}
    missing = [key for key in (*_MODE_TEXTS, *_MODE_NUMBERS) if key not in values]
    if missing:
        raise BagError(MODE_TOPIC, f"{where} lacks the value(s) {missing}")
    mode = values["mode"].strip()
    if not mode:
        raise BagError(MODE_TOPIC, f"{where} has an empty mode")
    numbers = {}
    for key in _MODE_NUMBERS:
        try:
            numbers[key] = float(values[key])
        except ValueError:
            raise BagError(MODE_TOPIC, f"{where}: {key} {values[key]!r} is not a number") from None
    if not math.isfinite(numbers["gait_time"]):
        raise BagError(MODE_TOPIC, f"{where}: gait_time {values['gait_time']!r} is not finite")
    return ModeChange(stamp_ns=stamp_ns, t=(stamp_ns - origin_ns) * 1e-9, mode=mode,
                      previous=values["previous"].strip(), reason=values["reason"],
                      forced=int(status.level) != _LEVEL_OK, **numbers)


def _mode_changes(payloads: Sequence[bytes], origin_ns: int) -> tuple[list[ModeChange], int]:
    """Every session transition on :data:`MODE_TOPIC`, sorted by stamp (ties in arrival order),
    and the number of messages without a session status."""
    found: list[ModeChange] = []
    foreign = 0
    for i, data in enumerate(payloads):
        msg = _deserialize(data, DIAGNOSTIC_ARRAY, MODE_TOPIC)
        stamp = _stamp(msg.header.stamp)
        where = f"message {i} (stamp {stamp / _NS:.9f} s)"
        sessions = [status for status in msg.status if status.name == SESSION_STATUS]
        foreign += not sessions
        found += [_session_change(status, where, stamp, origin_ns) for status in sessions]
    found.sort(key=lambda change: change.stamp_ns)
    return found, foreign


def _distinct_changes(found: Sequence[ModeChange]) -> list[ModeChange]:
    """The first of each (stamp, mode): a re-delivered latched message is one transition."""
    seen: set[tuple[int, str]] = set()
    changes = []
    for change in found:
        if (change.stamp_ns, change.mode) not in seen:
            seen.add((change.stamp_ns, change.mode))
            changes.append(change)
    return changes


def _mode_warnings(changes: Sequence[ModeChange], foreign: int, last_ns: int) -> list[str]:
    """What looks wrong in the transitions: foreign messages, unknown names, a broken chain,
    every transition after the last step (another time base)."""
    warnings = []
    if foreign:
        warnings.append(f"{foreign} message(s) on {MODE_TOPIC} without a '{SESSION_STATUS}' "
                        "status ignored")
    unknown = sorted({c.mode for c in changes} - set(MODES))
    if unknown:
        warnings.append(f"{MODE_TOPIC}: unknown mode(s) {unknown} kept as they are "
                        f"(known: {', '.join(MODES)})")
    broken = [(a, b) for a, b in zip(changes, changes[1:]) if b.previous != a.mode]
    if broken:
        a, b = broken[0]
        warnings.append(f"{MODE_TOPIC}: {len(broken)} transition(s) whose previous mode is not "
                        f"the one recorded before (first at t = {b.t:.3f} s: previous "
                        f"'{b.previous}', recorded '{a.mode}'): transitions may be missing")
    if changes and changes[0].stamp_ns > last_ns:
        warnings.append(f"{MODE_TOPIC}: every transition is after the last analysed step (first "
                        f"at t = {changes[0].t:.3f} s): are its stamps in the states' time base?")
    return warnings


def _trajectory_sampler(payloads: Sequence[bytes], joints: Sequence[str], dt: float) -> Any:
    """A TrajectorySampler over every received trajectory, merged as the controller does."""
    from exo_reference.trajectory import TrajectorySampler

    sampler = None
    for data in payloads:
        msg = _deserialize(data, TRAJECTORY, REFERENCE_TOPIC)
        names = list(msg.joint_names)
        missing = [j for j in joints if j not in names]
        if missing:
            raise InputError(REFERENCE_TOPIC, f"missing joint(s) {missing} (trajectory has {names})")
        idx = [names.index(j) for j in joints]
        start = _stamp(msg.header.stamp)
        times = np.array([(start + _stamp(p.time_from_start)) * 1e-9 for p in msg.points])
        arrays = []
        for attr in ("positions", "velocities", "accelerations"):
            rows = [np.asarray(getattr(p, attr), dtype=float) for p in msg.points]
            if any(r.size != len(names) for r in rows):
                raise InputError(REFERENCE_TOPIC, f"points lack {attr} for every joint")
            arrays.append(np.array([r[idx] for r in rows]).reshape(len(rows), len(joints)))
        if sampler is None:
            sampler = TrajectorySampler(times, *arrays, dt)
        else:
            sampler.extend(times, *arrays)
    return sampler


def _sample_reference(sampler: Any, stamps: np.ndarray, joints: int) -> tuple[np.ndarray, np.ndarray]:
    q_d = np.full((stamps.size, joints), np.nan)
    dq_d = np.full_like(q_d, np.nan)
    lo, hi = sampler.start, sampler.end - sampler.dt + 1e-9
    for k, t in enumerate(stamps * 1e-9):
        if lo <= t <= hi:
            sample = sampler.sample(t)
            q_d[k], dq_d[k] = sample.q, sample.dq
    return q_d, dq_d


def _internals(blocks: Sequence[JointStateBlock], joints: Sequence[str]
               ) -> tuple[dict[str, _Unique], int]:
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
    out = {}
    for group, parts in per_group.items():
        index, stamp, values = (np.concatenate(a) for a in zip(*parts))
        order = np.argsort(index, kind="stable")
        out[group] = _unique(_Stream(index[order], stamp[order], values[order]))
    return out, total


def _joints_from_internals(blocks: Sequence[JointStateBlock]) -> list[str]:
    joints: list[str] = []
    for block in blocks:
        for name in block.names:
            if name.startswith("u/") and name[2:] not in joints:
                joints.append(name[2:])
    return joints


def _group_commands(messages: Sequence[bag_io.BagMessage], state_log_ns: np.ndarray,
                    state_stamp_ns: np.ndarray, joints: int) -> _Stream:
    """Float64MultiArray torques, each stamped with the last state logged before it."""
    index, stamps, values = [], [], []
    for i, message in enumerate(messages):
        data = np.asarray(_deserialize(message.data, FLOAT64_ARRAY, GROUP_COMMAND_TOPIC).data,
                          dtype=float)
        at = int(np.searchsorted(state_log_ns, message.t_ns, side="right")) - 1
        if data.size != joints or at < 0:
            continue
        index.append(i)
        stamps.append(state_stamp_ns[at])
        values.append(data)
    if not values:
        return _Stream.empty(joints)
    return _Stream(np.asarray(index), np.asarray(stamps, dtype=np.int64), np.array(values))


def _collect(bag: Path, topics: Sequence[str]) -> dict[str, list[bag_io.BagMessage]]:
    out: dict[str, list[bag_io.BagMessage]] = {t: [] for t in topics}
    for message in bag_io.read_raw(bag, topics):
        out[message.topic].append(message)
    return out


def _require_type(info: Mapping[str, Any], topic: str, msgtype: str) -> None:
    found = info["topics"][topic]["type"]
    if found != msgtype:
        raise BagError(topic, f"has type {found}, expected {msgtype}")


def _rebase_error(bag: Path, exc: ExoError) -> BagError:
    """The error as a BagError naming the bag (``where`` kept in the text when it differs)."""
    where = getattr(exc, "where", getattr(exc, "source", None))
    problem = getattr(exc, "problem", None)
    if problem is not None and where in (str(bag), str(bag.resolve())):
        return BagError(bag, problem)
    return BagError(bag, str(exc))


def load_run(bag: str | Path, joints: Sequence[str] | None = None,
             dt: float | None = None) -> Run:
    """Reads a run bag into a :class:`Run`.

    ``joints``: the joint names to analyse, in this order (default: the names of the
    controller's effort command, else of its internals' ``u`` group). ``dt``: control period
    [s] (default: ``dt`` of the bag's metadata, else the median state stamp step).
    The reference is the controller's own q_d/dq_d from its internals, else (or where they are
    missing) the recorded trajectory sampled per step with
    :class:`exo_reference.trajectory.TrajectorySampler`. Raises :class:`BagError` naming the bag
    when it is missing, unreadable, has no usable ``/joint_states`` or no commands.
    """
    path = Path(bag)
    try:
        return _load(path, joints, dt)
    except ExoError as exc:
        raise _rebase_error(path, exc) from None


def _load(path: Path, joints_arg: Sequence[str] | None, dt_arg: float | None) -> Run:
    info = bag_io.bag_info(path)
    root = Path(info["path"])
    present = info["topics"]
    warnings: list[str] = []
    if not info["complete"]:
        warnings.append("bag is incomplete (cut short); read up to its last complete chunk")
    if STATE_TOPIC not in present or present[STATE_TOPIC]["count"] == 0:
        raise BagError(path, f"no {STATE_TOPIC} messages in the bag")
    _require_type(info, STATE_TOPIC, JOINT_STATE)
    has_cmd = COMMAND_TOPIC in present and present[COMMAND_TOPIC]["count"] > 0
    has_group = GROUP_COMMAND_TOPIC in present and present[GROUP_COMMAND_TOPIC]["count"] > 0
    if not (has_cmd or has_group):
        raise BagError(path, f"no effort commands in the bag (neither {COMMAND_TOPIC} "
                             f"nor {GROUP_COMMAND_TOPIC} has messages)")
    for topic, msgtype in ((COMMAND_TOPIC, JOINT_STATE), (GROUP_COMMAND_TOPIC, FLOAT64_ARRAY),
                           (INTERNALS_TOPIC, JOINT_STATE), (REFERENCE_TOPIC, TRAJECTORY),
                           (DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY), (MODE_TOPIC, DIAGNOSTIC_ARRAY)):
        if topic in present:
            _require_type(info, topic, msgtype)
    wanted = [STATE_TOPIC]
    wanted += [COMMAND_TOPIC] if has_cmd else [GROUP_COMMAND_TOPIC]
    wanted += [t for t in (INTERNALS_TOPIC, REFERENCE_TOPIC, DIAGNOSTICS_TOPIC, MODE_TOPIC)
               if t in present]
    messages = _collect(path, wanted)

    state_blocks = decode_joint_states([m.data for m in messages[STATE_TOPIC]], STATE_TOPIC)
    cmd_blocks = (decode_joint_states([m.data for m in messages[COMMAND_TOPIC]], COMMAND_TOPIC)
                  if has_cmd else [])
    internal_blocks = (decode_joint_states([m.data for m in messages[INTERNALS_TOPIC]],
                                           INTERNALS_TOPIC)
                       if messages.get(INTERNALS_TOPIC) else [])

    if joints_arg:
        joints = list(joints_arg)
    elif cmd_blocks:
        joints = list(cmd_blocks[0].names)
    else:
        joints = _joints_from_internals(internal_blocks)
    if not joints:
        raise InputError(str(path), "cannot tell the joint names (no JointState command, no "
                                    "internals): give them with --joints")
    if len(set(joints)) != len(joints):
        raise InputError(str(path), f"joint names repeat: {joints}")

    positions = _joint_columns(state_blocks, joints, "position")
    if len(positions) == 0:
        seen = sorted({n for b in state_blocks for n in b.names})
        raise BagError(STATE_TOPIC, f"no message names all joints {joints} (names seen: {seen})")
    velocities = _joint_columns(state_blocks, joints, "velocity")
    efforts = _joint_columns(state_blocks, joints, "effort")
    states = _unique(positions)
    dq = _align(states.stamp_ns, _unique(velocities))
    counts: dict[str, int] = {"state_messages": len(messages[STATE_TOPIC]),
                              "state_duplicates": states.duplicates,
                              "state_out_of_order": states.out_of_order,
                              "state_foreign": positions.skipped}

    metadata = _bag_metadata(root, warnings)
    if dt_arg is not None:
        step_ns = int(round(dt_arg * 1e9))
    elif _finite_positive(metadata.get("dt")):
        step_ns = int(round(float(metadata["dt"]) * 1e9))
    else:
        step_ns = _step_ns(states.stamp_ns)
    if step_ns <= 0:
        raise InputError(str(path), f"control period must be positive, got {step_ns} ns")
    counts.update(_stamp_gaps(states.stamp_ns, step_ns))

    if has_cmd:
        commands = _joint_columns(cmd_blocks, joints, "effort")
        command_source = COMMAND_TOPIC
        counts["command_messages"] = len(messages[COMMAND_TOPIC])
    else:
        log_ns = np.fromiter((m.t_ns for m in messages[STATE_TOPIC]), np.int64)
        stamp_by_message = np.empty(log_ns.size, np.int64)
        for block in state_blocks:
            stamp_by_message[block.index] = block.stamp_ns
        commands = _group_commands(messages[GROUP_COMMAND_TOPIC], log_ns, stamp_by_message,
                                   len(joints))
        command_source = GROUP_COMMAND_TOPIC
        counts["command_messages"] = len(messages[GROUP_COMMAND_TOPIC])
        warnings.append(f"torques from {GROUP_COMMAND_TOPIC} (no stamps): matched to the last "
                        "state logged before each")
    if len(commands) == 0:
        raise BagError(command_source, f"no command carries a torque for every joint {joints}")
    unique_cmd = _unique(commands)
    counts["command_duplicates"] = unique_cmd.duplicates
    u_cmd = _align(states.stamp_ns, unique_cmd)

    signals_by_group, counts["internals_messages"] = _internals(internal_blocks, joints)
    signals = {g: _align(states.stamp_ns, u) for g, u in signals_by_group.items()}

    q_d = signals.get("q_d", np.full_like(states.values, np.nan))
    dq_d = signals.get("dq_d", np.full_like(states.values, np.nan))
    sources = ["internals"] if np.isfinite(q_d).all(axis=1).any() else []
    lacking = ~(np.isfinite(q_d).all(axis=1) & np.isfinite(dq_d).all(axis=1))
    if lacking.any() and messages.get(REFERENCE_TOPIC):
        try:
            sampler = _trajectory_sampler([m.data for m in messages[REFERENCE_TOPIC]], joints,
                                          step_ns * 1e-9)
        except InputError as exc:
            warnings.append(f"reference trajectory not usable: {exc}")
        else:
            tq, tdq = _sample_reference(sampler, states.stamp_ns[lacking], len(joints))
            q_d, dq_d = q_d.copy(), dq_d.copy()
            q_d[lacking], dq_d[lacking] = tq, tdq
            sources.append("trajectory")

    effort_at = _unique(efforts)
    u_applied = _align(states.stamp_ns + step_ns, effort_at)

    has_q = np.isfinite(states.values).all(axis=1)
    has_u = np.isfinite(u_cmd).all(axis=1)
    has_ref = np.isfinite(q_d).all(axis=1)
    keep = has_q & has_u & has_ref
    counts["unanswered"] = int(np.count_nonzero(has_q & ~has_u))
    counts["no_reference"] = int(np.count_nonzero(has_q & has_u & ~has_ref))
    counts["steps"] = int(np.count_nonzero(keep))
    if not keep.any():
        raise BagError(path, "no step has a state, a command and a reference together "
                             f"({counts['unanswered']} states unanswered, "
                             f"{counts['no_reference']} without reference)")

    diagnostics = _controller_status([m.data for m in messages.get(DIAGNOSTICS_TOPIC, [])])
    controller = _controller_name(diagnostics, metadata, signals, warnings)
    kept_ns = states.stamp_ns[keep]
    modes: list[ModeChange] = []
    if messages.get(MODE_TOPIC):
        found, foreign = _mode_changes([m.data for m in messages[MODE_TOPIC]], int(kept_ns[0]))
        modes = _distinct_changes(found)
        counts.update(mode_messages=len(messages[MODE_TOPIC]),
                      mode_duplicates=len(found) - len(modes))
        warnings += _mode_warnings(modes, foreign, int(kept_ns[-1]))
    for key, label in (("state_duplicates", "duplicate states (same stamp) dropped"),
                       ("gaps", "gaps in the state stamps"),
                       ("off_grid", "state stamps off the k·T grid"),
                       ("unanswered", "states without a command left out"),
                       ("no_reference", "states without a reference left out")):
        if counts.get(key):
            warnings.append(f"{counts[key]} {label}")

    return Run(
        bag=root, controller=controller, joints=tuple(joints), dt=step_ns * 1e-9,
        stamp_ns=kept_ns, q=states.values[keep], dq=dq[keep],
        q_d=q_d[keep], dq_d=dq_d[keep], u_cmd=u_cmd[keep], u_applied=u_applied[keep],
        signals={g: v[keep] for g, v in signals.items()}, case=_case_name(metadata),
        metadata=metadata, diagnostics=diagnostics, reference_source="+".join(sources),
        command_source=command_source, counts=counts, warnings=warnings, modes=tuple(modes))


def _finite_positive(value: Any) -> bool:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(number) and number > 0


def _controller_name(diagnostics: Mapping[str, str], metadata: Mapping[str, Any],
                     signals: Mapping[str, np.ndarray], warnings: list[str]) -> str:
    """From the controller's diagnostics, else the metadata, else the internals' groups."""
    reported = diagnostics.get("controller_type")
    declared = metadata.get("controller", metadata.get("controller_type"))
    if reported and declared and str(declared).lower() != reported.lower():
        warnings.append(f"metadata says controller '{declared}', its diagnostics '{reported}'")
    if reported:
        return reported.lower()
    if declared:
        return str(declared).lower()
    if "P" in signals or "frac" in signals:
        return "afoftsmc"
    return "unknown"


# --------------------------------------------------------------------------- metrics

def run_metrics(run: Run, error_band: float = 0.01, sliding_band: float = 0.01
                ) -> list[JointMetrics]:
    """Metrics per joint (in ``run.joints`` order) over the run's N steps.

    Error e1 = q_d − q, torque = the commanded u; ``error_band`` [rad] for the settle time,
    ``sliding_band`` for the share of steps with |s| inside it (NaN without internals; a step
    whose s is missing counts as outside).
    """
    if run.steps == 0:
        raise InputError(str(run.bag), "the run has no steps")
    return joint_metrics(run.t, run.e1, run.u_cmd, run.s, error_band, sliding_band)


def step_modes(run: Run) -> np.ndarray:
    """The mode of each analysed step (N,): that of the last transition stamped at or before
    the step's state stamp; :data:`UNKNOWN_MODE` before the first transition (every step of a
    run without modes)."""
    labels = np.array([UNKNOWN_MODE, *(c.mode for c in run.modes)], dtype=str)
    stamps = np.fromiter((c.stamp_ns for c in run.modes), np.int64, count=len(run.modes))
    return labels[np.searchsorted(stamps, run.stamp_ns, side="right")]


def mode_intervals(run: Run) -> tuple[ModeInterval, ...]:
    """The run's steps cut into maximal stretches of one mode (see :func:`step_modes`), in
    order. Consecutive transitions to the same mode make one interval; a mode that no analysed
    step falls in has none."""
    modes = step_modes(run)
    if modes.size == 0:
        return ()
    edges = np.flatnonzero(modes[1:] != modes[:-1]) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, modes.size]
    t = run.t
    return tuple(ModeInterval(str(modes[a]), int(a), int(b), float(t[a]), float(t[b - 1] + run.dt))
                 for a, b in zip(starts, stops))


def _pooled_metrics(run: Run, intervals: Sequence[ModeInterval], error_band: float,
                    sliding_band: float) -> list[JointMetrics]:
    """:func:`run_metrics` over the steps of ``intervals`` together.

    Point-wise metrics (RMSE, MAE, MTE, RMS and peak torque, sliding band) are over all their
    steps. Chattering is the torque's total variation within each interval (never across the
    jump between two intervals) over the sum of their durations. Settle time is the worst
    interval's: the longest time from an interval's first step until |e1| stays below
    ``error_band`` to its end (inf if some interval ends outside the band).
    """
    rows = np.concatenate([np.arange(i.start, i.stop) for i in intervals])
    e, u = run.e1[rows], run.u_cmd[rows]
    t = run.t
    variation = sum(np.sum(np.abs(np.diff(run.u_cmd[i.start:i.stop], axis=0)), axis=0)
                    for i in intervals)
    duration = sum(i.duration for i in intervals)
    settle = np.max([settle_time(t[i.start:i.stop] - i.t_start, run.e1[i.start:i.stop],
                                 error_band) for i in intervals], axis=0)
    sliding = (band_fraction(run.s[rows], sliding_band) if run.s is not None
               else np.full(e.shape[1], np.nan))
    cols = [rmse(e), mae(e), mte(e), rmse(u), mte(u), variation / duration, settle, sliding]
    return [JointMetrics(*(float(c[j]) for c in cols)) for j in range(e.shape[1])]


def mode_metrics(run: Run, error_band: float = 0.01, sliding_band: float = 0.01
                 ) -> dict[str, list[JointMetrics]]:
    """Per mode, in the order the modes first occur in the run, the metrics per joint of
    :func:`run_metrics` over that mode's steps, all its intervals pooled.

    Chattering and settle time need contiguous time: they are taken within each interval and
    combined (see :func:`mode_intervals`; chattering = total variation inside the intervals over
    their total duration, settle time = the longest over the intervals, measured from each
    interval's first step). Steps before the first transition form the mode
    :data:`UNKNOWN_MODE` (a run without modes has only that one).
    """
    if run.steps == 0:
        raise InputError(str(run.bag), "the run has no steps")
    by_mode: dict[str, list[ModeInterval]] = {}
    for interval in mode_intervals(run):
        by_mode.setdefault(interval.mode, []).append(interval)
    return {mode: _pooled_metrics(run, intervals, error_band, sliding_band)
            for mode, intervals in by_mode.items()}


def run_labels(runs: Sequence[Run]) -> list[str]:
    """A distinct legend label per run: the controller, then the case, then the bag name."""
    labels = [r.controller for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{r.controller} ({r.case})" if r.case else r.controller for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{label} [{r.name}]" for label, r in zip(labels, runs)]
    return labels


# --------------------------------------------------------------------------- figures

def _envelope(t: np.ndarray, y: np.ndarray, buckets: int = _PLOT_BUCKETS
              ) -> tuple[np.ndarray, np.ndarray]:
    """At most 2·buckets points that draw like (t, y): the extremes of each bucket, in order.

    A 60 s run at 1 kHz has 60 000 points per line, far more than a figure has pixel columns;
    keeping each bucket's minimum and maximum keeps the drawn envelope (chattering included)
    at a fraction of the rendering time.
    """
    n = y.size
    if n <= 4 * buckets:
        return t, y
    width = -(-n // buckets)
    full = n // width * width
    blocks = y[:full].reshape(-1, width)
    base = np.arange(blocks.shape[0]) * width
    lo = base + np.argmin(blocks, axis=1)
    hi = base + np.argmax(blocks, axis=1)
    picks = np.sort(np.concatenate([np.stack([lo, hi], axis=1).ravel(), np.arange(full, n)]))
    return t[picks], y[picks]


def _figure(joints: Sequence[str], title: str) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 2.6 * len(joints) + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(joints), 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title)
    for ax, joint in zip(axes, joints):
        ax.set_title(joint, fontsize="medium")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    return fig, axes


@dataclass(frozen=True)
class _ModeMarks:
    """What the time-series figures draw of the runs' modes: a vertical line per transition
    (t, forced), a label per new mode (t, mode), a light span per non-walking interval."""

    lines: tuple[tuple[float, bool], ...] = ()
    labels: tuple[tuple[float, str], ...] = ()
    spans: tuple[tuple[float, float, str], ...] = ()


def _mode_marks(runs: Sequence[Run]) -> _ModeMarks:
    """The marks of every run's transitions inside its plotted time, the same ones drawn once.

    A run whose first step is in a mode entered before it (a transition at negative t) gets
    that mode's label at its first step, without a line.
    """
    lines: dict[float, bool] = {}
    labels: dict[tuple[float, str], None] = {}
    spans: dict[tuple[float, float, str], None] = {}
    for run in runs:
        if not run.modes or run.steps == 0:
            continue
        intervals = mode_intervals(run)
        lo, hi = intervals[0].t_start, intervals[-1].t_end
        before = [c for c in run.modes if c.stamp_ns <= run.stamp_ns[0]]
        if before and before[-1].t < lo:
            labels[(round(lo, 6), before[-1].mode)] = None
        for change in run.modes:
            if lo <= change.t <= hi:
                at = round(change.t, 6)
                lines[at] = lines.get(at, False) or change.forced
                labels[(at, change.mode)] = None
        for i in intervals:
            if i.mode not in _UNSHADED_MODES:
                spans[(round(i.t_start, 6), round(i.t_end, 6), i.mode)] = None
    return _ModeMarks(tuple(lines.items()), tuple(labels), tuple(spans))


def _draw_mode_marks(axes: Any, marks: _ModeMarks) -> None:
    for ax in axes:
        for start, end, mode in marks.spans:
            ax.axvspan(start, end, color=_MODE_SHADES.get(mode, _OTHER_MODE_SHADE), alpha=0.1,
                       linewidth=0, zorder=0)
        for t, forced in marks.lines:
            ax.axvline(t, color="tab:red" if forced else "0.3", linewidth=0.6, linestyle=":",
                       zorder=1)
    top = axes[0]
    for t, mode in marks.labels:
        top.text(t, 0.97, f" {mode}", transform=top.get_xaxis_transform(), rotation=90,
                 ha="left", va="top", fontsize="x-small", color="0.2", clip_on=True)


def _save(fig: Any, axes: Any, path: Path, marks: _ModeMarks) -> Path:
    _draw_mode_marks(axes, marks)
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="best")
    fig.savefig(path, dpi=110)
    return path


def _same_reference(a: Run, b: Run) -> bool:
    return (a.stamp_ns.shape == b.stamp_ns.shape and np.array_equal(a.stamp_ns, b.stamp_ns)
            and np.allclose(a.q_d, b.q_d, rtol=0.0, atol=1e-9))


def write_figures(runs: Sequence[Run], out_dir: str | Path) -> list[Path]:
    """The paper's figures 3-6 (and the adaptive gain P for AFOFTSMC runs) as PNG files.

    All runs overlaid in each figure, one subplot per joint of the first run (each run's
    columns matched by joint name). ``fig6`` only when some run has the sliding variable s,
    ``fig_adaptive_gain`` only when some run has P. When runs have modes, every figure marks
    each transition with a thin dotted line (red when forced) and the new mode's name at the
    top of its first subplot, and shades the non-walking intervals. Returns the files written.
    """
    if not runs:
        raise InputError("write_figures", "no runs to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    joints = list(runs[0].joints)
    labels = run_labels(runs)
    marks = _mode_marks(runs)

    def column(run: Run, values: np.ndarray | None, joint: str) -> np.ndarray | None:
        if values is None or joint not in run.joints:
            return None
        return values[:, run.joints.index(joint)]

    written = []
    fig, axes = _figure(joints, "Joint angles: reference and actual")
    plotted_refs: list[Run] = []
    for run, label in zip(runs, labels):
        new_ref = not any(_same_reference(run, r) for r in plotted_refs)
        for ax, joint in zip(axes, joints):
            if new_ref and (ref := column(run, run.q_d, joint)) is not None:
                name = "reference" if not plotted_refs else f"reference ({label})"
                ax.plot(*_envelope(run.t, ref), "k--", linewidth=1.2, label=name)
            if (q := column(run, run.q, joint)) is not None:
                ax.plot(*_envelope(run.t, q), linewidth=0.9, label=label)
        if new_ref:
            plotted_refs.append(run)
    for ax in axes:
        ax.set_ylabel("angle (rad)")
    written.append(_save(fig, axes, out / FIGURE_FILES["tracking"], marks))

    for key, attr, title, unit in (
            ("torque", "u_cmd", "Control inputs (commanded torque)", "torque (N·m)"),
            ("error", "e1", "Tracking errors e1 = q_d − q", "error (rad)")):
        fig, axes = _figure(joints, title)
        for run, label in zip(runs, labels):
            for ax, joint in zip(axes, joints):
                if (y := column(run, getattr(run, attr), joint)) is not None:
                    ax.plot(*_envelope(run.t, y), linewidth=0.8, label=label)
        for ax in axes:
            ax.set_ylabel(unit)
        written.append(_save(fig, axes, out / FIGURE_FILES[key], marks))

    if any(run.s is not None for run in runs):
        fig, axes = _figure(joints, "Sliding variables s")
        for run, label in zip(runs, labels):
            for ax, joint in zip(axes, joints):
                if (y := column(run, run.s, joint)) is not None:
                    ax.plot(*_envelope(run.t, y), linewidth=0.8, label=label)
        for ax in axes:
            ax.set_ylabel("s (rad/s)")
        written.append(_save(fig, axes, out / FIGURE_FILES["sliding"], marks))

    if any(run.P is not None for run in runs):
        fig, axes = _figure(joints, "Adaptive gain P = 1 − exp(−(s/ε)^(2m))")
        for run, label in zip(runs, labels):
            for ax, joint in zip(axes, joints):
                y = column(run, run.P, joint)
                if y is not None and np.any(y > 0):
                    tp, yp = _envelope(run.t, np.log10(np.where(y > 0, y, np.nan)))
                    ax.plot(tp, 10.0 ** yp, linewidth=0.8, label=label)
        for ax in axes:
            ax.set_ylabel("P (1)")
            ax.set_yscale("log")
        written.append(_save(fig, axes, out / FIGURE_FILES["adaptive_gain"], marks))
    return written
