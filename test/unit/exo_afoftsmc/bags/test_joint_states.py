"""bags.joint_states: the batched JointState CDR decoder against rosbags and rclpy, on random
messages of many layouts, both byte orders, undefined padding and trailing bytes."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pytest

from exo_afoftsmc.bags.message_types import typestore
from exo_afoftsmc.bags.joint_states import decode_joint_states
from exo_afoftsmc.base.errors import BagError
from synthetic_runs import JS, J, joint_state, msg_types


def _random_message(rng: np.random.Generator, names: list[str], frame: str,
                    lengths: tuple[int, int, int]):
    t = msg_types()
    sec = int(rng.integers(-2**31, 2**31))
    nsec = int(rng.integers(0, 10**9))
    arrays = [rng.normal(0, 10, n) * 10.0 ** rng.integers(-300, 300, n) for n in lengths]
    return t[JS](header=t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame),
        name=names, position=arrays[0], velocity=arrays[1], effort=arrays[2])


def _random_layouts(rng: np.random.Generator, count: int) -> list[tuple]:
    alphabet = list("abcdefghijklmnopqrstuvwxyz_/0123456789") + ["é", "ß", "→"]
    layouts = []
    for _ in range(count):
        names = ["".join(rng.choice(alphabet, int(rng.integers(0, 13))))
                 for _ in range(int(rng.integers(0, 6)))]
        frame = "".join(rng.choice(alphabet, int(rng.integers(0, 10))))
        lengths = tuple(int(rng.choice([len(names), 0, int(rng.integers(0, 7))]))
                        for _ in range(3))
        layouts.append((names, frame, lengths))
    return layouts


def _check_decoded(blocks, expected: Sequence) -> None:
    seen = np.zeros(len(expected), dtype=bool)
    for block in blocks:
        for row, i in enumerate(block.index):
            msg = expected[i]
            assert not seen[i]
            seen[i] = True
            assert block.names == tuple(msg.name)
            assert block.stamp_ns[row] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            for field in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(block, field)[row], getattr(msg, field))
    assert seen.all()


def test_decoder_equals_rosbags_on_random_joint_states():
    rng = np.random.default_rng(7)
    layouts = _random_layouts(rng, 40)
    store = typestore()
    payloads, expected = [], []
    for _ in range(600):
        names, frame, lengths = layouts[int(rng.integers(len(layouts)))]
        msg = _random_message(rng, names, frame, lengths)
        little = bool(rng.random() < 0.85)
        data = bytes(store.serialize_cdr(msg, JS, little_endian=little))
        payloads.append(data)
        expected.append(store.deserialize_cdr(data, JS))
    blocks = decode_joint_states(payloads)
    _check_decoded(blocks, expected)
    assert len(blocks) < len(payloads) / 4  # layouts were grouped, not decoded one by one


def test_decoder_ignores_padding_and_trailing_bytes():
    rng = np.random.default_rng(11)
    store = typestore()
    payloads, expected = [], []
    for names, frame, lengths in _random_layouts(rng, 12):
        msg = _random_message(rng, names, frame, lengths)
        clean = bytearray(store.serialize_cdr(msg, JS))
        reference = store.deserialize_cdr(bytes(clean), JS)
        for i in range(2, len(clean)):
            if clean[i] != 0:
                continue
            probe = bytearray(clean)
            probe[i] = 0xA5
            try:
                changed = store.deserialize_cdr(bytes(probe), JS)
            except Exception:
                continue
            if (changed.name == reference.name and changed.header.frame_id == reference.header.frame_id
                    and all(np.array_equal(getattr(changed, f), getattr(reference, f))
                            for f in ("position", "velocity", "effort"))
                    and changed.header.stamp == reference.header.stamp):
                clean[i] = int(rng.integers(1, 256))
        for extra in (0, 3, 8):
            payloads.append(bytes(clean) + bytes(rng.integers(0, 256, extra, dtype=np.uint8)))
            expected.append(reference)
    _check_decoded(decode_joint_states(payloads), expected)


def test_decoder_equals_rclpy_serialisation():
    import rclpy.serialization as serialization      # the ROS install must work: no skip
    import sensor_msgs.msg as sensor_msgs
    rng = np.random.default_rng(5)
    payloads, expected = [], []
    for names, frame, lengths in _random_layouts(rng, 30):
        msg = sensor_msgs.JointState()
        msg.header.stamp.sec = int(rng.integers(0, 2**31))
        msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
        msg.header.frame_id = frame
        msg.name = names
        msg.position, msg.velocity, msg.effort = (rng.normal(0, 1, n).tolist() for n in lengths)
        payloads.append(bytes(serialization.serialize_message(msg)))
        expected.append(msg)
    for block in decode_joint_states(payloads):
        for row, i in enumerate(block.index):
            msg = expected[i]
            assert block.names == tuple(msg.name)
            assert block.stamp_ns[row] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            for field in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(block, field)[row],
                                              np.asarray(getattr(msg, field)))


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00\x01", b"\x00\x07\x00\x00" + bytes(40),
                                  joint_state(0, J, [1.0, 2.0])[:-9]])
def test_decoder_rejects_malformed_bytes(data):
    with pytest.raises(BagError, match="message 0"):
        decode_joint_states([data], "/joint_states")
