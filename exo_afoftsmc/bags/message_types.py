"""Message types of the bags: the rosbags typestore of ROS 2 Jazzy, definitions, CDR bytes.

No rclpy here: message definitions and (de)serialisation come from rosbags.
"""
from __future__ import annotations

import functools
from typing import Any

from rosbags.typesys import Stores, get_typestore

from exo_afoftsmc.base.errors import BagError

__all__ = ["definition", "deserialize", "known_type", "normalize_msgtype", "require_known_type",
           "serialize", "type_hash", "typestore"]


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


def require_known_type(msgtype: str, topic: str) -> None:
    """BagError naming ``topic`` unless the Jazzy typestore defines ``msgtype``."""
    if not known_type(msgtype):
        raise BagError(topic, f"message type '{msgtype}' is not in the ROS 2 Jazzy typestore")


@functools.cache
def definition(msgtype: str) -> tuple[str, str]:
    """(full ros2msg definition text with its dependencies, RIHS01 type hash)."""
    store = typestore()
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)


def type_hash(msgtype: str, recorded: str) -> str:
    """The recorded type hash, else the Jazzy one of a known type, else ``""``."""
    return recorded or (typestore().hash_rihs01(msgtype) if known_type(msgtype) else "")


def serialize(msg_obj: object, msgtype: str) -> bytes:
    """CDR bytes of a rosbags message object (as a ROS 2 publisher would put on the wire)."""
    msgtype = normalize_msgtype(msgtype)
    require_known_type(msgtype, msgtype)
    return bytes(typestore().serialize_cdr(msg_obj, msgtype))


def deserialize(data: bytes, msgtype: str) -> object:
    """A rosbags message object from CDR bytes."""
    msgtype = normalize_msgtype(msgtype)
    require_known_type(msgtype, msgtype)
    return typestore().deserialize_cdr(data, msgtype)
