"""The ROS side shared by every node: parameters from spec tables, message ⇄ array
conversion (joints matched by name), QoS profiles, executor choice and the Jazzy ``main`` form.
Nothing here knows any control math."""
from __future__ import annotations

import math
import signal
import sys
import traceback
from types import FrameType
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from exo_afoftsmc.base import realtime
from exo_afoftsmc.base.errors import ExoError, InputError, ParameterError
from exo_afoftsmc.base.param_spec import ParamSpec

#: Reliable and deep: a writer drops samples a slow reader has not acknowledged once its
#: history is full, so the depth (10 s at 1 kHz) is what lets a recorder fall behind under
#: load without losing anything.
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: Real time: only the newest sample matters. A controller that fell behind answers the
#: newest state instead of working through a queue of old ones.
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: Latched: late joiners get the last message (the reference trajectory).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The session mode: latched, with the last transitions for a late subscriber.
MODE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)

STATE_TOPIC = "/joint_states"
COMMAND_TOPIC = "/exo_controller/effort_command"
GROUP_COMMAND_TOPIC = "/effort_controller/commands"
INTERNALS_TOPIC = "/exo_controller/internals"
REFERENCE_TOPIC = "/exo_reference/joint_trajectory"
SAMPLED_REFERENCE_TOPIC = "/exo_reference/joint_reference"
MODE_TOPIC = "/exo_reference/mode"
SESSION_STATUS = "exo_reference: session"
CLOCK_TOPIC = "/clock"
ESTOP_TOPIC = "/exo/estop"
DIAGNOSTICS_TOPIC = "/diagnostics"

_OK, _WARN, _ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


# ---------------------------------------------------------------- parameters

def _descriptor(spec: ParamSpec, read_only: bool) -> ParameterDescriptor:
    kind = spec.kind
    d = ParameterDescriptor(description=spec.description, read_only=read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if kind is float and (spec.low is not None or spec.high is not None):
        d.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low if spec.low is not None else -math.inf),
            to_value=float(spec.high if spec.high is not None else math.inf), step=0.0)]
    elif kind is int and (spec.low is not None or spec.high is not None):
        d.integer_range = [IntegerRange(
            from_value=int(spec.low if spec.low is not None else -2 ** 63),
            to_value=int(spec.high if spec.high is not None else 2 ** 63 - 1), step=1)]
    scalar = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
              float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
    if kind in scalar:
        d.type = scalar[kind]
    elif spec.default and isinstance(spec.default[0], str):
        d.type = ParameterType.PARAMETER_STRING_ARRAY
    else:
        d.type = ParameterType.PARAMETER_DOUBLE_ARRAY
    return d


def declare_parameters(node: Node, specs: Iterable[ParamSpec],
                       read_only: Sequence[str] = ()) -> dict[str, Any]:
    """Declare every spec with its descriptor, refuse unknown overrides, return checked values.

    Raises ParameterError naming the parameter and its rule; rclpy's own range checks
    (``floating_point_range``/``integer_range``) are reported the same way.
    """
    specs = list(specs)
    known = {s.name for s in specs} | {"use_sim_time", "start_type_description_service"}
    unknown = sorted(set(getattr(node, "_parameter_overrides", {})) - known)
    if unknown:
        raise ParameterError(unknown[0], f"a parameter of {node.get_name()} "
                             f"(unknown: {', '.join(unknown)})", "given in params file or -p")
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default,
                                           _descriptor(spec, spec.name in read_only))
        except ExoError:
            raise
        except Exception as exc:  # rclpy raises several types for bad overrides
            raise ParameterError(spec.name, _rule_text(spec), _override(node, spec.name)) from exc
        values[spec.name] = spec.check(_plain(param.value))
    return values


def _rule_text(spec: ParamSpec) -> str:
    kind = spec.kind.__name__ if spec.kind is not list else "list"
    bounds = ""
    if spec.low is not None or spec.high is not None:
        bounds = f" in [{spec.low}, {spec.high}]"
    return f"type {kind}{bounds}" + (f", one of {', '.join(spec.choices)}" if spec.choices else "")


def _override(node: Node, name: str) -> Any:
    p = getattr(node, "_parameter_overrides", {}).get(name)
    return None if p is None else p.value


def _plain(value: Any) -> Any:
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        return list(value.tolist() if hasattr(value, "tolist") else value)
    return value


def parameter_changes(params: Sequence[rclpy.parameter.Parameter], specs: Iterable[ParamSpec],
                      current: dict[str, Any]) -> dict[str, Any]:
    """The value table after ``params`` are set (checked), or ParameterError."""
    table = {s.name: s for s in specs}
    out = dict(current)
    for p in params:
        if p.name not in table:
            raise ParameterError(p.name, "a declared parameter", p.value)
        out[p.name] = table[p.name].check(_plain(p.value))
    return out


