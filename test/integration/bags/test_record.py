"""exo_record over real DDS: every message reaches the bag; SIGINT, SIGTERM, SIGKILL + repair.

Each test attempt has its own ROS_DOMAIN_ID (hash of the test id, attempt and process) and
localhost-only discovery; the recorder runs as a subprocess with a unique node name, the test
process publishes messages carrying a unique marker. Messages without the marker mean another
run shares the domain: the test then fails with :class:`Crosstalk` and is retried in another
domain. All waits are for conditions (subscription matched, messages acknowledged, recorder
counts), bounded by generous timeouts.
"""
from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader

from exo_afoftsmc.bags.reader import bag_info, read_raw
from helpers import (
    Crosstalk, call_service, domain_id_for, python_main, read_bag, read_log, ros_env, running,
    stop, test_node, unique_token, wait_for_line, wait_for_subscriber, wait_until,
)

# Plain imports: a broken ROS install must fail these tests, not skip them.
import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

pytestmark = pytest.mark.flaky(reruns=2, only_rerun=["Crosstalk"])

RECORDER = "exo_afoftsmc.bags.record"
MCAP_MAGIC = b"\x89MCAP0\r\n"
ACK_TIMEOUT_S = 120.0
RELIABLE_DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
DEFAULT_TOPIC_TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/exo_controller/effort_command": "sensor_msgs/msg/JointState",
    "/effort_controller/commands": "std_msgs/msg/Float64MultiArray",
    "/exo_reference/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "/exo_reference/joint_reference": "sensor_msgs/msg/JointState",
    "/exo_controller/internals": "sensor_msgs/msg/JointState",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/exo/estop": "std_msgs/msg/Bool",
    "/exo_reference/mode": "diagnostic_msgs/msg/DiagnosticArray",
}


class Run:
    """One test attempt: its domain, marker, recorder node name, paths."""

    def __init__(self, request: pytest.FixtureRequest, tmp_path: Path) -> None:
        attempt = getattr(request.node, "execution_count", 1)
        self.domain = domain_id_for(f"{request.node.nodeid}#{attempt}")
        self.token = unique_token()
        self.recorder = f"exo_record_{self.token}"
        self.env = ros_env(self.domain)
        self.dir = tmp_path / f"attempt{attempt}"
        self.log = self.dir / "recorder.log"

    def recorder_cmd(self, bag: Path, *args: str, ros_args: tuple[str, ...] = ()) -> list[str]:
        return python_main(RECORDER, "--output", str(bag), *args,
                           "--ros-args", "-r", f"__node:={self.recorder}", *ros_args)

    def joint_state(self, i: int) -> JointState:
        msg = JointState()
        msg.header.frame_id = self.token
        msg.name = ["hip", "knee"]
        msg.position = [float(i), -float(i)]
        msg.velocity = [0.5 * i, 0.0]
        return msg

    def publish_all(self, node, topic: str, count: int, make=None, msg_type=JointState) -> None:
        """Publishes ``count`` messages once the recorder matched; waits for every ack."""
        make = make or self.joint_state
        publisher = node.create_publisher(msg_type, topic, RELIABLE_DEEP)
        wait_for_subscriber(node, publisher, self.recorder)
        for i in range(count):
            publisher.publish(make(i))
            if i % 200 == 199:
                time.sleep(0.002)
        assert publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))

    def recorded(self, node) -> dict[str, int]:
        response = call_service(node, Trigger, f"/{self.recorder}/status")
        assert response.success
        return json.loads(response.message)["counts"]

    def wait_recorded(self, node, topic: str, count: int, proc) -> None:
        """Waits until the recorder says it wrote ``count`` messages of ``topic``."""
        wait_until(lambda: self.recorded(node).get(topic, 0) >= count, ACK_TIMEOUT_S,
                   f"the recorder to write {count} messages of {topic}", proc, poll_s=0.2)

    def ours(self, bag: Path, topic: str, is_ours) -> list:
        """The (BagMessage, msg) pairs of ``topic``; any foreign one raises Crosstalk."""
        pairs = read_bag(bag).get(topic, [])
        foreign = [msg for _, msg in pairs if not is_ours(msg)]
        if foreign:
            raise Crosstalk(f"Crosstalk: {len(foreign)} foreign messages on {topic} in "
                            f"ROS domain {self.domain}")
        return pairs

    def positions(self, bag: Path) -> list[float]:
        pairs = self.ours(bag, "/joint_states", lambda m: m.header.frame_id == self.token)
        return [msg.position[0] for _, msg in pairs]


