"""The transitions of the reference's session state machine (standing, starting, walking,
stopping), as a run bag records them on :data:`~exo_afoftsmc.analysis.messages.MODE_TOPIC`: one
DiagnosticArray per transition, stamped with the time of the transition.

:func:`mode_changes` reads them, :func:`distinct_changes` drops re-delivered ones and
:func:`mode_warnings` says what looks wrong in them. :mod:`exo_afoftsmc.analysis.modes` gives
the mode of every step of a run from them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

from exo_afoftsmc.analysis.messages import (DIAGNOSTIC_ARRAY, MODE_TOPIC, NS, SESSION_STATUS,
                                            deserialize, time_ns)
from exo_afoftsmc.base.errors import BagError

__all__ = ["MODES", "ModeChange", "distinct_changes", "mode_changes", "mode_warnings"]

#: The modes of the reference's session state machine, in their usual order.
MODES = ("standing", "starting", "walking", "stopping")

_MODE_TEXTS = ("mode", "previous", "reason")
_MODE_NUMBERS = ("gait_time", "cadence", "rom", "step_height")
_LEVEL_OK = 0


@dataclass(frozen=True)
class ModeChange:
    """One transition of the reference's session state machine, read from the mode topic.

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


def mode_changes(payloads: Sequence[bytes], origin_ns: int) -> tuple[list[ModeChange], int]:
    """Every session transition on :data:`MODE_TOPIC`, sorted by stamp (ties in arrival order),
    and the number of messages without a session status."""
    found: list[ModeChange] = []
    foreign = 0
    for i, data in enumerate(payloads):
        msg = deserialize(data, DIAGNOSTIC_ARRAY, MODE_TOPIC)
        stamp = time_ns(msg.header.stamp)
        where = f"message {i} (stamp {stamp / NS:.9f} s)"
        sessions = [status for status in msg.status if status.name == SESSION_STATUS]
        foreign += not sessions
        found += [_session_change(status, where, stamp, origin_ns) for status in sessions]
    found.sort(key=lambda change: change.stamp_ns)
    return found, foreign


def distinct_changes(found: Sequence[ModeChange]) -> list[ModeChange]:
    """The first of each (stamp, mode): a re-delivered latched message is one transition."""
    seen: set[tuple[int, str]] = set()
    changes = []
    for change in found:
        if (change.stamp_ns, change.mode) not in seen:
            seen.add((change.stamp_ns, change.mode))
            changes.append(change)
    return changes


def mode_warnings(changes: Sequence[ModeChange], foreign: int, last_ns: int) -> list[str]:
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
