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

This module is the command line; playback is :mod:`exo_afoftsmc.bags.player`, the check
:mod:`exo_afoftsmc.bags.controller_check`.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Callable, NoReturn, Sequence

from rclpy.exceptions import InvalidTopicNameException
from rclpy.validate_full_topic_name import validate_full_topic_name

from exo_afoftsmc.bags.controller_check import (
    DEFAULT_START_TIMEOUT_S, DEFAULT_STEP_TIMEOUT_S, DEFAULT_TOLERANCE, run_check,
)
from exo_afoftsmc.bags.player import DEFAULT_ACK_TIMEOUT_S, DEFAULT_WAIT_TIMEOUT_S, run_playback
from exo_afoftsmc.bags.replay_process import (
    EXIT_BAD_INPUT, EXIT_FAIL, EXIT_INTERRUPTED, PROG, Interrupted, ReplayError, install_signals,
)
from exo_afoftsmc.base.errors import BagError, InputError
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES

ROS_ARGS = "--ros-args"


# ----------------------------------------------------------------------------- arguments

class _Parser(argparse.ArgumentParser):
    """Reports a usage error on one line and exits 2."""

    def error(self, message: str) -> NoReturn:
        print(f"{PROG}: {message} (see {PROG} --help)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _parsed(text: str, kind: type[float] | type[int], what: str) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def _bounded(kind: type[float] | type[int], what: str, low: float, strict: bool = False,
             note: str = "") -> Callable[[str], float | int]:
    """An argparse ``type``: ``text`` as ``kind``, finite, and above ``low`` (or at it)."""
    rule = f"{'>' if strict else '>='} {low:g}{note}"

    def convert(text: str) -> float | int:
        value = _parsed(text, kind, what)
        if value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {text}")
        return value

    return convert


_positive = _bounded(float, "a number", 0.0, strict=True)
_non_negative = _bounded(float, "a number", 0.0)
_count = _bounded(int, "an integer", 0)
_loops = _bounded(int, "an integer", 1, note=" (no N: until interrupted)")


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
    install_signals()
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
