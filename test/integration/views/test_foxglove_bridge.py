"""``exo_foxglove`` over DDS and the Foxglove WebSocket protocol: a real publisher node sends
JointState and DiagnosticArray messages, the bridge (its own process, an isolated domain)
serves them, and a WebSocket client speaking the Foxglove WebSocket protocol reads the
advertised channels, subscribes and decodes the binary messageData frames (CDR, with rclpy)
back into the values that were published. Every wait is bounded.

The subprotocol is ``foxglove.sdk.v1``: foxglove-sdk 0.30 serves only that one (the successor
of ``foxglove.websocket.v1``, same operations and frames; a client asking for the old name
alone gets HTTP 400). The client offers both, as the Foxglove app does."""
from __future__ import annotations

import asyncio
import json
import re
import struct
import time

import pytest
import websockets
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from exo_afoftsmc.ros import ros_io
from helpers import python_main, read_log, ros_env, running, stop, test_node, wait_for_line, wait_until

SUBPROTOCOL = "foxglove.sdk.v1"
OFFERED = [SUBPROTOCOL, "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01
TIMEOUT_S = 60.0
TOPICS = {ros_io.STATE_TOPIC: JointState, ros_io.INTERNALS_TOPIC: JointState,
          ros_io.DIAGNOSTICS_TOPIC: DiagnosticArray}


def _state(k: int) -> JointState:
    msg = ros_io.make_joint_state(k * 1_000_000, ["hip_flexion_r", "knee_flexion_r"])
    msg.position = [0.001 * k, -0.002 * k]
    msg.velocity = [0.5, 0.25]
    msg.effort = [float(k), 2.0 * k]
    return msg


def _internals(k: int) -> JointState:
    msg = ros_io.make_joint_state(k * 1_000_000, ["e1/hip_flexion_r", "P/knee_flexion_r"])
    msg.position = [1e-3 * k, 1e-12 * k]
    return msg


async def _json(ws, op: str, deadline: float) -> dict:
    while True:
        frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
        if isinstance(frame, str) and json.loads(frame).get("op") == op:
            return json.loads(frame)


async def _session(url: str, publish, deadline: float) -> tuple[list[dict], dict, dict]:
    """Connect, read serverInfo and the channels, subscribe to ours, publish until every topic
    has delivered a frame. Returns (channels, frames by topic, the subprotocol agreed)."""
    async with websockets.connect(url, subprotocols=OFFERED, max_size=None,
                                  proxy=None) as ws:
        info = await _json(ws, "serverInfo", deadline)
        channels: dict[int, dict] = {}
        while set(TOPICS) - {c["topic"] for c in channels.values()}:
            for channel in (await _json(ws, "advertise", deadline))["channels"]:
                channels[channel["id"]] = channel
        ours = {c["id"]: c for c in channels.values() if c["topic"] in TOPICS}
        subs = {i + 1: cid for i, cid in enumerate(ours)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": cid} for sid, cid in subs.items()]}))
        frames: dict[str, list[tuple[int, bytes]]] = {}
        k = 0
        while set(TOPICS) - set(frames):
            assert time.monotonic() < deadline, f"frames only for {sorted(frames)}"
            k += 1
            publish(k)
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.05)
            except asyncio.TimeoutError:
                continue
            while True:
                if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                    sid, log_time = struct.unpack_from("<IQ", frame, 1)
                    frames.setdefault(ours[subs[sid]]["topic"], []).append((log_time, frame[13:]))
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.01)
                except asyncio.TimeoutError:
                    break
        return list(ours.values()), frames, {"info": info, "subprotocol": ws.subprotocol}


@pytest.fixture
def bridge(ros_domain, tmp_path):
    env = ros_env(ros_domain)
    cmd = python_main("exo_afoftsmc.views.foxglove_bridge", "--ros-args", "-p", "port:=0")
    with running(cmd, env, tmp_path / "bridge.log") as proc:
        port = int(wait_for_line(proc, r"serving Foxglove WebSocket on ws://127\.0\.0\.1:(\d+)",
                                 TIMEOUT_S).group(1))
        yield proc, port


