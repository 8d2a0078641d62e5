"""QoS profiles stored in a bag: presets and partial mappings as rosbags' Qos (rosbag2 format 9)."""
from __future__ import annotations

from enum import Enum
from typing import Any, Mapping, Sequence, TypeVar, Union

from rosbags.interfaces import (
    Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9

from exo_afoftsmc.base.errors import BagError

__all__ = ["QOS_PRESETS", "QosSpec", "qos_list", "qos_profile", "to_qos"]

QosSpec = Union[str, Mapping[str, Any], Sequence[Mapping[str, Any]]]
EnumT = TypeVar("EnumT", bound=Enum)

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


def qos_list(profiles: QosSpec) -> list[Qos]:
    """One Qos per publisher: a preset, a mapping or a list of them."""
    return [to_qos(p) for p in ([profiles] if isinstance(profiles, (str, Mapping))
                                else profiles)]
