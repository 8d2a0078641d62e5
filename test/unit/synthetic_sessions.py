"""Synthetic therapy sessions for run bags: the reference's transitions on /exo_reference/mode
laid out by hand, with the steps each one should cover, and the per-mode metrics computed here
in plain Python (via synthetic_runs.expected_metrics), never by the code under test."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from exo_afoftsmc.analysis.messages import MODE_TOPIC, SESSION_STATUS
from exo_afoftsmc.bags.message_types import serialize
from synthetic_runs import DIAG, DT, T_NS, Scenario, expected_metrics, msg_types, ros_time

OK, WARN = 0, 1
GAIT_START_NS = 50 * T_NS
#: (stamp, mode, previous, reason, level, log times): one bag message per log time. "starting"
#: is stamped between steps 300 and 301 and logged after "walking"; "walking" comes twice.
SESSION = (
    (GAIT_START_NS, "standing", "", "session start", OK, (50 * T_NS,)),
    (300 * T_NS + T_NS // 2, "starting", "standing", "start requested", OK, (850 * T_NS,)),
    (800 * T_NS, "walking", "starting", "start ramp done", OK, (820 * T_NS, 900 * T_NS)),
    (1400 * T_NS, "stopping", "walking", "stop requested", OK, (1400 * T_NS,)),
    (1600 * T_NS + T_NS // 4, "standing", "stopping", "stopped", OK, (1601 * T_NS,)),
    (1800 * T_NS, "starting", "standing", "start requested", OK, (1800 * T_NS,)),
    (1900 * T_NS, "standing", "starting", "e-stop", WARN, (1905 * T_NS,)),
)
#: The steps [first, stop) of each mode in SESSION, worked out by hand.
SPANS = {
    "unknown": [(0, 50)],
    "standing": [(50, 301), (1601, 1800), (1900, 2000)],
    "starting": [(301, 800), (1800, 1900)],
    "walking": [(800, 1400)],
    "stopping": [(1400, 1601)],
}
TRANSIENTS = (0.03, 0.04, 0.02, 0.05, 0.025, 0.035, 0.06)


def mode_message(stamp_ns: int, mode: str, previous: str = "", reason: str = "", *,
                 level: int = OK, values: dict[str, str | None] | None = None,
                 name: str = SESSION_STATUS, other_first: bool = False) -> bytes:
    """A DiagnosticArray as the reference publishes one transition; ``values`` overrides
    (None removes a key); ``other_first`` puts another node's status before the session's."""
    t = msg_types()
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status_type = t["diagnostic_msgs/msg/DiagnosticStatus"]
    fields: dict[str, str | None] = {
        "mode": mode, "previous": previous, "reason": reason,
        "gait_time": repr((stamp_ns - GAIT_START_NS) * 1e-9), "cadence": "0.9", "rom": "1.0",
        "step_height": "0.05", **(values or {})}
    status = status_type(level=level, name=name, message=mode, hardware_id="exo_reference",
                         values=[kv(key=k, value=v) for k, v in fields.items() if v is not None])
    other = status_type(level=OK, name="exo_controller: loop", message="ok", hardware_id="exo",
                        values=[kv(key="mode", value="bogus")])
    msg = t[DIAG](header=t["std_msgs/msg/Header"](stamp=ros_time(stamp_ns), frame_id=""),
                  status=[other, status] if other_first else [status])
    return serialize(msg, DIAG)


def mode_extra(messages: Sequence[tuple[int, bytes]]) -> list[tuple[str, str, str, int, bytes]]:
    return [(MODE_TOPIC, DIAG, "transient_local", log_ns, data)
            for log_ns, data in messages]


def session_scenario() -> Scenario:
    """Errors with a decaying transient from each transition, so each interval settles anew."""
    sc = Scenario(n=2000, seed=3)
    e = np.stack([0.002 * np.sin(7 * sc.t), 0.003 * np.cos(5 * sc.t)], axis=1)
    for (stamp, *_), amplitude in zip(SESSION, TRANSIENTS):
        since = sc.t - stamp * 1e-9
        e += np.where(since >= 0, amplitude * np.exp(-np.maximum(since, 0) / 0.04), 0.0)[:, None] \
            * np.array([1.0, -0.7])
    sc.e = e
    sc.q_d = sc.q + e
    sc.dq_d = sc.dq + np.gradient(e, DT, axis=0)
    return sc


def session_messages() -> list[tuple[int, bytes]]:
    return [(log_ns, mode_message(stamp, mode, previous, reason, level=level,
                                  other_first=mode == "stopping"))
            for stamp, mode, previous, reason, level, logs in SESSION for log_ns in logs]


def expected_pooled(sc: Scenario, spans: Sequence[tuple[int, int]], band: float,
                    s_band: float) -> list[dict]:
    """The metrics of the steps in ``spans`` together: point-wise over all of them, chattering
    inside each span over their total length, settle time the worst span's from its start."""
    rows = [k for a, b in spans for k in range(a, b)]
    pooled = expected_metrics(sc.t[rows], sc.e[rows], sc.u[rows], sc.s[rows], DT, band, s_band)
    for j, m in enumerate(pooled):
        m["chattering"] = (sum(abs(sc.u[k + 1, j] - sc.u[k, j])
                               for a, b in spans for k in range(a, b - 1)) / (len(rows) * DT))
        m["settle_time"] = max(
            expected_metrics(sc.t[a:b] - sc.t[a], sc.e[a:b], sc.u[a:b], None, DT, band)[j]
            ["settle_time"] for a, b in spans)
    return pooled
