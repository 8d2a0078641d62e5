"""The controller check (``exo_replay --check-controller``): a regression test of the control law.

It starts an ``exo_controller`` process as the bag's ``run.yaml`` describes it (in a private ROS
domain), publishes the recorded reference, then feeds it every recorded state in lockstep
(one state, wait for the command with that stamp) and compares the commands with the
recorded ``/exo_controller/effort_command`` by stamp and joint name: it passes when every
|Δu| ≤ the tolerance.

The check is self-contained: its controller and its own node run in a private ROS domain
(``--domain-id`` or one from the process id) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
whatever the environment says, so it neither reaches nor hears nodes on other hosts that
happen to use the same domain.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import rclpy
import yaml
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from exo_afoftsmc.bags.message_types import deserialize
from exo_afoftsmc.bags.reader import bag_info, read_raw
from exo_afoftsmc.bags.record import message_class
from exo_afoftsmc.bags.replay_process import (
    EXIT_BAD_INPUT, EXIT_FAIL, EXIT_PASS, NODE_NAME, POLL_S, PROG, ReplayError, ignore_signals,
)
from exo_afoftsmc.base.config_files import config_dir, node_parameters
from exo_afoftsmc.base.errors import InputError
from exo_afoftsmc.base.processes import stop_process
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.ros.discovery import private_domain_id

__all__ = ["CheckResult", "ControllerProcess", "ControllerSetup", "Recording", "compare",
           "controller_setup", "drive", "load_recording", "run_check"]

RUN_INFO_FILE = "run.yaml"
CONTROLLER_NODE = "exo_controller"
CONTROLLER_MODULE = "exo_afoftsmc.controller.node"
DEFAULT_TOLERANCE = 1e-6
DEFAULT_STEP_TIMEOUT_S = 10.0
DEFAULT_START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
EVENT_SETTLE_S = 0.05
#: The controller's largest ``state_timeout``: lockstep pauses never trip its real-time watchdog.
WATCHDOG_OFF_S = 60.0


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
    """A private ROS_DOMAIN_ID for the check (:func:`private_domain_id`)."""
    return private_domain_id()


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
            return stop_process(self.popen, STOP_TIMEOUT_S)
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
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(rclpy.try_shutdown)
        node = rclpy.create_node(f"{NODE_NAME}_check")
        cleanup.callback(node.destroy_node)
        side = CheckNode(node)
        executor = ros_io.make_executor()
        cleanup.callback(executor.shutdown)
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


def print_check_report(bag: Path, setup: ControllerSetup, recording: Recording,
                       result: CheckResult) -> None:
    """The check's verdict with max |Δu| and RMS Δu per joint, on stdout."""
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
    """Runs the controller check as ``args`` say; EXIT_PASS or EXIT_FAIL."""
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
        ignore_signals()
        code = controller.stop()
    if code not in (0, -signal.SIGINT):
        print(f"{PROG}: warning: {CONTROLLER_NODE} exited with code {code} when stopped",
              file=sys.stderr)
    result = compare(recording.commands, replayed, [s for s, _, _ in recording.states], tolerance)
    print_check_report(bag, setup, recording, result)
    return EXIT_PASS if result.passed else EXIT_FAIL
