"""``exo_replay``: plays a bag back onto its topics, or re-runs a recorded controller on it.

Usage::

    exo_replay BAG [--rate R | --fast] [--topics T ...] [--remap FROM:=TO ...] [--clock]
                   [--loop [N]] [--start S] [--duration S] [--wait-subscribers N]
                   [--wait-timeout S] [--ack-timeout S] [--domain-id N] [--ros-args ...]
    exo_replay BAG --check-controller [--controller NAME] [--params-file FILE]
                   [--controller-param NAME:=VALUE ...] [--tolerance U] [--domain-id N]

**Playback** publishes each recorded message as its raw CDR bytes, in log-time order, paced
on the wall clock (``time.monotonic``) at bag time / rate; ``--fast`` drops the pacing. The
reference trajectory (and any topic recorded as transient-local) is re-published latched,
everything else reliable. The recorded ``/clock`` is left out unless selected with
``--topics``; ``--clock`` instead publishes a fresh ``/clock`` from the bag times. At the end
it prints how late the playback ran (max lag) and the count per topic.

**Controller check** (``--check-controller``) is a regression test of the control law: it
starts an ``exo_controller`` process as the bag's ``run.yaml`` describes it (in a private ROS
domain), publishes the recorded reference, then feeds it every recorded state in lockstep
(one state, wait for the command with that stamp) and compares the commands with the
recorded ``/exo_controller/effort_command`` by stamp and joint name. Exit 0 when every
|Δu| ≤ ``--tolerance``, 1 otherwise; 2 on bad input (as in playback).

The check is self-contained: its controller and its own node run in a private ROS domain
(``--domain-id`` or one from the process id) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
whatever the environment says, so it neither reaches nor hears nodes on other hosts that
happen to use the same domain. Playback, in contrast, keeps the environment's ROS discovery
settings (it may feed nodes on another host).
"""
from __future__ import annotations

import argparse
import itertools
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Iterator, NoReturn, Sequence

import numpy as np
import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_full_topic_name import validate_full_topic_name
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.bags.bag_io import BagMessage, bag_info, deserialize, read_raw
from exo_afoftsmc.base.config_files import config_dir, node_parameters
from exo_afoftsmc.base.errors import BagError, ExoError, InputError
from exo_afoftsmc.bags.record import LATCHED_TOPICS, message_class
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES

PROG = "exo_replay"
ROS_ARGS = "--ros-args"
NODE_NAME = "exo_replay"
RUN_INFO_FILE = "run.yaml"
CONTROLLER_NODE = "exo_controller"
CONTROLLER_MODULE = "exo_afoftsmc.controller.node"
EXIT_PASS, EXIT_FAIL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
DEFAULT_TOLERANCE = 1e-6
DEFAULT_STEP_TIMEOUT_S = 10.0
DEFAULT_START_TIMEOUT_S = 60.0
DEFAULT_WAIT_TIMEOUT_S = 60.0
DEFAULT_ACK_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
POLL_S = 0.02
EVENT_SETTLE_S = 0.05
#: The controller's largest ``state_timeout``: lockstep pauses never trip its real-time watchdog.
WATCHDOG_OFF_S = 60.0

#: Reliable and keep-all (``/clock`` too), so that ``--fast`` loses nothing to a slow reader.
PLAYBACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)


class ReplayError(ExoError):
    """Playback or the controller check could not complete (not the user's input)."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived: stop, clean up, report what was done."""


# ----------------------------------------------------------------------------- arguments

