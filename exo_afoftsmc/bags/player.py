"""Playback of a bag (``exo_replay`` without ``--check-controller``): a window of it, paced.

Each recorded message is published as its raw CDR bytes, in log-time order, paced on the wall
clock (``time.monotonic``) at bag time / rate (``--fast``: no pacing), once, N times or until
interrupted. Latched topics (the reference trajectory, anything recorded transient-local) are
re-published latched, everything else reliable and keep-all. ``--clock`` publishes a fresh
``/clock`` from the bag times.
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from exo_afoftsmc.bags.reader import BagMessage, bag_info, read_raw
from exo_afoftsmc.bags.record import LATCHED_TOPICS, message_class
from exo_afoftsmc.bags.replay_process import (
    EXIT_PASS, NODE_NAME, POLL_S, PROG, Interrupted, ReplayError, check_interrupted,
    ignore_signals,
)
from exo_afoftsmc.base.errors import InputError
from exo_afoftsmc.ros import ros_io

__all__ = ["DEFAULT_ACK_TIMEOUT_S", "DEFAULT_WAIT_TIMEOUT_S", "PlayPlan", "PlayReport", "Player",
           "make_plan", "print_play_report", "run_playback"]

DEFAULT_WAIT_TIMEOUT_S = 60.0
DEFAULT_ACK_TIMEOUT_S = 30.0
#: Reliable and keep-all (``/clock`` too), so that ``--fast`` loses nothing to a slow reader.
PLAYBACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)


@dataclass
class PlayPlan:
    """What to play and how, resolved against the bag."""

    bag: Path
    types: dict[str, str]
    targets: dict[str, str]
    latched: frozenset[str]
    window_ns: tuple[int, int | None]
    rate: float | None
    loops: int
    clock: bool
    wait_subscribers: int
    wait_timeout: float
    ack_timeout: float

    @property
    def fast(self) -> bool:
        return self.rate is None


@dataclass
class PlayReport:
    """What a playback did."""

    counts: dict[str, int] = field(default_factory=dict)
    clock_count: int = 0
    loops_done: int = 0
    max_lag_s: float = 0.0
    wall_s: float = 0.0
    bag_span_ns: int = 0
    unacked: list[str] = field(default_factory=list)
    interrupted: bool = False


def _is_latched(topic: str, info: dict[str, Any]) -> bool:
    profiles = info.get("offered_qos_profiles") or []
    return topic in LATCHED_TOPICS or any(
        p.get("durability") == "transient_local" for p in profiles if isinstance(p, dict))


def make_plan(args: argparse.Namespace) -> PlayPlan:
    """The playback plan; InputError or BagError for anything the bag cannot satisfy."""
    info = bag_info(args.bag)
    topics: dict[str, dict[str, Any]] = info["topics"]
    clock = bool(args.clock)
    if args.topics is not None:
        for topic in args.topics:
            if topic not in topics:
                raise InputError(topic, f"topic not in bag {info['path']} "
                                        f"(topics: {', '.join(sorted(topics))})")
        selected = list(dict.fromkeys(args.topics))
        if clock and ros_io.CLOCK_TOPIC in selected:
            raise InputError("--clock", f"conflicts with playing the recorded "
                                        f"{ros_io.CLOCK_TOPIC}; choose one")
    else:
        selected = [t for t in topics if t != ros_io.CLOCK_TOPIC]
    for source in args.remaps:
        if source not in selected:
            where = "not among the topics played" if source in topics else "not in bag"
            raise InputError(f"--remap {source}", where)
    targets = {t: args.remaps.get(t, t) for t in selected}
    taken = list(targets.values()) + ([ros_io.CLOCK_TOPIC] if clock else [])
    doubled = sorted({t for t in taken if taken.count(t) > 1})
    if doubled:
        raise InputError("--remap", f"two topics would be published on {doubled[0]}")
    start_ns = info["start_ns"] + round((args.start or 0.0) * 1e9)
    if info["message_count"] and start_ns > info["end_ns"]:
        raise InputError("--start", f"{args.start} s is past the end of the bag "
                                    f"({info['duration_ns'] * 1e-9:.3f} s long)")
    end_ns = None if args.duration is None else start_ns + round(args.duration * 1e9)
    rate = None if args.fast else (args.rate if args.rate is not None else 1.0)
    return PlayPlan(
        bag=Path(info["path"]), types={t: topics[t]["type"] for t in selected}, targets=targets,
        latched=frozenset(t for t in selected if _is_latched(t, topics[t])),
        window_ns=(start_ns, end_ns), rate=rate, loops=1 if args.loop is None else args.loop,
        clock=clock, wait_subscribers=args.wait_subscribers or 0,
        wait_timeout=args.wait_timeout or DEFAULT_WAIT_TIMEOUT_S,
        ack_timeout=DEFAULT_ACK_TIMEOUT_S if args.ack_timeout is None else args.ack_timeout)


def _window(plan: PlayPlan) -> Iterator[BagMessage]:
    start_ns, end_ns = plan.window_ns
    for message in read_raw(plan.bag, list(plan.types)):
        if message.t_ns < start_ns:
            continue
        if end_ns is not None and message.t_ns >= end_ns:
            return
        yield message


class Player:
    """One publisher per played topic on a plain node; publishing needs no spinning."""

    def __init__(self, node: Node, plan: PlayPlan) -> None:
        self.node = node
        self.plan = plan
        self.publishers: dict[str, Publisher] = {}
        for topic, msgtype in plan.types.items():
            qos = ros_io.LATCHED_QOS if topic in plan.latched else PLAYBACK_QOS
            self.publishers[topic] = node.create_publisher(message_class(msgtype),
                                                           plan.targets[topic], qos)
        self.clock_pub = (node.create_publisher(Clock, ros_io.CLOCK_TOPIC, PLAYBACK_QOS)
                          if plan.clock else None)

    def _all_publishers(self) -> list[Publisher]:
        return list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else [])

    def wait_for_subscribers(self) -> None:
        need = self.plan.wait_subscribers
        if need <= 0:
            return
        deadline = time.monotonic() + self.plan.wait_timeout
        while True:
            short = [p.topic_name for p in self._all_publishers()
                     if p.get_subscription_count() < need]
            if not short:
                return
            if time.monotonic() > deadline:
                raise ReplayError(f"waited {self.plan.wait_timeout:g} s for {need} subscriber(s) "
                                  f"on {', '.join(short)}")
            time.sleep(POLL_S)

    def play(self, report: PlayReport) -> None:
        """Plays the window ``plan.loops`` times (0: until interrupted), filling ``report``."""
        plan = self.plan
        report.counts = {t: 0 for t in plan.types}
        t_wall0 = time.monotonic()
        try:
            while plan.loops == 0 or report.loops_done < plan.loops:
                check_interrupted()
                last = plan.loops != 0 and report.loops_done + 1 >= plan.loops
                played = self._play_once(report, hold_to_end=not last)
                if played == 0:
                    raise InputError(str(plan.bag), "no message of the selected topics in the "
                                                    "selected time window")
                report.loops_done += 1
        finally:
            report.wall_s = time.monotonic() - t_wall0

    def _play_once(self, report: PlayReport, hold_to_end: bool = False) -> int:
        """Plays the window once; with ``hold_to_end`` a paced play lasts until the window's
        end (``--duration``), not just until its last message, so loops keep the period."""
        plan = self.plan
        messages = _window(plan)
        first = next(messages, None)
        if first is None:
            return 0
        bag_t0 = plan.window_ns[0]
        wall_t0 = time.monotonic()
        inv_rate = None if plan.rate is None else 1.0 / plan.rate
        last_clock = None
        played = 0
        for message in itertools.chain((first,), messages):
            check_interrupted()
            if inv_rate is not None:
                due = wall_t0 + (message.t_ns - bag_t0) * 1e-9 * inv_rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    report.max_lag_s = max(report.max_lag_s, -delay)
            if self.clock_pub is not None and message.t_ns != last_clock:
                self.clock_pub.publish(Clock(clock=ros_io.ns_to_stamp(message.t_ns)))
                last_clock = message.t_ns
                report.clock_count += 1
            self.publishers[message.topic].publish(message.data)
            report.counts[message.topic] += 1
            report.bag_span_ns = max(report.bag_span_ns, message.t_ns - bag_t0)
            played += 1
        end_ns = plan.window_ns[1]
        if hold_to_end and inv_rate is not None and end_ns is not None:
            delay = wall_t0 + (end_ns - bag_t0) * 1e-9 * inv_rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        return played

    def wait_acked(self, report: PlayReport) -> None:
        """Keeps the publishers until every reliable reader acknowledged every message (a
        lost sample is only repaired after the writer's next heartbeat, some seconds later),
        or ``plan.ack_timeout`` passed, or the user interrupts."""
        pending = self._all_publishers()
        deadline = time.monotonic() + self.plan.ack_timeout
        now = Duration(seconds=0)
        try:
            while pending:
                pending = [p for p in pending if not p.wait_for_all_acked(now)]
                if not pending or time.monotonic() > deadline:
                    break
                time.sleep(POLL_S)
        except Interrupted:
            pass
        report.unacked = [p.topic_name for p in pending]


def print_play_report(plan: PlayPlan, report: PlayReport) -> None:
    """What was played (counts per topic, max lag), on stdout; warnings on stderr."""
    total = sum(report.counts.values())
    pace = "as fast as possible" if plan.fast else f"at rate {plan.rate:g}"
    loops = f", {report.loops_done} loop(s)" if plan.loops != 1 else ""
    state = "interrupted after" if report.interrupted else "played"
    print(f"{PROG}: {state} {total} messages from {plan.bag} {pace}{loops}: "
          f"{report.bag_span_ns * 1e-9:.3f} s of bag time in {report.wall_s:.3f} s wall")
    lag = "n/a (--fast)" if plan.fast else f"{report.max_lag_s * 1e3:.3f} ms"
    print(f"  max lag: {lag}")
    for topic, count in report.counts.items():
        target = plan.targets[topic]
        name = topic if target == topic else f"{topic} -> {target}"
        print(f"  {name}: {count}")
    if plan.clock:
        print(f"  {ros_io.CLOCK_TOPIC} (from bag times): {report.clock_count}")
    for topic in report.unacked:
        print(f"  warning: not every reader acknowledged all of {topic}", file=sys.stderr)
    sys.stdout.flush()


def run_playback(args: argparse.Namespace, ros_argv: list[str]) -> int:
    """Plays the bag as ``args`` say on a node made from ``ros_argv``; prints what it did."""
    plan = make_plan(args)
    report = PlayReport()
    rclpy.init(args=ros_argv, domain_id=args.domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = rclpy.create_node(NODE_NAME)
        player = Player(node, plan)
        player.wait_for_subscribers()
        try:
            player.play(report)
        except Interrupted:
            report.interrupted = True
        player.wait_acked(report)
    finally:
        ignore_signals()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if report.counts:
        print_play_report(plan, report)
    return EXIT_PASS
