"""bags.repair: a bag cut short (as SIGKILL leaves it) made complete from its whole chunks.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import Reader as RosbagsReader

from bag_samples import (
    JAZZY_HASHES, JS, STEP, T0, TOPICS, chunk_ends_and_counts, cut_after_middle_chunk, joint_state,
    mcap_file, mcap_ros2_fields, plotjuggler_fields, sample_fields, write_bag,
)
from exo_afoftsmc.bags.message_types import typestore
from exo_afoftsmc.bags.reader import bag_info, read_raw
from exo_afoftsmc.bags.repair import repair_bag
from exo_afoftsmc.base.errors import BagError


@pytest.mark.parametrize("fraction", [0.0004, 0.2, 0.5, 0.77, 0.999])
@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_truncated_bag_reads_complete_chunks_and_repairs(tmp_path, stream, fraction,
                                                         compression):
    intact = write_bag(tmp_path / "intact", stream, compression=compression, chunk_size=8192)
    data = mcap_file(intact).read_bytes()
    cut = int(len(data) * fraction)
    expected_n = sum(n for end, n in chunk_ends_and_counts(mcap_file(intact)) if end <= cut)
    expected = stream[:expected_n]

    crashed = tmp_path / "crashed"
    crashed.mkdir()
    mcap_file(crashed).write_bytes(data[:cut])
    assert [(m.topic, m.t_ns, m.data) for m in read_raw(crashed)] == expected
    assert bag_info(crashed)["complete"] is False

    report = repair_bag(crashed)
    assert report["message_count"] == expected_n
    assert Path(report["damaged_copy"]).read_bytes() == data[:cut]
    with RosbagsReader(crashed) as reader:
        assert reader.message_count == expected_n
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert sorted(got) == sorted(expected)
    for topic in TOPICS:
        assert counts.get(topic, 0) == sum(1 for m in expected if m[0] == topic)
    with open(mcap_file(crashed), "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary.statistics.message_count == expected_n
    assert bag_info(crashed)["complete"] is True


def test_repaired_bag_opens_in_rosbags_mcap_mcap_ros2_and_plotjuggler(tmp_path, stream):
    intact = write_bag(tmp_path / "intact", stream, chunk_size=8192)
    crashed = tmp_path / "crashed"
    kept = cut_after_middle_chunk(intact, crashed, stream, 50)
    repair_bag(crashed)
    with RosbagsReader(crashed) as reader:
        assert sorted((c.topic, t, bytes(d)) for c, t, d in reader.messages()) == sorted(kept)
    with open(mcap_file(crashed), "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    expected = sorted(((topic, t, sample_fields(topic, (t - T0) // STEP))
                       for topic, t, _ in kept), key=lambda m: (m[1], m[0]))
    assert len(expected) > 100
    for fields_of in (mcap_ros2_fields, plotjuggler_fields):
        assert sorted(fields_of(mcap_file(crashed)), key=lambda m: (m[1], m[0])) == expected


def test_repair_of_complete_bag_changes_nothing(bag):
    path, _ = bag
    before = mcap_file(path).read_bytes()
    report = repair_bag(path)
    assert report["was_complete"] and report["damaged_copy"] is None
    assert mcap_file(path).read_bytes() == before


def test_repair_of_complete_bag_without_metadata_writes_it(bag, stream):
    path, _ = bag
    (path / "metadata.yaml").unlink()
    repair_bag(path)
    with RosbagsReader(path) as reader:
        assert reader.message_count == len(stream)


def test_lz4_bag_of_the_earlier_writer_reads_whole_cut_short_and_repaired(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    text, _ = typestore().generate_msgdef(JS, ros_version=2)
    with open(old / "old_0.mcap", "wb") as handle:
        writer = McapWriter(handle, chunk_size=2048, compression=CompressionType.LZ4)
        writer.start(profile="ros2")
        schema = writer.register_schema(JS, "ros2msg", text.encode())
        channel = writer.register_channel("/joint_states", "cdr", schema, {
            "offered_qos_profiles": "", "topic_type_hash": JAZZY_HASHES[JS]})
        for i in range(600):
            writer.add_message(channel, log_time=T0 + i, publish_time=T0 + i,
                               data=joint_state(i))
        writer.finish()
    assert [m.data for m in read_raw(old)] == [joint_state(i) for i in range(600)]
    assert bag_info(old)["compression"] == "lz4"
    data = (old / "old_0.mcap").read_bytes()
    (old / "old_0.mcap").write_bytes(data[:len(data) // 2])
    kept = [m.data for m in read_raw(old)]
    assert 0 < len(kept) < 600 and kept == [joint_state(i) for i in range(len(kept))]
    report = repair_bag(old)
    assert report["message_count"] == len(kept) and report["file"] == str(old / "old.mcap")
    assert not (old / "old_0.mcap").exists() and (old / "old_0.mcap.damaged").exists()
    with RosbagsReader(old) as reader:
        assert [bytes(d) for _, _, d in reader.messages()] == kept
        assert reader.connections[0].digest == JAZZY_HASHES[JS]


def test_failed_repair_leaves_the_damaged_bag_as_it_was(tmp_path):
    path = tmp_path / "foreign"
    path.mkdir()
    with open(path / "foreign_0.mcap", "wb") as handle:
        writer = McapWriter(handle, chunk_size=256)
        writer.start(profile="ros2")
        schema = writer.register_schema("my_pkg/msg/Gait", "ros2msg", b"float64 phase\n")
        channel = writer.register_channel("/gait", "cdr", schema, {"offered_qos_profiles": ""})
        for i in range(100):
            writer.add_message(channel, log_time=i, publish_time=i, data=b"\0\1\0\0" + bytes(8))
        writer.finish()
    data = (path / "foreign_0.mcap").read_bytes()[:-100]
    (path / "foreign_0.mcap").write_bytes(data)
    assert len(list(read_raw(path))) > 10
    with pytest.raises(BagError, match="cannot repair.*my_pkg/msg/Gait"):
        repair_bag(path)
    assert sorted(p.name for p in path.iterdir()) == ["foreign_0.mcap"]
    assert (path / "foreign_0.mcap").read_bytes() == data