@pytest.fixture
def run(request, tmp_path) -> Run:
    return Run(request, tmp_path)


def bag_metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_sigint_closes_a_complete_bag_with_every_message(run):
    bag = run.dir / "run_sigint"
    with running(run.recorder_cmd(bag), run.env, run.log) as proc:
        wait_for_line(proc, r"recording to .*run_sigint")
        with test_node("pub_sigint", run.domain) as node:
            run.publish_all(node, "/joint_states", 2000)
            run.wait_recorded(node, "/joint_states", 2000, proc)
            assert stop(proc, signal.SIGINT) == 0

    assert run.positions(bag) == [float(i) for i in range(2000)]
    meta = bag_metadata(bag)
    assert meta["version"] == 9 and meta["ros_distro"] == "rosbags"
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["run_sigint.mcap"]
    assert meta["compression_mode"] == "" and meta["compression_format"] == ""
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {name: t["topic_metadata"]["type"] for name, t in topics.items()} == \
        DEFAULT_TOPIC_TYPES
    assert topics["/joint_states"]["message_count"] == 2000
    with RosbagsReader(bag) as reader:
        in_bag = {c.topic: c.msgcount for c in reader.connections}
        assert reader.message_count == meta["message_count"] == sum(in_bag.values())
    assert {name: t["message_count"] for name, t in topics.items()} == in_bag
    offered = topics["/joint_states"]["topic_metadata"]["offered_qos_profiles"]
    assert [p["reliability"] for p in offered] == ["reliable"]
    assert topics["/joint_states"]["topic_metadata"]["type_description_hash"].startswith(
        "RIHS01_")
    assert "/joint_states: 2000" in read_log(run.log)
    # exo_record's default: zstd chunks inside a plain MCAP file, ros2msg schemas
    data = (bag / "run_sigint.mcap").read_bytes()
    assert data[:8] == data[-8:] == MCAP_MAGIC
    with open(bag / "run_sigint.mcap", "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}


def test_sigterm_closes_the_bag_cleanly(run):
    bag = run.dir / "run_sigterm"
    with running(run.recorder_cmd(bag, "--compression", "none"), run.env, run.log) as proc:
        wait_for_line(proc, r"recording to")
        with test_node("pub_sigterm", run.domain) as node:
            run.publish_all(node, "/joint_states", 500)
            run.wait_recorded(node, "/joint_states", 500, proc)
            assert stop(proc, signal.SIGTERM) == 0

    assert run.positions(bag) == [float(i) for i in range(500)]
    info = bag_info(bag)
    assert info["complete"] and info["has_metadata_yaml"]
    assert info["compression"] == ""
    assert info["topics"]["/joint_states"]["count"] == 500


def test_stop_service_closes_the_bag(run):
    bag = run.dir / "run_service"
    with running(run.recorder_cmd(bag, "--topics", "/joint_states"), run.env, run.log) as proc:
        wait_for_line(proc, r"recording to")
        with test_node("pub_service", run.domain) as node:
            run.publish_all(node, "/joint_states", 100)
            run.wait_recorded(node, "/joint_states", 100, proc)
            assert call_service(node, Trigger, f"/{run.recorder}/stop").success
            assert proc.wait(timeout=120) == 0
    assert run.positions(bag) == [float(i) for i in range(100)]
    assert bag_info(bag)["complete"]


def test_sigkill_then_repair_recovers_up_to_the_last_chunk(run):
    bag = run.dir / "run_kill"
    chunk = 16 * 1024
    with running(run.recorder_cmd(bag, "--chunk-size", str(chunk)), run.env, run.log) as proc:
        wait_for_line(proc, r"recording to")
        with test_node("pub_kill", run.domain) as node:
            run.publish_all(node, "/joint_states", 3000)
            run.wait_recorded(node, "/joint_states", 3000, proc)
            proc.kill()
            assert proc.wait(timeout=60) == -signal.SIGKILL

    assert not (bag / "metadata.yaml").exists()
    before = [m.data for m in read_raw(bag, ["/joint_states"])]
    smallest = 9 + 22 + min(len(serialize_message(run.joint_state(i))) for i in range(3000))
    repair = subprocess.run(python_main(RECORDER, "--repair", str(bag)), env=run.env,
                            capture_output=True, text=True, timeout=300)
    assert repair.returncode == 0, repair.stderr
    positions = run.positions(bag)
    assert 3000 - chunk // smallest - 1 <= len(positions) <= 3000
    assert positions == [float(i) for i in range(len(before))]
    with RosbagsReader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert [bytes(d) for c, _, d in reader.messages() if c.topic == "/joint_states"] == \
            before
    assert counts["/joint_states"] == len(before)
    assert (bag / "run_kill.mcap.damaged").exists()
    assert bag_metadata(bag)["message_count"] == sum(counts.values())
    info = bag_info(bag)
    assert info["complete"] and info["compression"] == "zstd"


def test_topic_outside_the_table_gets_its_type_from_the_graph(run):
    bag = run.dir / "run_graph"
    topic = f"/exo_test_{run.token}/notes"
    with running(run.recorder_cmd(bag, "--topics", topic, "/clock"), run.env,
                 run.log) as proc:
        wait_for_line(proc, r"recording to")
        with test_node("pub_graph", run.domain) as node:
            run.publish_all(node, topic, 50, make=lambda i: String(data=f"note {i}"),
                            msg_type=String)
            run.wait_recorded(node, topic, 50, proc)
            assert stop(proc, signal.SIGINT) == 0
    notes = run.ours(bag, topic, lambda msg: msg.data.startswith("note "))
    assert [msg.data for _, msg in notes] == [f"note {i}" for i in range(50)]
    assert {m.msgtype for m, _ in notes} == {"std_msgs/msg/String"}
    assert set(bag_info(bag)["topics"]) == {topic, "/clock"}


def test_sim_time_stamps_messages_with_the_clock(run):
    bag = run.dir / "run_sim"
    cmd = run.recorder_cmd(bag, "--topics", "/joint_states", "/clock",
                           ros_args=("-p", "use_sim_time:=true"))
    clock = Clock()
    clock.clock.sec = 1234
    with running(cmd, run.env, run.log) as proc:
        wait_for_line(proc, r"recording to")
        with test_node("pub_sim", run.domain) as node:
            run.publish_all(node, "/clock", 20, make=lambda i: clock, msg_type=Clock)
            run.wait_recorded(node, "/clock", 20, proc)
            run.publish_all(node, "/joint_states", 100)
            run.wait_recorded(node, "/joint_states", 100, proc)
            assert stop(proc, signal.SIGINT) == 0
    run.ours(bag, "/clock", lambda msg: msg.clock.sec == 1234 and msg.clock.nanosec == 0)
    assert run.positions(bag) == [float(i) for i in range(100)]
    stamps = {m.t_ns for m in read_raw(bag, ["/joint_states"])}
    assert stamps == {1234 * 10**9}


def test_existing_output_is_refused(run):
    bag = run.dir / "taken"
    bag.mkdir(parents=True)
    (bag / "metadata.yaml").write_text("keep me")
    result = subprocess.run(run.recorder_cmd(bag), env=run.env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode != 0
    assert "refusing to overwrite" in result.stderr and str(bag) in result.stderr
    assert (bag / "metadata.yaml").read_text() == "keep me"


def test_lz4_and_oversized_chunks_are_refused_before_recording(run, capsys):
    from exo_afoftsmc.bags import record
    with pytest.raises(SystemExit) as err:
        record.parse_args(["--compression", "lz4"])
    assert err.value.code == 2
    assert "invalid choice: 'lz4'" in capsys.readouterr().err
    bag = run.dir / "too_big"
    result = subprocess.run(run.recorder_cmd(bag, "--chunk-size", str(4 << 20)), env=run.env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1 and "chunk_size" in result.stderr
    assert not bag.exists()