def result(ok: bool, reason: str = "") -> SetParametersResult:
    return SetParametersResult(successful=ok, reason=reason)


# ---------------------------------------------------------------- time

def stamp_to_ns(stamp: TimeMsg) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def step_to_ns(k: int, dt: float) -> int:
    """Stamp of step k (k·T in integer nanoseconds, exact for any k)."""
    return k * round(dt * 1e9)


def steady_clock() -> Clock:
    """For timers that must run before simulated time starts (readiness, watchdogs)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


# ---------------------------------------------------------------- messages

class JointMap:
    """Index of our joints in a message's ``name`` list, cached while the list is unchanged."""

    def __init__(self, joints: Sequence[str], source: str) -> None:
        self.joints = list(joints)
        self.source = source
        self._names: list[str] | None = None
        self._idx: list[int] = []

    def indices(self, names: Sequence[str]) -> list[int]:
        names = list(names)
        if names != self._names:
            missing = [j for j in self.joints if j not in names]
            if missing:
                raise InputError(self.source, f"missing joint(s) {missing} (message has {names})")
            self._idx = [names.index(j) for j in self.joints]
            self._names = names
        return self._idx


def _pick(values: Sequence[float], idx: list[int], n_names: int, field: str, source: str,
          out: np.ndarray) -> None:
    """``out[:] = values[idx]``; InputError on a length mismatch or a non-finite value."""
    if len(values) != n_names:
        raise InputError(source, f"{field} has {len(values)} entries for {n_names} names")
    picked = [values[i] for i in idx]
    if not all(map(math.isfinite, picked)):
        raise InputError(source, f"non-finite {field} {picked}")
    out[:] = picked


def joint_state_to_state(msg: JointState, joints: JointMap) -> np.ndarray:
    """x = [q, q̇] (4,) from a JointState, by joint name; InputError if unusable."""
    idx = joints.indices(msg.name)
    n, m = len(msg.name), len(idx)
    x = np.empty(2 * m)
    _pick(msg.position, idx, n, "position", joints.source, x[:m])
    _pick(msg.velocity, idx, n, "velocity", joints.source, x[m:])
    return x


def joint_state_efforts(msg: JointState, joints: JointMap) -> np.ndarray:
    idx = joints.indices(msg.name)
    u = np.empty(len(idx))
    _pick(msg.effort, idx, len(msg.name), "effort", joints.source, u)
    return u


def fill_joint_state(msg: JointState, stamp_ns: int, position: Sequence[float] | None = None,
                     effort: Sequence[float] | None = None) -> JointState:
    """A preallocated JointState (names set once) restamped and refilled in place."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    if position is not None:
        msg.position = position
    if effort is not None:
        msg.effort = effort
    return msg


def make_joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (),
                     velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def make_trajectory(joint_names: Sequence[str], times: np.ndarray, q: np.ndarray, dq: np.ndarray,
                    ddq: np.ndarray, start_ns: int = 0) -> JointTrajectory:
    """A JointTrajectory with positions, velocities and accelerations; ``times`` are seconds
    from ``header.stamp`` = start_ns."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(start_ns)
    msg.joint_names = list(joint_names)
    points = []
    for k in range(len(times)):
        p = JointTrajectoryPoint()
        p.positions = q[k].tolist()
        p.velocities = dq[k].tolist()
        p.accelerations = ddq[k].tolist()
        ns = int(round(times[k] * 1e9))
        p.time_from_start.sec, p.time_from_start.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        points.append(p)
    msg.points = points
    return msg


def trajectory_to_arrays(msg: JointTrajectory, joints: Sequence[str],
                         source: str = REFERENCE_TOPIC) -> tuple[np.ndarray, ...]:
    """(times, q, dq, ddq) of a JointTrajectory, columns ordered by ``joints``.

    ``times`` are the points' ``time_from_start`` [s], relative to ``header.stamp``
    (joint_trajectory_controller's convention: stamp 0 = start on receipt)."""
    names = list(msg.joint_names)
    missing = [j for j in joints if j not in names]
    if missing:
        raise InputError(source, f"missing joint(s) {missing} (trajectory has {names})")
    if len(msg.points) < 2:
        raise InputError(source, f"needs at least 2 points, got {len(msg.points)}")
    idx = [names.index(j) for j in joints]
    n = len(names)
    times = np.empty(len(msg.points))
    q = np.empty((len(msg.points), len(joints)))
    dq, ddq = np.empty_like(q), np.empty_like(q)
    for k, p in enumerate(msg.points):
        times[k] = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
        for field, arr in (("positions", q), ("velocities", dq), ("accelerations", ddq)):
            values = getattr(p, field)
            if len(values) != n:
                raise InputError(source, f"point {k}: {field} has {len(values)} entries for {n} joints")
            arr[k] = [values[i] for i in idx]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(ddq))):
        raise InputError(source, "non-finite values in trajectory points")
    if np.any(np.diff(times) <= 0):
        raise InputError(source, "time_from_start must increase strictly")
    return times, q, dq, ddq