class _Parser(argparse.ArgumentParser):
    """Reports a usage error on one line and exits 2."""

    def error(self, message: str) -> NoReturn:
        print(f"{PROG}: {message} (see {PROG} --help)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _positive(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _non_negative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _loops(text: str) -> int:
    value = _count(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1 (no N: until interrupted), got {text}")
    return value


def _build_parser() -> _Parser:
    summary = __doc__.split("\n\n")[0].split(": ", 1)[1]
    ap = _Parser(prog=PROG, description=summary[0].upper() + summary[1:],
                 epilog=f"ROS arguments go after {ROS_ARGS} (e.g. {ROS_ARGS} -r __node:=player). "
                        "Exit codes: 0 played (also when interrupted while playing) or check "
                        f"passed, 1 failed, 2 bad input, {EXIT_INTERRUPTED} interrupted before "
                        "playing or during a check.")
    ap.add_argument("bag", type=Path, metavar="BAG", help="bag directory (or its .mcap file)")
    play = ap.add_argument_group("playback")
    pace = play.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=_positive, default=None, metavar="R",
                      help="speed factor against the bag's log times (default 1.0)")
    pace.add_argument("--fast", action="store_true", default=None,
                      help="publish as fast as possible, no pacing")
    play.add_argument("--topics", nargs="+", default=None, metavar="T",
                      help="topics to play (default: all but /clock)")
    play.add_argument("--remap", nargs="+", default=None, metavar="FROM:=TO",
                      help="publish topic FROM under the name TO")
    play.add_argument("--clock", action="store_true", default=None,
                      help="publish /clock from the bag times (instead of any recorded /clock)")
    play.add_argument("--loop", nargs="?", type=_loops, const=0, default=None, metavar="N",
                      help="play the bag N times (no N: until interrupted)")
    play.add_argument("--start", type=_non_negative, default=None, metavar="S",
                      help="skip the first S seconds of the bag")
    play.add_argument("--duration", type=_positive, default=None, metavar="S",
                      help="play S seconds of bag time (messages with start <= t < start + S)")
    play.add_argument("--wait-subscribers", type=_count, default=None, metavar="N",
                      help="before starting, wait until every played topic has N subscribers")
    play.add_argument("--wait-timeout", type=_positive, default=None, metavar="S",
                      help=f"give up waiting for subscribers after S s "
                           f"(default {DEFAULT_WAIT_TIMEOUT_S:.0f})")
    play.add_argument("--ack-timeout", type=_non_negative, default=None, metavar="S",
                      help="at the end, wait at most S s until reliable readers acknowledged "
                           f"everything (default {DEFAULT_ACK_TIMEOUT_S:g}; 0: do not wait)")
    check = ap.add_argument_group("controller check")
    check.add_argument("--check-controller", action="store_true",
                       help="re-run the recorded controller on the recorded states and compare")
    check.add_argument("--controller", choices=CONTROLLER_TYPES, default=None,
                       help="controller to run (default: from the bag's run.yaml)")
    check.add_argument("--params-file", type=Path, default=None, metavar="FILE",
                       help="controller parameter file (default <config>/<controller>.yaml)")
    check.add_argument("--controller-param", action="append", default=None,
                       metavar="NAME:=VALUE", help="extra controller parameter (repeatable)")
    check.add_argument("--tolerance", type=_non_negative, default=None, metavar="U",
                       help=f"largest accepted |Δu| in N·m (default {DEFAULT_TOLERANCE:g})")
    check.add_argument("--step-timeout", type=_positive, default=None, metavar="S",
                       help=f"wait at most S s for each command "
                            f"(default {DEFAULT_STEP_TIMEOUT_S:g})")
    check.add_argument("--start-timeout", type=_positive, default=None, metavar="S",
                       help=f"wait at most S s for the controller to get ready "
                            f"(default {DEFAULT_START_TIMEOUT_S:g})")
    ap.add_argument("--domain-id", type=_count, default=None, metavar="N",
                    help="ROS_DOMAIN_ID to use (check mode default: a private one from the pid)")
    return ap


_PLAYBACK_ONLY = ("rate", "fast", "topics", "remap", "clock", "loop", "start", "duration",
                  "wait_subscribers", "wait_timeout", "ack_timeout")
_CHECK_ONLY = ("controller", "params_file", "controller_param", "tolerance", "step_timeout",
               "start_timeout")


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Arguments (without ``--ros-args``), checked; usage errors exit 2 on one line."""
    ap = _build_parser()
    args = ap.parse_args(list(argv))
    wrong = _PLAYBACK_ONLY if args.check_controller else _CHECK_ONLY
    given = [name for name in wrong if getattr(args, name) is not None]
    if given:
        option = "--" + given[0].replace("_", "-")
        mode = "with" if args.check_controller else "without"
        ap.error(f"{option} cannot be used {mode} --check-controller")
    if args.domain_id is not None and args.domain_id > 232:
        ap.error(f"--domain-id must be in [0, 232], got {args.domain_id}")
    try:
        args.remaps = parse_remaps(args.remap or [])
        args.controller_params = parse_controller_params(args.controller_param or [])
        args.topics = [topic_name(t, "--topics") for t in args.topics] if args.topics else None
    except InputError as exc:
        ap.error(str(exc))
    return args


def topic_name(text: str, where: str) -> str:
    """``text`` as an absolute, valid ROS topic name (a leading ``/`` is added)."""
    name = text if text.startswith("/") else "/" + text
    try:
        validate_full_topic_name(name)
    except InvalidTopicNameException:
        raise InputError(where, f"{text!r} is not a valid topic name") from None
    return name


def parse_remaps(specs: Sequence[str]) -> dict[str, str]:
    """``FROM:=TO`` pairs as a mapping; InputError naming a malformed one."""
    remaps: dict[str, str] = {}
    for spec in specs:
        source, sep, target = spec.partition(":=")
        if not sep or not source or not target:
            raise InputError("--remap", f"{spec!r} is not FROM:=TO")
        source = topic_name(source, f"--remap {spec}")
        if source in remaps:
            raise InputError("--remap", f"{source} is remapped twice")
        remaps[source] = topic_name(target, f"--remap {spec}")
    return remaps


def parse_controller_params(specs: Sequence[str]) -> list[str]:
    """``NAME:=VALUE`` items checked for form only (the controller checks the rest)."""
    for spec in specs:
        name, sep, value = spec.partition(":=")
        if not sep or not name or not value or any(c.isspace() for c in name):
            raise InputError("--controller-param", f"{spec!r} is not NAME:=VALUE")
    return list(specs)


# ----------------------------------------------------------------------------- signals

#: Set by the first SIGINT/SIGTERM. The handler also raises :class:`Interrupted` where the program
#: is, but Python drops an exception raised while a generator is being finalised (a bag reader
#: closing at the end of a window), so playback checks this between messages as well.
_SIGNALLED = threading.Event()


def _raise_interrupted(_signum: int, _frame: FrameType | None) -> None:
    _SIGNALLED.set()
    raise Interrupted()


def _check_interrupted() -> None:
    if _SIGNALLED.is_set():
        raise Interrupted()


def _install_signals() -> None:
    signal.signal(signal.SIGINT, _raise_interrupted)
    signal.signal(signal.SIGTERM, _raise_interrupted)


def _ignore_signals() -> None:
    """While cleaning up, a second Ctrl-C must not leave a process behind."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


# ----------------------------------------------------------------------------- playback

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
                _check_interrupted()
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
            _check_interrupted()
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
        _ignore_signals()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if report.counts:
        print_play_report(plan, report)
    return EXIT_PASS


# ----------------------------------------------------------------------------- controller check

@dataclass
class Recording:
    """What the check needs from a bag: states, reference(s) and the recorded commands.

    ``events`` are the latched inputs after the first reference (reference windows, e-stop
    changes) as (log time, topic, raw CDR), re-sent where they came in the recording."""

    states: list[tuple[int, int, bytes]]
    reference: bytes
    events: list[tuple[int, str, bytes]]
    commands: dict[int, dict[str, float]]


def load_recording(bag: Path) -> Recording:
    """States deduplicated by stamp (stamp order), events in log order, commands by stamp."""
    needed = (ros_io.STATE_TOPIC, ros_io.REFERENCE_TOPIC, ros_io.COMMAND_TOPIC)
    topics = bag_info(bag)["topics"]
    for topic in needed:
        if topic not in topics:
            raise InputError(topic, f"topic not in bag {bag}: the controller check needs "
                                    f"{', '.join(needed)}")
    wanted = needed + ((ros_io.ESTOP_TOPIC,) if ros_io.ESTOP_TOPIC in topics else ())
    states: dict[int, tuple[int, bytes]] = {}
    events: list[tuple[int, str, bytes]] = []
    commands: dict[int, dict[str, float]] = {}
    for message in read_raw(bag, wanted):
        if message.topic in (ros_io.REFERENCE_TOPIC, ros_io.ESTOP_TOPIC):
            events.append((message.t_ns, message.topic, message.data))
            continue
        decoded = deserialize(message.data, message.msgtype)
        stamp = decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec
        if message.topic == ros_io.STATE_TOPIC:
            states.setdefault(stamp, (message.t_ns, message.data))
        elif stamp not in commands:
            names, efforts = list(decoded.name), list(decoded.effort)
            if len(names) != len(efforts):
                raise InputError(ros_io.COMMAND_TOPIC, f"recorded command at {stamp} ns has "
                                 f"{len(efforts)} efforts for {len(names)} names")
            commands[stamp] = dict(zip(names, (float(e) for e in efforts)))
    if not states:
        raise InputError(ros_io.STATE_TOPIC, f"no states in bag {bag}")
    first = next((k for k, e in enumerate(events) if e[1] == ros_io.REFERENCE_TOPIC), None)
    if first is None:
        raise InputError(ros_io.REFERENCE_TOPIC, f"no reference trajectory in bag {bag}")
    reference = events.pop(first)[2]
    ordered = [(stamp, t_ns, data) for stamp, (t_ns, data) in sorted(states.items())]
    return Recording(ordered, reference, events, commands)


@dataclass
class ControllerSetup:
    """How to start the controller under test."""

    name: str
    params_file: Path
    params: list[str]

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", CONTROLLER_MODULE, "--ros-args",
               "--params-file", str(self.params_file), "-p", "use_sim_time:=false"]
        for item in self.params:
            cmd += ["-p", item]
        return cmd + ["-p", "recorders:=0", "-p", f"state_timeout:={WATCHDOG_OFF_S}"]


