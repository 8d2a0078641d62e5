"""bag_io: rosbag2/MCAP bags checked with independent readers (rosbags, mcap), crash recovery.

The files are written by rosbags' Writer (through BagWriter), so rosbags' layout is expected:
``<bag>.mcap``, ``ros_distro: rosbags``, chunk CRCs and the summary CRC left at 0 (the MCAP
spec's "not computed").

Expected values come from the messages the tests build, from the ``mcap`` library's own view
of an intact file, or from ROS 2 Jazzy itself (type hashes as rclpy reports them).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.interfaces import QosDurability, QosReliability

from exo_afoftsmc.bags import bag_io
from exo_afoftsmc.base.errors import BagError, ExoError

JS = "sensor_msgs/msg/JointState"
F64 = "std_msgs/msg/Float64MultiArray"
CLOCK = "rosgraph_msgs/msg/Clock"
# As rclpy 7.1.6 (Jazzy) reports them in TopicEndpointInfo.topic_type_hash.
JAZZY_HASHES = {
    JS: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    F64: "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
    CLOCK: "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
}
T0 = 1_700_000_000_000_000_000
STEP = 1_000_000
REPO_ROOT = Path(__file__).resolve().parents[4]


def _types():
    return bag_io.typestore().types


def joint_state(i: int) -> bytes:
    t = _types()
    msg = t[JS](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=i // 1000, nanosec=(i % 1000) * 10**6),
            frame_id="leg"),
        name=["hip", "knee"], position=np.array([0.001 * i, -0.002 * i]),
        velocity=np.array([float(i), 1.0]), effort=np.array([0.5, -0.5 * i]))
    return bag_io.serialize(msg, JS)


def effort_array(i: int) -> bytes:
    t = _types()
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    msg = t[F64](layout=layout, data=np.array([float(i), -float(i)]))
    return bag_io.serialize(msg, F64)


def clock(i: int) -> bytes:
    t = _types()
    msg = t[CLOCK](clock=t["builtin_interfaces/msg/Time"](sec=i // 1000,
                                                         nanosec=(i % 1000) * 10**6))
    return bag_io.serialize(msg, CLOCK)


def make_stream(n: int) -> list[tuple[str, int, bytes]]:
    """A 1 kHz loop: /clock, /joint_states, /effort every step, same stamp within a step."""
    stream = []
    for i in range(n):
        t = T0 + i * STEP
        stream += [("/clock", t, clock(i)), ("/joint_states", t, joint_state(i)),
                   ("/effort", t, effort_array(i))]
    return stream


TOPICS = {"/clock": (CLOCK, "reliable"), "/joint_states": (JS, "reliable"),
          "/effort": (F64, "transient_local")}


def write_bag(path: Path, stream, *, compression: str = "zstd", chunk_size: int = 1 << 20,
              topics=TOPICS) -> Path:
    with bag_io.BagWriter(path, compression=compression, chunk_size=chunk_size) as writer:
        for topic, (msgtype, qos) in topics.items():
            writer.add_topic(topic, msgtype, qos)
        for topic, t, data in stream:
            writer.write(topic, t, data)
    return path


@pytest.fixture(scope="module")
def stream():
    return make_stream(1500)


CHUNK_COMPRESSION = {"zstd": "zstd", "none": ""}


@pytest.fixture(params=["zstd", "none"])
def bag(request, tmp_path, stream):
    return write_bag(tmp_path / "run1", stream, compression=request.param,
                     chunk_size=32 * 1024), request.param


def mcap_file(bag_dir: Path) -> Path:
    return bag_dir / f"{bag_dir.name}.mcap"


# --------------------------------------------------------------------------- readers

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
    store = bag_io.typestore()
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


def test_read_raw_is_log_time_ordered_filtered_and_byte_identical(bag, stream):
    path, _ = bag
    got = [(m.topic, m.t_ns, m.data) for m in bag_io.read_raw(path)]
    assert got == sorted(stream, key=lambda m: m[1])
    joints = list(bag_io.read_raw(path, ["/joint_states"]))
    assert [m.data for m in joints] == [joint_state(i) for i in range(1500)]
    assert {m.msgtype for m in joints} == {JS}
    two = [m.topic for m in bag_io.read_raw(path, topics=("/clock", "/effort"))]
    assert sorted(set(two)) == ["/clock", "/effort"] and len(two) == 3000


def test_read_messages_deserialises_what_was_written(bag):
    path, _ = bag
    decoded = [msg for _, msg in bag_io.read_messages(path, ["/joint_states"])]
    assert len(decoded) == 1500
    assert list(decoded[7].name) == ["hip", "knee"]
    np.testing.assert_array_equal(decoded[7].position, [0.007, -0.014])
    np.testing.assert_array_equal(decoded[1499].effort, [0.5, -749.5])
    assert decoded[1499].header.stamp.sec == 1
    efforts = [msg.data[0] for _, msg in bag_io.read_messages(path, ["/effort"])]
    assert efforts == [float(i) for i in range(1500)]


def test_bag_info_reports_counts_and_span(bag, stream):
    path, compression = bag
    info = bag_io.bag_info(path)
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
    got = [(m.t_ns, m.data) for m in bag_io.read_raw(path)]
    assert got == [(t, d) for _, t, d in sorted(stream, key=lambda m: m[1])]
    with RosbagsReader(path) as reader:
        assert [t for _, t, _ in reader.messages()] == sorted(times)


def test_equal_stamps_keep_write_order_across_chunks(tmp_path):
    stream = [("/joint_states", T0, joint_state(i)) for i in range(3000)]
    path = write_bag(tmp_path / "ties", stream, chunk_size=2048,
                     topics={"/joint_states": (JS, "reliable")})
    assert bag_io.bag_info(path)["chunk_count"] > 10
    assert [m.data for m in bag_io.read_raw(path)] == [d for _, _, d in stream]


def test_silent_topic_is_listed_with_zero_messages(tmp_path):
    path = write_bag(tmp_path / "silent", [("/clock", T0, clock(0))],
                     topics={"/clock": (CLOCK, "reliable"), "/diagnostics":
                             ("diagnostic_msgs/msg/DiagnosticArray", "reliable")})
    with RosbagsReader(path) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {"/clock": 1,
                                                                     "/diagnostics": 0}
    assert bag_io.bag_info(path)["topics"]["/diagnostics"]["count"] == 0
    assert list(bag_io.read_raw(path, ["/diagnostics"])) == []


def test_writer_passes_custom_data_and_dict_qos(tmp_path):
    path = tmp_path / "custom"
    with bag_io.BagWriter(path, custom_data={"controller": "afoftsmc"}) as writer:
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
    writer = bag_io.BagWriter(tmp_path / "once")
    writer.add_topic("/clock", CLOCK)
    writer.write("/clock", T0, clock(0))
    writer.close()
    first = mcap_file(tmp_path / "once").read_bytes()
    writer.close()
    assert mcap_file(tmp_path / "once").read_bytes() == first
    with pytest.raises(BagError, match="closed"):
        writer.write("/clock", T0, clock(1))


# --------------------------------------------------------------------------- crash recovery

def chunk_ends_and_counts(mcap_path: Path) -> list[tuple[int, int]]:
    """(end offset, message count) of every chunk, from the mcap library's stream reader."""
    out = []
    with open(mcap_path, "rb") as handle:
        for chunk_index in make_reader(handle).get_summary().chunk_indexes:
            handle.seek(chunk_index.chunk_start_offset)
            record = next(StreamReader(handle, skip_magic=True, emit_chunks=True).records)
            count = sum(isinstance(r, McapMessage) for r in breakup_chunk(record))
            out.append((chunk_index.chunk_start_offset + chunk_index.chunk_length, count))
    return out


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
    assert [(m.topic, m.t_ns, m.data) for m in bag_io.read_raw(crashed)] == expected
    assert bag_io.bag_info(crashed)["complete"] is False

    report = bag_io.repair_bag(crashed)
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
    assert bag_io.bag_info(crashed)["complete"] is True