# ---------------------------------------------------------------- diagnostics

def diagnostics(stamp_ns: int, name: str, level: int, message: str,
                values: dict[str, Any]) -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.header.stamp = ns_to_stamp(stamp_ns)
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id="exo_afoftsmc")
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    arr.status = [status]
    return arr


LEVELS = {"ok": _OK, "warn": _WARN, "error": _ERROR}


# ---------------------------------------------------------------- running a node

def make_executor():
    """rclpy's EventsExecutor where available (measured ~3× faster here), else SingleThreaded.

    Drive it with :func:`spin` (spin_once in a loop): in this rclpy (7.1.6 wheels) the
    EventsExecutor's ``spin()`` and ``spin_until_future_complete()`` busy-loop at 100 % CPU
    and ignore SIGINT/SIGTERM, while ``spin_once`` behaves."""
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    except ImportError:
        return SingleThreadedExecutor()


class StopRequest:
    """Set by SIGINT, SIGTERM (or a node's stop service); read by the spin loop between
    callbacks, so that no callback is interrupted and the ROS context is still valid when
    the nodes close (a controller must still publish its final safe command then)."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, _signum: int = 0, _frame: FrameType | None = None) -> None:
        self.requested = True

    def install(self) -> None:
        signal.signal(signal.SIGINT, self)
        signal.signal(signal.SIGTERM, self)


def init_without_signal_handlers(args: Sequence[str] | None = None) -> StopRequest:
    """``rclpy.init`` that leaves SIGINT/SIGTERM to a :class:`StopRequest` (rclpy's own
    handlers shut the context down at once, before a node can send anything)."""
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    stop.install()
    return stop


def spin(executor, done=None, timeout_sec: float = 0.1, stop: StopRequest | None = None) -> None:
    """Spin until shutdown, a ``stop`` request (SIGINT/SIGTERM) or until the future ``done``
    completes."""
    while (rclpy.ok() and (done is None or not done.done())
           and (stop is None or not stop.requested)):
        executor.spin_once(timeout_sec=timeout_sec)


def usage(prog: str, doc: str, specs: Iterable[ParamSpec]) -> str:
    """``--help`` text: what the node does and its parameters with defaults and rules."""
    lines = [f"usage: {prog} [--ros-args --params-file FILE] [--ros-args -p NAME:=VALUE ...]", "",
             (doc or "").strip(), "", "parameters:"]
    for s in specs:
        rule = _rule_text(s)
        lines.append(f"  {s.name} = {s.default!r}  ({rule})\n      {s.description}")
    return "\n".join(lines)


def wants_help(args: Sequence[str]) -> bool:
    head = list(args)[1:]
    if "--ros-args" in head:
        head = head[:head.index("--ros-args")]
    return "-h" in head or "--help" in head


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None,
             specs: Iterable[ParamSpec] = (), doc: str = "") -> int:
    """The Jazzy main form of one node: ``--help`` prints the parameters and exits 0, else
    :func:`run_nodes` with this node alone."""
    argv = list(sys.argv if args is None else args)
    if wants_help(argv):
        print(usage(getattr(factory, "prog", factory.__name__), doc, specs))
        return 0
    return run_nodes([factory], argv)


def run_nodes(factories: Sequence[Callable[[], Node]], argv: Sequence[str]) -> int:
    """Init, build the nodes in order, spin them on one executor, clean shutdown.

    The last node may end the run by completing ``node.done`` (an rclpy Future) with an exit
    code. Exit code 0 on a clean stop, 2 if a node refused its parameters, 1 on another error
    (its message goes to stderr). Each node's ``close()`` (a controller's final safe command)
    runs, last node first, whatever ended the run."""
    try:
        stop = init_without_signal_handlers(argv)
    except Exception as exc:  # rcl reports a bad params file or argument here
        print(f"[ERROR] cannot start: {exc}", file=sys.stderr, flush=True)
        return 2
    nodes: list[Node] = []
    code = 0
    executor = make_executor()
    try:
        for factory in factories:
            nodes.append(factory())
            executor.add_node(nodes[-1])
        done = getattr(nodes[-1], "done", None)
        spin(executor, done, stop=stop)
        if done is not None and done.done():
            code = done.result()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        code = 2
    except ExoError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        code = 1
    except Exception:  # anything else: still close (a controller's final safe command)
        print(f"[ERROR] {traceback.format_exc()}", file=sys.stderr, flush=True)
        code = 1
    finally:
        realtime.restore()
        for node in reversed(nodes):
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return code