def _run_info(bag: Path) -> dict[str, Any] | None:
    path = bag / RUN_INFO_FILE
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(str(path), f"unreadable ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(str(path), "not a mapping")
    return data


def controller_setup(args: argparse.Namespace, bag: Path) -> ControllerSetup:
    """The controller from the options, else from ``run.yaml`` (with its overrides)."""
    info = _run_info(bag)
    recorded = info.get("controller") if info else None
    if recorded is not None and recorded not in CONTROLLER_TYPES:
        raise InputError(str(bag / RUN_INFO_FILE), f"unknown controller {recorded!r}")
    params_file = args.params_file
    if params_file is not None:
        if not params_file.is_file():
            raise InputError(str(params_file), "no such parameter file")
        from_file = node_parameters(params_file, CONTROLLER_NODE).get("controller_type")
    else:
        from_file = None
    name = args.controller or from_file or recorded
    if name is None:
        raise InputError(str(bag), f"no {RUN_INFO_FILE} saying which controller made it: "
                                   "give --controller NAME or --params-file FILE")
    if params_file is None:
        params_file = config_dir() / f"{name}.yaml"
    params: list[str] = []
    if info is not None and name == recorded:
        overrides = (info.get("overrides") or {}).get("controller") or []
        if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
            raise InputError(str(bag / RUN_INFO_FILE), "overrides.controller must be a list "
                                                       "of 'name:=value' strings")
        params += overrides
    params += args.controller_params
    return ControllerSetup(str(name), Path(params_file), params)


# The controller check never leaves this host (module docstring).
CHECK_DISCOVERY_RANGE = "LOCALHOST"


def default_domain_id() -> int:
    """A private ROS_DOMAIN_ID for the check, from the process id."""
    return 1 + os.getpid() % 100


class ControllerProcess:
    """The ``exo_controller`` under test; :meth:`stop` always leaves nothing behind."""

    def __init__(self, setup: ControllerSetup, domain_id: int) -> None:
        env = dict(os.environ)
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE=CHECK_DISCOVERY_RANGE,
                   ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1",
                   RCUTILS_COLORIZED_OUTPUT="0")
        self.log = tempfile.NamedTemporaryFile(prefix="exo_replay_controller_", suffix=".log",
                                               delete=False)
        self.popen = subprocess.Popen(setup.command(), env=env, stdout=self.log,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True)

    def text(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def tail(self, lines: int = 12) -> str:
        return "\n".join("    " + line for line in self.text().splitlines()[-lines:])

    def check_alive(self) -> None:
        code = self.popen.poll()
        if code is None:
            return
        text = self.text()
        if code == EXIT_BAD_INPUT:
            lines = [line.strip() for line in text.splitlines() if line.strip()]
            errors = [line for line in lines if "[ERROR]" in line] or lines
            detail = errors[-1] if errors else f"exit code {code}"
            raise InputError(CONTROLLER_NODE, f"refused its parameters: {detail}")
        raise ReplayError(f"{CONTROLLER_NODE} exited with code {code}:\n{self.tail()}")

    def stop(self) -> int | None:
        """SIGINT, then SIGKILL after STOP_TIMEOUT_S; the log file is removed."""
        try:
            if self.popen.poll() is None:
                self.popen.send_signal(signal.SIGINT)
                try:
                    self.popen.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    self.popen.kill()
                    self.popen.wait()
            return self.popen.returncode
        finally:
            self.log.close()
            Path(self.log.name).unlink(missing_ok=True)


@dataclass
class CheckResult:
    """The comparison of replayed with recorded commands."""

    steps: int
    joints: list[str]
    max_abs: dict[str, float]
    max_at_ns: dict[str, int]
    rms: dict[str, float]
    rms_all: float
    without_recorded: int
    missing_joints: dict[int, list[str]]
    tolerance: float

    @property
    def passed(self) -> bool:
        return (self.steps > 0 and not self.missing_joints
                and all(v <= self.tolerance for v in self.max_abs.values()))


def compare(recorded: dict[int, dict[str, float]], replayed: dict[int, dict[str, float]],
            stamps: Sequence[int], tolerance: float) -> CheckResult:
    """Δu = replayed − recorded at every stamp of ``stamps`` that has a recorded command."""
    joints: list[str] = []
    for stamp in stamps:
        for name in recorded.get(stamp, {}):
            if name not in joints:
                joints.append(name)
    deltas = {j: [] for j in joints}
    where = {j: [] for j in joints}
    missing: dict[int, list[str]] = {}
    compared = without = 0
    for stamp in stamps:
        want = recorded.get(stamp)
        if want is None:
            without += 1
            continue
        got = replayed[stamp]
        compared += 1
        lacking = [j for j in want if j not in got]
        if lacking:
            missing[stamp] = lacking
        for joint, value in want.items():
            if joint in got:
                deltas[joint].append(got[joint] - value)
                where[joint].append(stamp)
    max_abs, max_at, rms = {}, {}, {}
    squares: list[float] = []
    for joint in joints:
        d = np.abs(np.asarray(deltas[joint], dtype=float))
        if d.size == 0:
            max_abs[joint], max_at[joint], rms[joint] = math.inf, -1, math.inf
            continue
        k = int(np.argmax(d))
        max_abs[joint], max_at[joint] = float(d[k]), where[joint][k]
        rms[joint] = float(np.sqrt(np.mean(d ** 2)))
        squares.extend((d ** 2).tolist())
    rms_all = float(np.sqrt(np.mean(squares))) if squares else math.inf
    return CheckResult(compared, joints, max_abs, max_at, rms, rms_all, without, missing,
                       tolerance)


class CheckNode:
    """The replaying side of the check: latched inputs, state publisher, command reader."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.replayed: dict[int, dict[str, float]] = {}
        self.latched = {
            topic: node.create_publisher(message_class(msgtype), topic, ros_io.LATCHED_QOS)
            for topic, msgtype in ((ros_io.REFERENCE_TOPIC, "trajectory_msgs/msg/JointTrajectory"),
                                   (ros_io.ESTOP_TOPIC, "std_msgs/msg/Bool"))}
        self.pub_state = node.create_publisher(JointState, ros_io.STATE_TOPIC, ros_io.LOOP_QOS)
        self.sub_cmd = node.create_subscription(JointState, ros_io.COMMAND_TOPIC, self.on_command,
                                                ros_io.LOOP_QOS)

    def on_command(self, msg: JointState) -> None:
        stamp = ros_io.stamp_to_ns(msg.header.stamp)
        if stamp not in self.replayed and len(msg.name) == len(msg.effort):
            self.replayed[stamp] = dict(zip(msg.name, (float(e) for e in msg.effort)))

    def ready(self) -> bool:
        """The controller publishes commands to us and listens to our states."""
        return (self.node.count_publishers(ros_io.COMMAND_TOPIC) >= 1
                and self.sub_cmd.get_publisher_count() >= 1
                and self.node.count_subscribers(ros_io.STATE_TOPIC) >= 1
                and self.pub_state.get_subscription_count() >= 1)


def _spin_until(executor: Any, condition: Any, timeout: float, controller: ControllerProcess,
                what: str) -> None:
    deadline = time.monotonic() + timeout
    next_check = 0.0
    while not condition():
        now = time.monotonic()
        if now >= next_check:
            controller.check_alive()
            next_check = now + 0.5
        if now > deadline:
            raise ReplayError(f"timed out after {timeout:g} s waiting for {what}:\n"
                              f"{controller.tail()}")
        executor.spin_once(timeout_sec=POLL_S)


def drive(recording: Recording, controller: ControllerProcess, domain_id: int,
          step_timeout: float, start_timeout: float) -> dict[int, dict[str, float]]:
    """Lockstep replay: reference first, then each state and its command in turn (with the
    later latched inputs sent where they came in the recording)."""
    rclpy.init(args=[NODE_NAME], domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    try:
        node = rclpy.create_node(f"{NODE_NAME}_check")
        side = CheckNode(node)
        executor = ros_io.make_executor()
        executor.add_node(node)
        events = list(recording.events)
        side.latched[ros_io.REFERENCE_TOPIC].publish(recording.reference)
        _spin_until(executor, side.ready, start_timeout, controller,
                    f"{CONTROLLER_NODE} to publish {ros_io.COMMAND_TOPIC} and subscribe to "
                    f"{ros_io.STATE_TOPIC}")
        for stamp, t_ns, data in recording.states:
            if events and events[0][0] <= t_ns:
                while events and events[0][0] <= t_ns:
                    _, topic, event = events.pop(0)
                    side.latched[topic].publish(event)
                settle = time.monotonic() + EVENT_SETTLE_S
                _spin_until(executor, lambda: time.monotonic() >= settle, step_timeout,
                            controller, "a latched input to arrive")
            side.pub_state.publish(data)
            _spin_until(executor, lambda: stamp in side.replayed, step_timeout, controller,
                        f"the command answering the state stamped {stamp} ns")
        return side.replayed
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def print_check_report(bag: Path, setup: ControllerSetup, recording: Recording,
                       result: CheckResult) -> None:
    extra = f" with {' '.join(setup.params)}" if setup.params else ""
    print(f"{PROG}: controller check of {bag}: {setup.name} ({setup.params_file.name}{extra})")
    print(f"  states replayed: {len(recording.states)}")
    print(f"  steps compared: {result.steps}")
    if result.without_recorded:
        print(f"  states without a recorded command: {result.without_recorded}")
    for joint in result.joints:
        at = result.max_at_ns[joint]
        where = f"at stamp {at * 1e-9:.6f} s" if at >= 0 else "(never answered)"
        print(f"  {joint}: max |Δu| = {result.max_abs[joint]:.3e} N·m {where}, "
              f"RMS Δu = {result.rms[joint]:.3e} N·m")
    print(f"  RMS Δu (all joints): {result.rms_all:.3e} N·m")
    for stamp, lacking in list(result.missing_joints.items())[:3]:
        print(f"  replayed command at {stamp} ns lacks joint(s) {', '.join(lacking)}")
    worst = max(result.max_abs.values(), default=math.inf)
    verdict = "PASS" if result.passed else "FAIL"
    print(f"{verdict}: max |Δu| = {worst:.3e} N·m, tolerance {result.tolerance:g} N·m")
    sys.stdout.flush()


def run_check(args: argparse.Namespace) -> int:
    bag = Path(bag_info(args.bag)["path"])
    setup = controller_setup(args, bag)
    if not setup.params_file.is_file():
        raise InputError(str(setup.params_file), "no such parameter file")
    recording = load_recording(bag)
    domain = args.domain_id if args.domain_id is not None else default_domain_id()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = CHECK_DISCOVERY_RANGE  # this host only
    tolerance = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
    controller = ControllerProcess(setup, domain)
    try:
        replayed = drive(recording, controller,
                         domain, args.step_timeout or DEFAULT_STEP_TIMEOUT_S,
                         args.start_timeout or DEFAULT_START_TIMEOUT_S)
    finally:
        _ignore_signals()
        code = controller.stop()
    if code not in (0, -signal.SIGINT):
        print(f"{PROG}: warning: {CONTROLLER_NODE} exited with code {code} when stopped",
              file=sys.stderr)
    result = compare(recording.commands, replayed, [s for s, _, _ in recording.states], tolerance)
    print_check_report(bag, setup, recording, result)
    return EXIT_PASS if result.passed else EXIT_FAIL


# ----------------------------------------------------------------------------- main

def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the ``--ros-args ... [--]`` sections).

    Done by hand because rclpy's ``remove_ros_args`` would also take ``--remap FROM:=TO``
    operands for (deprecated) ROS remapping rules."""
    ours: list[str] = []
    ros: list[str] = []
    inside = False
    for item in argv:
        if item == ROS_ARGS:
            inside = True
            ros.append(item)
        elif inside and item == "--":
            inside = False
            ros.append(item)
        elif inside:
            ros.append(item)
        else:
            ours.append(item)
    return ours, ros


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``exo_replay``; ``argv`` defaults to ``sys.argv[1:]``."""
    ours, ros = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = parse_args(ours)
    ros_argv = [sys.argv[0] or PROG, *ros]
    _install_signals()
    try:
        code = run_check(args) if args.check_controller else run_playback(args, ros_argv)
    except (InputError, BagError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except ReplayError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        code = EXIT_FAIL
    except Interrupted:
        print(f"{PROG}: interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    raise SystemExit(code)


if __name__ == "__main__":
    main()
