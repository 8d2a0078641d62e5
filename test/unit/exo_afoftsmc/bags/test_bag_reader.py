"""bags.reader: bags read in log-time order, filtered, decoded, described; cut short; refused paths.
"""
from __future__ import annotations

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import Reader as RosbagsReader

from bag_samples import (
    CHUNK_COMPRESSION, CLOCK, JS, STEP, T0, TOPICS, clock, cut_after_middle_chunk, joint_state,
    write_bag,
)
from exo_afoftsmc.bags.reader import bag_info, read_messages, read_raw
from exo_afoftsmc.bags.repair import repair_bag
from exo_afoftsmc.base.errors import BagError, ExoError


def test_read_raw_is_log_time_ordered_filtered_and_byte_identical(bag, stream):
    path, _ = bag
    got = [(m.topic, m.t_ns, m.data) for m in read_raw(path)]
    assert got == sorted(stream, key=lambda m: m[1])
    joints = list(read_raw(path, ["/joint_states"]))
    assert [m.data for m in joints] == [joint_state(i) for i in range(1500)]
    assert {m.msgtype for m in joints} == {JS}
    two = [m.topic for m in read_raw(path, topics=("/clock", "/effort"))]
    assert sorted(set(two)) == ["/clock", "/effort"] and len(two) == 3000


def test_read_messages_deserialises_what_was_written(bag):
    path, _ = bag
    decoded = [msg for _, msg in read_messages(path, ["/joint_states"])]
    assert len(decoded) == 1500
    assert list(decoded[7].name) == ["hip", "knee"]
    np.testing.assert_array_equal(decoded[7].position, [0.007, -0.014])
    np.testing.assert_array_equal(decoded[1499].effort, [0.5, -749.5])
    assert decoded[1499].header.stamp.sec == 1
    efforts = [msg.data[0] for _, msg in read_messages(path, ["/effort"])]
    assert efforts == [float(i) for i in range(1500)]


def test_bag_info_reports_counts_and_span(bag, stream):
    path, compression = bag
    info = bag_info(path)
    assert info["complete"] and info["has_metadata_yaml"]
    assert info["compression"] == CHUNK_COMPRESSION[compression]
    assert info["message_count"] == len(stream)
    assert (info["start_ns"], info["end_ns"]) == (T0, T0 + 1499 * STEP)
    assert info["duration_ns"] == 1499 * STEP
    assert {t: v["count"] for t, v in info["topics"].items()} == {t: 1500 for t in TOPICS}
    assert {t: v["type"] for t, v in info["topics"].items()} == {
        t: v[0] for t, v in TOPICS.items()}


def test_messages_written_out_of_time_order_are_read_back_in_order(tmp_path):
    times = [T0 + (i % 50) * 7 * STEP + (i // 50) * STEP for i in range(2000)]
    stream = [("/joint_states", t, joint_state(i)) for i, t in enumerate(times)]
    path = write_bag(tmp_path / "shuffled", stream, chunk_size=4096,
                     topics={"/joint_states": (JS, "reliable")})
    got = [(m.t_ns, m.data) for m in read_raw(path)]
    assert got == [(t, d) for _, t, d in sorted(stream, key=lambda m: m[1])]
    with RosbagsReader(path) as reader:
        assert [t for _, t, _ in reader.messages()] == sorted(times)


def test_equal_stamps_keep_write_order_across_chunks(tmp_path):
    stream = [("/joint_states", T0, joint_state(i)) for i in range(3000)]
    path = write_bag(tmp_path / "ties", stream, chunk_size=2048,
                     topics={"/joint_states": (JS, "reliable")})
    assert bag_info(path)["chunk_count"] > 10
    assert [m.data for m in read_raw(path)] == [d for _, _, d in stream]


def test_silent_topic_is_listed_with_zero_messages(tmp_path):
    path = write_bag(tmp_path / "silent", [("/clock", T0, clock(0))],
                     topics={"/clock": (CLOCK, "reliable"), "/diagnostics":
                             ("diagnostic_msgs/msg/DiagnosticArray", "reliable")})
    with RosbagsReader(path) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {"/clock": 1,
                                                                     "/diagnostics": 0}
    assert bag_info(path)["topics"]["/diagnostics"]["count"] == 0
    assert list(read_raw(path, ["/diagnostics"])) == []


def test_missing_bag_is_a_bag_error_naming_the_path(tmp_path):
    missing = tmp_path / "nope"
    for call in (read_raw, bag_info, repair_bag, read_messages):
        with pytest.raises(BagError, match="nope"):
            call(missing)
    assert issubclass(BagError, ExoError)


def test_directory_without_bag_files_is_not_a_rosbag2_directory(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(BagError, match="not a rosbag2 directory") as err:
        read_raw(tmp_path / "empty")
    assert str(tmp_path / "empty") in str(err.value)


def test_file_that_is_not_mcap_is_rejected(tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "bad_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="not an MCAP file"):
        read_raw(bad)


def test_unknown_topic_is_a_bag_error_naming_it(bag):
    with pytest.raises(BagError, match="/no_such_topic"):
        read_raw(bag[0], ["/joint_states", "/no_such_topic"])
    with pytest.raises(BagError, match="/no_such_topic"):
        read_messages(bag[0], ["/no_such_topic"])


def test_foreign_type_reads_raw_but_not_deserialised(tmp_path):
    path = tmp_path / "foreign"
    path.mkdir()
    with open(path / "foreign_0.mcap", "wb") as handle:
        writer = McapWriter(handle)
        writer.start(profile="ros2")
        schema = writer.register_schema("my_pkg/msg/Gait", "ros2msg", b"float64 phase\n")
        channel = writer.register_channel("/gait", "cdr", schema,
                                          {"offered_qos_profiles": "", "topic_type_hash": ""})
        writer.add_message(channel, log_time=5, publish_time=5, data=b"\0\1\0\0" + bytes(8))
        writer.finish()
    assert [m.topic for m in read_raw(path)] == ["/gait"]
    with pytest.raises(BagError, match="/gait") as err:
        read_messages(path)
    assert "my_pkg/msg/Gait" in str(err.value)


def test_bag_cut_short_is_read_in_time_order_with_ties_in_write_order(tmp_path):
    times = [T0 + (i % 40) * STEP + (i // 400) * 40 * STEP for i in range(2400)]
    stream = [("/joint_states", t, joint_state(i)) for i, t in enumerate(times)]
    intact = write_bag(tmp_path / "intact", stream, chunk_size=2048,
                       topics={"/joint_states": (JS, "reliable")})
    crashed = tmp_path / "crashed"
    kept = cut_after_middle_chunk(intact, crashed, stream, 100)
    got = [(m.t_ns, m.data) for m in read_raw(crashed)]
    assert got == [(t, d) for _, t, d in sorted(kept, key=lambda m: m[1])]
    assert len({t for t, _ in got}) < len(got)