def test_the_bridge_serves_what_is_published_as_ros2_cdr(bridge, ros_domain):
    proc, port = bridge
    with test_node("foxglove_probe", ros_domain) as node:
        pubs = {topic: node.create_publisher(kind, topic, ros_io.LOOP_QOS)
                for topic, kind in TOPICS.items()}
        for topic, pub in pubs.items():
            wait_until(lambda pub=pub: pub.get_subscription_count() >= 1, TIMEOUT_S,
                       f"the bridge to subscribe to {topic}", proc)
        sent: dict[str, dict[int, object]] = {t: {} for t in TOPICS}

        def publish(k: int) -> None:
            diag = ros_io.diagnostics(k * 1_000_000, "exo_controller: loop", 0, "running",
                                      {"steps": k})
            for topic, msg in ((ros_io.STATE_TOPIC, _state(k)),
                               (ros_io.INTERNALS_TOPIC, _internals(k)),
                               (ros_io.DIAGNOSTICS_TOPIC, diag)):
                pubs[topic].publish(msg)
                sent[topic][k] = msg

        channels, frames, session = asyncio.run(
            _session(f"ws://127.0.0.1:{port}", publish, time.monotonic() + TIMEOUT_S))

    assert session["subprotocol"] == SUBPROTOCOL
    assert session["info"]["name"] == "exo_foxglove"
    by_topic = {c["topic"]: c for c in channels}
    for topic, kind in TOPICS.items():
        channel = by_topic[topic]
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
        assert channel["schemaName"] == kind.__module__.split(".")[0] + "/msg/" + kind.__name__
        for _, payload in frames[topic]:
            got = deserialize_message(payload, kind)
            k = got.header.stamp.nanosec // 1_000_000 + got.header.stamp.sec * 1000
            want = sent[topic][k]
            if kind is JointState:
                assert serialize_message(got) == serialize_message(want), topic
            else:
                assert [(st.name, st.message, [(v.key, v.value) for v in st.values])
                        for st in got.status] == [(st.name, st.message, [(v.key, v.value) for v in st.values])
                                                  for st in want.status]
        assert len(frames[topic]) >= 1
    assert "sensor_msgs/msg/JointState" == by_topic[ros_io.STATE_TOPIC]["schemaName"]
    assert "MSG: std_msgs/Header" in by_topic[ros_io.STATE_TOPIC]["schema"]
    state = deserialize_message(frames[ros_io.STATE_TOPIC][-1][1], JointState)
    k = state.header.stamp.nanosec // 1_000_000 + state.header.stamp.sec * 1000
    assert list(state.position) == [0.001 * k, -0.002 * k] and list(state.effort) == [k, 2.0 * k]
    diag = deserialize_message(frames[ros_io.DIAGNOSTICS_TOPIC][0][1], DiagnosticArray)
    assert diag.status[0].name == "exo_controller: loop"
    assert stop(proc) == 0, read_log(proc)


def test_a_port_in_use_is_refused_with_a_clear_error(bridge, ros_domain, tmp_path):
    _, port = bridge
    cmd = python_main("exo_afoftsmc.views.foxglove_bridge", "--ros-args", "-p", f"port:={port}")
    with running(cmd, ros_env(ros_domain), tmp_path / "second.log") as second:
        second.wait(timeout=TIMEOUT_S)
        assert second.returncode == 1
        assert re.search(rf"cannot serve on 127\.0\.0\.1:{port}", read_log(second))


def test_bad_parameters_exit_2(ros_domain, tmp_path):
    for args, needle in ((["-p", "port:=70000"], "'port'"),
                         (["-p", "topics:=[/no_type]"], "'topics'")):
        cmd = python_main("exo_afoftsmc.views.foxglove_bridge", "--ros-args", *args)
        with running(cmd, ros_env(ros_domain), tmp_path / "bad.log") as proc:
            proc.wait(timeout=TIMEOUT_S)
            assert proc.returncode == 2, read_log(proc)
            assert needle in read_log(proc)
