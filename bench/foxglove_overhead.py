"""What the live view costs the loop: lockstep runs with and without ``exo_foxglove``
(``exo_experiment --foxglove``), back to back, alternating, each with the recorder; with the
bridge, a WebSocket client subscribed to every channel drains the frames, as the Foxglove app
would. Reported as the median per-step wall time of each and their ratio.

    python bench/foxglove_overhead.py [--quick] [--pairs N] [--duration S] [--domain-id N]

Also a section of bench/run.py (``--only foxglove``). Nothing here asserts on timing.
"""
from __future__ import annotations

import argparse
import json
import re
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import rosloop
from common import bench_domain, fmt, ratio, ros_env

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
PORT_LINE = re.compile(r"serving Foxglove WebSocket on ws://([\d.]+):(\d+)")


class Client(threading.Thread):
    """Waits for the bridge's port in its log, subscribes to every channel, counts frames."""

    def __init__(self, log: Path, timeout: float) -> None:
        super().__init__(daemon=True)
        self.log, self.deadline, self.frames, self.done = log, time.monotonic() + timeout, 0, False

    def run(self) -> None:
        from websockets.sync.client import connect
        while not self.done and time.monotonic() < self.deadline:
            match = PORT_LINE.search(self.log.read_text()) if self.log.exists() else None
            if match:
                break
            time.sleep(0.05)
        else:
            return
        with connect(f"ws://{match.group(1)}:{match.group(2)}", subprotocols=SUBPROTOCOLS,
                     max_size=None, proxy=None) as ws:
            channels = []
            while not channels:
                msg = json.loads(ws.recv(timeout=10))
                channels = msg.get("channels", []) if msg.get("op") == "advertise" else []
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i + 1, "channelId": c["id"]} for i, c in enumerate(channels)]}))
            while not self.done:
                try:
                    if isinstance(ws.recv(timeout=0.5), bytes):
                        self.frames += 1
                except TimeoutError:
                    continue
                except Exception:  # noqa: BLE001 - the bridge stopped with the run
                    return


def _alternating(controller: str, time_mode: str, domain: int, env_for, work: Path,
                 duration: float, pairs: int) -> list[tuple[bool, dict, int | None]]:
    """``pairs`` × (a run without the bridge, one with it and a subscribed client):
    (bridge?, the run's figures, frames the client received) each, in the order run."""
    runs = []
    for i in range(pairs):
        for bridge in (False, True):
            out = work / f"foxglove_{time_mode}_{'with' if bridge else 'without'}_{i}"
            extra = ("--foxglove", "0") if bridge else ()
            client = Client(out / "logs" / f"{controller}_nominal" / "foxglove.log",
                            120 + 30 * duration)
            if bridge:
                client.start()
            try:
                res = rosloop.experiment(controller, "nominal", duration, domain, env_for, out,
                                         time_mode=time_mode, extra=extra)
            finally:
                client.done = True
            if bridge:
                client.join(timeout=10)
            runs.append((bridge, res, client.frames if bridge else None))
    return runs


def measure(domain: int, env_for, work: Path, duration: float, pairs: int) -> dict:
    """Lockstep AFOFTSMC runs without and with the bridge, alternating: per-step wall times
    [µs]; and :func:`realtime`."""
    lockstep = _alternating("afoftsmc", "lockstep", domain, env_for, work, duration, pairs)
    runs = {tag: [res["per_step_us"] for bridge, res, _ in lockstep if bridge == (tag == "with")]
            for tag in ("without", "with")}
    without, with_ = float(np.median(runs["without"])), float(np.median(runs["with"]))
    return {"per_step_us": runs, "median_without_us": without, "median_with_us": with_,
            "ratio": ratio(with_, without),
            "frames_received": [frames for bridge, _, frames in lockstep if bridge],
            "duration_s": duration, "pairs": pairs,
            "realtime": realtime(domain, env_for, work, duration, pairs)}


def realtime(domain: int, env_for, work: Path, duration: float, pairs: int) -> list[dict]:
    """Real-time runs (1 kHz wall clock, CSMC) without and with the bridge and a subscribed
    client, alternating: the plant's missed periods and state→command latency of each."""
    rows = []
    for bridge, res, frames in _alternating("csmc", "realtime", domain, env_for, work,
                                            duration, pairs):
        st = res.get("plant_stats", {})
        rows.append({"bridge": bridge, "ran": max(1, int(st.get("step", res.get("steps", 1)))),
                     "missed": int(st.get("missed_periods", 0)),
                     "latency_us_p50": st.get("latency_us_p50"),
                     "latency_us_p99": st.get("latency_us_p99"), "frames": frames})
    return rows


def report(res: dict) -> str:
    return (f"lockstep AFOFTSMC, {res['duration_s']} s simulated, {res['pairs']} pairs: "
            f"{fmt(res['median_without_us'])} µs/step without the bridge, "
            f"{fmt(res['median_with_us'])} µs/step with it and a subscribed client "
            f"(frames received per run: {res['frames_received']}): ratio {fmt(res['ratio'], 3)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/foxglove_overhead.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 pair of 2 s runs")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--domain-id", type=int)
    args = ap.parse_args(argv)
    domain = args.domain_id if args.domain_id is not None else bench_domain(7)
    pairs, duration = (1, 2.0) if args.quick else (args.pairs, args.duration)
    with tempfile.TemporaryDirectory(prefix="exo_bench_foxglove_") as work:
        res = measure(domain, ros_env, Path(work), duration, pairs)
    print(report(res))
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