def test_repair_of_complete_bag_changes_nothing(bag):
    path, _ = bag
    before = mcap_file(path).read_bytes()
    report = bag_io.repair_bag(path)
    assert report["was_complete"] and report["damaged_copy"] is None
    assert mcap_file(path).read_bytes() == before


def test_repair_of_complete_bag_without_metadata_writes_it(bag, stream):
    path, _ = bag
    (path / "metadata.yaml").unlink()
    bag_io.repair_bag(path)
    with RosbagsReader(path) as reader:
        assert reader.message_count == len(stream)


KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    from exo_afoftsmc.bags import bag_io
    sys.path.insert(0, sys.argv[2])
    from test_bag_io import joint_state
    writer = bag_io.BagWriter(sys.argv[1], chunk_size=4096)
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
    recovered = [m.data for m in bag_io.read_raw(path)]
    # at most the chunk in progress is lost: every finished chunk reached the OS
    smallest = 9 + 22 + min(len(joint_state(i)) for i in range(2000))
    assert 2000 - 4096 // smallest - 1 <= len(recovered) < 2000
    assert recovered == [joint_state(i) for i in range(len(recovered))]
    bag_io.repair_bag(path)
    with RosbagsReader(path) as reader:
        assert [bytes(d) for _, _, d in reader.messages()] == recovered


# --------------------------------------------------------------------------- errors

