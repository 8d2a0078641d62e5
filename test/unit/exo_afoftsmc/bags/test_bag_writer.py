"""bags.writer: what BagWriter writes, checked with independent readers (rosbags, mcap, the
ROS 2 decoder of mcap-ros2-support, PlotJuggler's parser), crash safety and refused input.

The files are written by rosbags' Writer (through BagWriter), so rosbags' layout is expected:
``<bag>.mcap``, ``ros_distro: rosbags``, chunk CRCs and the summary CRC left at 0 (the MCAP
spec's "not computed").
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.interfaces import QosDurability, QosReliability

from bag_samples import (
    CHUNK_COMPRESSION, CLOCK, F64, JAZZY_HASHES, JS, MCAP_MAGIC, REPO_ROOT, STEP, T0, TOPICS,
    ZSTD_FRAME_MAGIC, clock, effort_array, joint_state, mcap_file, mcap_ros2_fields,
    plotjuggler_fields, sample_fields,
)
from exo_afoftsmc.bags.message_types import typestore
from exo_afoftsmc.bags.qos import qos_profile
from exo_afoftsmc.bags.reader import read_raw
from exo_afoftsmc.bags.repair import repair_bag
from exo_afoftsmc.bags.writer import BagWriter
from exo_afoftsmc.base.errors import BagError


def test_rosbags_reader_reads_every_message_byte_identical(bag, stream):
    path, _ = bag
    with RosbagsReader(path) as reader:
        assert reader.message_count == len(stream)
        assert reader.ros_distro == "rosbags"
        connections = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in connections.items()} == {
            t: v[0] for t, v in TOPICS.items()}
        assert {t: c.msgcount for t, c in connections.items()} == {
            "/clock": 1500, "/joint_states": 1500, "/effort": 1500}
        assert {t: c.digest for t, c in connections.items()} == {
            t: JAZZY_HASHES[v[0]] for t, v in TOPICS.items()}
        effort_qos = connections["/effort"].ext.offered_qos_profiles[0]
        assert effort_qos.durability == QosDurability.TRANSIENT_LOCAL
        assert effort_qos.reliability == QosReliability.RELIABLE
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert sorted(got, key=lambda m: m[1]) == got
    assert sorted(got) == sorted(stream)
    store = typestore()
    for topic, _, data in got[:30]:
        store.deserialize_cdr(data, connections[topic].msgtype)


def test_mcap_reader_sees_ros2_profile_schemas_channels_and_indexes(bag, stream):
    path, compression = bag
    with open(mcap_file(path), "rb") as handle:
        reader = make_reader(handle)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {JS, F64, CLOCK}
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        js_def = schemas[JS].data.decode()
        assert js_def.splitlines()[:5] == ["std_msgs/Header header", "string[] name",
                                           "float64[] position", "float64[] velocity",
                                           "float64[] effort"]
        assert "=" * 80 + "\nMSG: std_msgs/Header\n" in js_def
        assert "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec" in js_def
        channels = {c.topic: c for c in summary.channels.values()}
        assert {c.message_encoding for c in channels.values()} == {"cdr"}
        for topic, (msgtype, qos) in TOPICS.items():
            meta = channels[topic].metadata
            profiles = yaml.safe_load(meta["offered_qos_profiles"])
            assert isinstance(meta["offered_qos_profiles"], str)
            assert profiles[0]["reliability"] == "reliable"
            assert profiles[0]["durability"] == ("transient_local" if qos == "transient_local"
                                                 else "volatile")
        stats = summary.statistics
        assert stats.message_count == len(stream)
        assert stats.message_start_time == T0
        assert stats.message_end_time == T0 + 1499 * STEP
        assert sorted(stats.channel_message_counts.values()) == [1500, 1500, 1500]
        assert len(summary.chunk_indexes) > 3
        assert {ci.compression for ci in summary.chunk_indexes} == {
            CHUNK_COMPRESSION[compression]}
        assert all(ci.message_index_offsets and ci.message_index_length > 0
                   for ci in summary.chunk_indexes)
        if compression == "zstd":
            assert all(ci.compressed_size < ci.uncompressed_size
                       for ci in summary.chunk_indexes)
        else:
            assert all(ci.compressed_size == ci.uncompressed_size
                       for ci in summary.chunk_indexes)
        handle.seek(0)
        got = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(handle).iter_messages()]
    assert sorted(got) == sorted(stream)
    assert [m[1] for m in got] == sorted(m[1] for m in got)


def test_mcap_stream_has_compressed_chunks_message_indexes_and_valid_crcs(bag, stream):
    path, compression = bag
    with open(mcap_file(path), "rb") as handle:
        records = list(StreamReader(handle, emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    indexes = [r for r in records if isinstance(r, MessageIndex)]
    assert chunks and {c.compression for c in chunks} == {CHUNK_COMPRESSION[compression]}
    assert sum(len(i.records) for i in indexes) == len(stream)
    inside = [r for c in chunks for r in breakup_chunk(c, validate_crc=True)
              if isinstance(r, McapMessage)]
    assert len(inside) == len(stream)
    assert not [r for r in records if isinstance(r, McapMessage)]


def test_default_bag_has_zstd_chunks_and_no_whole_file_compression(tmp_path):
    path = tmp_path / "default"
    with BagWriter(path, chunk_size=4096) as writer:
        writer.add_topic("/joint_states", JS)
        for i in range(2000):
            writer.write("/joint_states", T0 + i * STEP, joint_state(i))
    assert sorted(p.name for p in path.iterdir()) == ["default.mcap", "metadata.yaml"]
    data = mcap_file(path).read_bytes()
    # a plain MCAP file, not one compressed whole (a zstd frame, rosbag2's "file" mode)
    assert data[:8] == MCAP_MAGIC and data[-8:] == MCAP_MAGIC
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["compression_mode"] == "" and info["compression_format"] == ""
    assert info["relative_file_paths"] == ["default.mcap"]
    with open(mcap_file(path), "rb") as handle:
        records = list(StreamReader(handle, emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert len(chunks) > 10 and {c.compression for c in chunks} == {"zstd"}
    assert all(c.data[:4] == ZSTD_FRAME_MAGIC and len(c.data) < c.uncompressed_size
               for c in chunks)
    assert not [r for r in records if isinstance(r, McapMessage)]


@pytest.mark.parametrize("fields_of", [mcap_ros2_fields, plotjuggler_fields],
                         ids=["mcap_ros2", "plotjuggler"])
def test_mcap_ros2_support_and_plotjuggler_parser_decode_every_message(bag, stream, fields_of):
    path, _ = bag
    got = sorted(fields_of(mcap_file(path)), key=lambda m: (m[1], m[0]))
    expected = sorted(((topic, t, sample_fields(topic, (t - T0) // STEP))
                       for topic, t, _ in stream), key=lambda m: (m[1], m[0]))
    assert len(got) == len(expected) == 4500
    assert got == expected


def test_metadata_yaml_has_rosbag2_v9_fields(bag, stream):
    path, _ = bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    file_name = "run1.mcap"
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["message_count"] == len(stream)
    assert info["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert info["duration"] == {"nanoseconds": 1499 * STEP}
    assert info["relative_file_paths"] == [file_name]
    assert info["files"] == [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": T0},
                              "duration": {"nanoseconds": 1499 * STEP},
                              "message_count": len(stream)}]
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert not info["custom_data"]
    assert info["ros_distro"] == "rosbags"
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(TOPICS)
    for name, (msgtype, qos) in TOPICS.items():
        meta = topics[name]["topic_metadata"]
        assert topics[name]["message_count"] == 1500
        assert meta["type"] == msgtype
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == JAZZY_HASHES[msgtype]
        profile = meta["offered_qos_profiles"][0]
        assert profile["reliability"] == "reliable"
        assert profile["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        assert profile["history"] == "keep_last"
    assert not any(p.name.endswith(".tmp") for p in path.iterdir())


def test_writer_passes_custom_data_and_dict_qos(tmp_path):
    path = tmp_path / "custom"
    with BagWriter(path, custom_data={"controller": "afoftsmc"}) as writer:
        writer.add_topic("/x", F64, {"reliability": "best_effort", "depth": 3})
        writer.write("/x", T0, effort_array(1))
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"] == {"controller": "afoftsmc"}
    profile = info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0]
    assert (profile["reliability"], profile["depth"], profile["durability"]) == (
        "best_effort", 3, "volatile")
    with RosbagsReader(path) as reader:
        assert reader.storage.metadata.custom == {"controller": "afoftsmc"}
        qos = reader.connections[0].ext.offered_qos_profiles[0]
        assert qos.reliability == QosReliability.BEST_EFFORT


def test_close_is_idempotent_and_closed_writer_refuses_writes(tmp_path):
    writer = BagWriter(tmp_path / "once")
    writer.add_topic("/clock", CLOCK)
    writer.write("/clock", T0, clock(0))
    writer.close()
    first = mcap_file(tmp_path / "once").read_bytes()
    writer.close()
    assert mcap_file(tmp_path / "once").read_bytes() == first
    with pytest.raises(BagError, match="closed"):
        writer.write("/clock", T0, clock(1))


KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    from exo_afoftsmc.bags.writer import BagWriter
    sys.path.insert(0, sys.argv[2])
    from bag_samples import joint_state
    writer = BagWriter(sys.argv[1], chunk_size=4096)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range(2000):
        writer.write("/joint_states", 10**9 + i, joint_state(i))
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_writer_killed_with_sigkill_leaves_a_readable_prefix(tmp_path):
    path = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(path),
                           str(Path(__file__).parent)], env=env, timeout=300)
    assert proc.returncode == -signal.SIGKILL
    assert not (path / "metadata.yaml").exists()
    recovered = [m.data for m in read_raw(path)]
    # at most the chunk in progress is lost: every finished chunk reached the OS
    smallest = 9 + 22 + min(len(joint_state(i)) for i in range(2000))
    assert 2000 - 4096 // smallest - 1 <= len(recovered) < 2000
    assert recovered == [joint_state(i) for i in range(len(recovered))]
    repair_bag(path)
    with RosbagsReader(path) as reader:
        assert [bytes(d) for _, _, d in reader.messages()] == recovered


def test_existing_bag_is_not_overwritten(bag):
    path, _ = bag
    before = mcap_file(path).read_bytes()
    with pytest.raises(BagError, match="refusing to overwrite"):
        BagWriter(path)
    assert mcap_file(path).read_bytes() == before


def test_unknown_message_type_is_refused_when_adding_a_topic(tmp_path):
    with BagWriter(tmp_path / "types") as writer:
        with pytest.raises(BagError, match="my_pkg/msg/Gait"):
            writer.add_topic("/gait", "my_pkg/msg/Gait")
        with pytest.raises(BagError, match="/not_added"):
            writer.write("/not_added", T0, b"\0\1\0\0")
        writer.add_topic("/clock", CLOCK)
        with pytest.raises(BagError, match="already added"):
            writer.add_topic("/clock", JS)
        with pytest.raises(BagError, match="time stamp"):
            writer.write("/clock", -1, clock(0))


def test_bad_writer_options_are_refused_before_creating_anything(tmp_path):
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "c", compression="bz2")
    with pytest.raises(BagError, match="compression must be one of .'zstd', 'none'."):
        BagWriter(tmp_path / "l", compression="lz4")
    with pytest.raises(BagError, match="chunk_size"):
        BagWriter(tmp_path / "s", chunk_size=0)
    with pytest.raises(BagError, match="chunk_size .* 1 MiB"):
        BagWriter(tmp_path / "b", chunk_size=(1 << 20) + 1)
    with pytest.raises(BagError, match="preset"):
        qos_profile("fastest")
    with BagWriter(tmp_path / "q") as writer:
        with pytest.raises(BagError, match="qos.durability"):
            writer.add_topic("/x", F64, {"durability": "forever"})
        assert writer.counts == {}
    assert not any((tmp_path / name).exists() for name in "clsb")
