"""Recorder and analyzer throughput, each against a raw baseline on the same data.

Recorder: ``exo_record`` (a real process) records a publisher process that sends the
controller's internals message (a 22-entry JointState, the largest per-step message) at a
paced rate; lost = sent − in the bag. Baseline: the same serialized messages written straight
to an MCAP bag by rosbags' ``Writer`` (no middleware), and by our ``BagWriter`` alone, both with
the same chunk compression (zstd, and none).

Analyzer: ``analysis.run.load_run`` on a recorded run bag (every topic decoded, aligned per step),
against a raw read of the same bag (every message's bytes, no decoding) with our reader and
with rosbags' ``Reader``.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

from common import BENCH, PYTHON, run_json, start
from rosloop import _wait_for, recorded_counts

TOPIC = "/bench/recorder/internals"
MSGTYPE = "sensor_msgs/msg/JointState"


def recorder_at(rate: float, count: int, domain: int, env_for, out: Path,
                publishers: int = 1) -> dict:
    """Record ``count`` internals messages from each of ``publishers`` processes, each
    publishing at ``rate`` Hz (0 = unpaced)."""
    env = env_for(domain)
    bag = out / f"rec_{int(rate)}_{publishers}"
    log = out / f"recorder_{int(rate)}_{publishers}.log"
    rec = start([PYTHON, "-m", "exo_afoftsmc.bags.record", "--output", str(bag),
                 "--topics", f"{TOPIC}:{MSGTYPE}"], env, log=log)
    try:
        _wait_for(log, "recording to", rec, 60.0)
        args = [PYTHON, str(BENCH / "publisher.py"), "--rate", str(rate), "--count", str(count),
                "--topic", TOPIC]
        others = [start(args, env, capture=True) for _ in range(publishers - 1)]
        pub = run_json(args, env, timeout=120 + count / 500)
        for other in others:
            text, _ = other.popen.communicate(timeout=120 + count / 500)
            res = json.loads([ln for ln in text.splitlines() if ln.startswith("{")][-1])
            pub["sent"] += res["sent"]
            pub["rate"] += res["rate"]
        t0 = time.perf_counter()
        rec.stop(timeout=30.0)
        pub["stop_s"] = time.perf_counter() - t0
    finally:
        rec.stop()
    got = recorded_counts(log).get(TOPIC, 0)
    pub.update(recorded=got, lost=pub["sent"] - got)
    shutil.rmtree(bag, ignore_errors=True)
    return pub


def _payloads(count: int) -> list[bytes]:
    import sys
    sys.path.insert(0, str(BENCH))
    from publisher import internals_message
    from rclpy.serialization import serialize_message
    base = [serialize_message(internals_message(k)) for k in range(1000)]
    return [base[k % len(base)] for k in range(count)]


#: The writers raw_writes times, each with the chunk compression of its name.
WRITERS = ("rosbags Writer (zstd)", "BagWriter (zstd, as exo_record)",
           "rosbags Writer (none)", "BagWriter (none)")


def _rosbags_write(path: Path, data: list[bytes], compression: str) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    from exo_afoftsmc.bags.message_types import typestore
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection(TOPIC, MSGTYPE, typestore=typestore())
        write = writer.write
        for k, d in enumerate(data):
            write(conn, k * 1_000_000, d)


def _bagwriter_write(path: Path, data: list[bytes], compression: str) -> None:
    from exo_afoftsmc.bags.writer import BagWriter
    with BagWriter(path, compression=compression) as bw:
        bw.add_topic(TOPIC, MSGTYPE)
        write = bw.write
        for k, d in enumerate(data):
            write(TOPIC, k * 1_000_000, d)


def raw_writes(count: int, repeats: int = 3) -> dict:
    """msgs/s writing ``count`` serialized internals messages, no middleware: rosbags' plain
    Writer and our BagWriter (on it: flush per chunk, lock, checks), each with zstd chunks and
    with none. Best of ``repeats``; the writers alternate within each repeat."""
    from exo_afoftsmc.bags.message_types import typestore
    typestore()
    data = _payloads(count)
    fns = (_rosbags_write, _bagwriter_write) * 2
    comps = ("zstd", "zstd", "none", "none")
    best = dict.fromkeys(WRITERS, 0.0)
    for _ in range(repeats):
        for name, fn, comp in zip(WRITERS, fns, comps):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                fn(Path(tmp) / "bag", data, comp)
                best[name] = max(best[name], count / (time.perf_counter() - t0))
    return best


def raw_reads(count: int, repeats: int = 3) -> dict:
    """Seconds reading back a zstd bag of ``count`` internals messages (written by BagWriter):
    reader.read_raw, rosbags' Reader, and reader.read_raw on the same file cut short by one
    byte (mcap's stream reader). Best of ``repeats``."""
    from rosbags.rosbag2 import Reader

    from exo_afoftsmc.bags.reader import read_raw
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        _bagwriter_write(bag, _payloads(count), "zstd")
        cut = Path(tmp) / "cut"
        cut.mkdir()
        data = (bag / "bag.mcap").read_bytes()
        (cut / "cut.mcap").write_bytes(data[:-1])

        def rosbags_raw() -> int:
            with Reader(bag) as reader:
                return sum(1 for _ in reader.messages())

        for name, fn in (("reader.read_raw (complete: rosbags Reader)",
                          lambda: sum(1 for _ in read_raw(bag))),
                         ("rosbags Reader", rosbags_raw),
                         ("reader.read_raw (cut short: mcap StreamReader)",
                          lambda: sum(1 for _ in read_raw(cut)))):
            best, n = float("inf"), 0
            for _ in range(repeats):
                t0 = time.perf_counter()
                n = fn()
                best = min(best, time.perf_counter() - t0)
            out[name] = {"s": best, "messages": n, "msgs_per_s": n / best}
    return out


def analyzer(bag: Path, repeats: int = 3) -> dict:
    """Seconds and msgs/s: load_run vs raw reads of the same bag (best of ``repeats``)."""
    from rosbags.rosbag2 import Reader

    from exo_afoftsmc.bags.reader import bag_info, read_raw
    info = bag_info(bag)
    total = int(info.get("message_count")
                or sum(t.get("count", 0) for t in dict(info.get("topics") or {}).values()))
    out: dict = {"messages": total}
    timings = {}

    def ours_raw():
        n = 0
        for _ in read_raw(bag):
            n += 1
        return n

    def rosbags_raw():
        n = 0
        with Reader(bag) as reader:
            for _ in reader.messages():
                n += 1
        return n

    def load():
        from exo_afoftsmc.analysis.run import load_run
        return load_run(bag)

    for name, fn in (("raw read, reader.read_raw", ours_raw),
                     ("raw read, rosbags Reader", rosbags_raw),
                     ("analysis.run.load_run (decode + align per step)", load)):
        best = float("inf")
        try:
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
        except Exception as exc:  # noqa: BLE001 - the analyzer may be mid-change
            timings[name] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        timings[name] = {"s": best, "msgs_per_s": total / best}
    out["timings"] = timings
    out["decoder"] = decoder(bag, repeats)
    return out


def decoder(bag: Path, repeats: int = 3) -> dict:
    """The batched JointState decoder against per-message decoding, on the bag's two
    JointState topics: seconds (best of ``repeats``) to turn every payload into arrays."""
    import numpy as np
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from exo_afoftsmc.bags.joint_states import decode_joint_states
    from exo_afoftsmc.bags.message_types import typestore
    from exo_afoftsmc.bags.reader import read_raw

    store = typestore()
    out = {}
    for topic in ("/joint_states", "/exo_controller/internals"):
        payloads = [m.data for m in read_raw(bag, [topic])]

        def batched():
            return decode_joint_states(payloads)

        def rosbags_each():
            return [np.asarray(store.deserialize_cdr(d, "sensor_msgs/msg/JointState").position)
                    for d in payloads]

        def rclpy_each():
            return [np.asarray(deserialize_message(d, JointState).position) for d in payloads]

        times = {}
        for name, fn in (("batched decode_joint_states", batched),
                         ("rosbags deserialize_cdr per message", rosbags_each),
                         ("rclpy deserialize_message per message", rclpy_each)):
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
            times[name] = best
        out[topic] = {"messages": len(payloads), "s": times}
    return out