def test_missing_bag_is_a_bag_error_naming_the_path(tmp_path):
    missing = tmp_path / "nope"
    for call in (bag_io.read_raw, bag_io.bag_info, bag_io.repair_bag, bag_io.read_messages):
        with pytest.raises(BagError, match="nope"):
            call(missing)
    assert issubclass(BagError, ExoError)


def test_directory_without_bag_files_is_not_a_rosbag2_directory(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(BagError, match="not a rosbag2 directory") as err:
        bag_io.read_raw(tmp_path / "empty")
    assert str(tmp_path / "empty") in str(err.value)


def test_file_that_is_not_mcap_is_rejected(tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "bad_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="not an MCAP file"):
        bag_io.read_raw(bad)


def test_unknown_topic_is_a_bag_error_naming_it(bag):
    with pytest.raises(BagError, match="/no_such_topic"):
        bag_io.read_raw(bag[0], ["/joint_states", "/no_such_topic"])
    with pytest.raises(BagError, match="/no_such_topic"):
        bag_io.read_messages(bag[0], ["/no_such_topic"])


def test_existing_bag_is_not_overwritten(bag):
    path, _ = bag
    before = mcap_file(path).read_bytes()
    with pytest.raises(BagError, match="refusing to overwrite"):
        bag_io.BagWriter(path)
    assert mcap_file(path).read_bytes() == before


def test_unknown_message_type_is_refused_when_adding_a_topic(tmp_path):
    with bag_io.BagWriter(tmp_path / "types") as writer:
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
        bag_io.BagWriter(tmp_path / "c", compression="bz2")
    with pytest.raises(BagError, match="compression must be one of .'zstd', 'none'."):
        bag_io.BagWriter(tmp_path / "l", compression="lz4")
    with pytest.raises(BagError, match="chunk_size"):
        bag_io.BagWriter(tmp_path / "s", chunk_size=0)
    with pytest.raises(BagError, match="chunk_size .* 1 MiB"):
        bag_io.BagWriter(tmp_path / "b", chunk_size=(1 << 20) + 1)
    with pytest.raises(BagError, match="preset"):
        bag_io.qos_profile("fastest")
    with bag_io.BagWriter(tmp_path / "q") as writer:
        with pytest.raises(BagError, match="qos.durability"):
            writer.add_topic("/x", F64, {"durability": "forever"})
        assert writer.counts == {}
    assert not any((tmp_path / name).exists() for name in "clsb")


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
    assert [m.topic for m in bag_io.read_raw(path)] == ["/gait"]
    with pytest.raises(BagError, match="/gait") as err:
        bag_io.read_messages(path)
    assert "my_pkg/msg/Gait" in str(err.value)


def test_bag_cut_short_is_read_in_time_order_with_ties_in_write_order(tmp_path):
    times = [T0 + (i % 40) * STEP + (i // 400) * 40 * STEP for i in range(2400)]
    stream = [("/joint_states", t, joint_state(i)) for i, t in enumerate(times)]
    intact = write_bag(tmp_path / "intact", stream, chunk_size=2048,
                       topics={"/joint_states": (JS, "reliable")})
    data = mcap_file(intact).read_bytes()
    chunks = chunk_ends_and_counts(mcap_file(intact))
    cut = chunks[len(chunks) // 2][0] + 100
    kept = stream[:sum(n for end, n in chunks if end <= cut)]
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    mcap_file(crashed).write_bytes(data[:cut])
    got = [(m.t_ns, m.data) for m in bag_io.read_raw(crashed)]
    assert got == [(t, d) for _, t, d in sorted(kept, key=lambda m: m[1])]
    assert len({t for t, _ in got}) < len(got)


def test_lz4_bag_of_the_earlier_writer_reads_whole_cut_short_and_repaired(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    text, _ = bag_io.typestore().generate_msgdef(JS, ros_version=2)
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
    assert [m.data for m in bag_io.read_raw(old)] == [joint_state(i) for i in range(600)]
    assert bag_io.bag_info(old)["compression"] == "lz4"
    data = (old / "old_0.mcap").read_bytes()
    (old / "old_0.mcap").write_bytes(data[:len(data) // 2])
    kept = [m.data for m in bag_io.read_raw(old)]
    assert 0 < len(kept) < 600 and kept == [joint_state(i) for i in range(len(kept))]
    report = bag_io.repair_bag(old)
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
    assert len(list(bag_io.read_raw(path))) > 10
    with pytest.raises(BagError, match="cannot repair.*my_pkg/msg/Gait"):
        bag_io.repair_bag(path)
    assert sorted(p.name for p in path.iterdir()) == ["foreign_0.mcap"]
    assert (path / "foreign_0.mcap").read_bytes() == data
