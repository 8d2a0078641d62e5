"""``exo_controller``: the 1 kHz sliding-mode controller as a managed (lifecycle) ROS 2 node.

Per state on ``/joint_states`` it samples the reference trajectory at the state's stamp,
calls the law and its safety filter once (``u = controller.step(x, ref)``) and publishes the
torques as a JointState effort command (stamp = the state's), as std_msgs/Float64MultiArray on
``/effort_controller/commands`` (ros2_control JointGroupEffortController), and its internals
on ``/exo_controller/internals`` (a JointState whose names label each signal).

Lifecycle (as ros2_control controllers): configure loads the parameters and builds the law and
its nominal model; activate starts tracking; deactivate commands the safe torque (every state
is then answered with it); cleanup and shutdown leave the safe torque as the last command.
``autostart: true`` (default) configures and activates at start.

Start-up: the node answers states once it has a reference and, when ``recorders`` > 0, once
that many recorders are matched on every output. It never waits for a particular consumer:
a ros2_control robot, the simulated plant or nobody may listen.

Time: states may be stamped with simulated time kT or with a robot's wall clock (epoch). The
reference follows joint_trajectory_controller's convention: ``header.stamp`` 0 = start at the
first state after it arrived, otherwise at ``header.stamp``; ``time_from_start`` is relative
to that start.

Safety: ``~/enable`` (std_srvs/SetBool) and the latched e-stop topic ``/exo/estop``
(std_msgs/Bool) force the safe torque; in real time a state older than ``state_timeout`` does
too. Bad messages are rejected (counted per cause, logged once per cause) and answered with
the safe torque; they never reach the law. An unexpected error in the step latches a fault
(safe torque until ``~/enable true``). On every exit (SIGINT, SIGTERM, an error) the last
command on both command topics is zero torque, delivered before the node goes.
"""
from __future__ import annotations

import time
import traceback

import numpy as np
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.control.config import (CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS,
                                            build_controller, law_configs, observer_config,
                                            safety_config)
from exo_afoftsmc.control.delay import DelayEstimator
from exo_afoftsmc.base.errors import ExoError, InputError, ParameterError
from exo_afoftsmc.base.param_spec import resolve
from exo_afoftsmc.base.realtime import REALTIME_PARAMS, apply as apply_realtime, realtime_config
from exo_afoftsmc.controller.reference_input import ReferenceInput

NODE_PARAMS = CONTROLLER_NODE_PARAMS
#: what cannot change while running (the law's structure); gains and limits can.
_READ_ONLY = ("controller_type", "joint_names", "dt", "trigger", "publish_internals", "recorders",
              "afoftsmc.memory", "afoftsmc.lambda", "start_enabled", "autostart",
              "delay_compensation", "delay_steps", "delay_margin", "disturbance_observer") + tuple(
    s.name for s in REALTIME_PARAMS) + tuple(
    s.name for s in CONTROLLER_PARAMS if s.name.startswith("model."))
_CORE = tuple(s.name for s in CONTROLLER_PARAMS)
#: the final safe command: how often it is sent, and how long its acknowledgement is awaited
_FINAL_SENDS = 3
_FINAL_ACK_S = 0.1
_SUCCESS, _FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class ControllerNode(LifecycleNode):
    prog = "exo_controller"

    def __init__(self) -> None:
        super().__init__("exo_controller")
        self.p = ros_io.declare_parameters(self, NODE_PARAMS, read_only=_READ_ONLY)
        self.dt = self.p["dt"]
        self.dt_ns = ros_io.step_to_ns(1, self.dt)
        self.joints = list(self.p["joint_names"])
        self.realtime = not self.get_parameter("use_sim_time").value
        self.ctl = build_controller({k: self.p[k] for k in _CORE})
        self.configured = False
        self.active = False
        self.enabled = self.p["start_enabled"]
        self.estop = False
        self.stale = False
        self.fault: str | None = None
        self.reference_lost = False
        self.reference = ReferenceInput(self.dt)
        self.pending = None
        self.last_stamp = -1
        self.last_x = np.zeros(4)
        self.last_state_wall = time.monotonic()
        self.last_command: JointState | None = None
        self.steps = 0
        self.safe_steps = 0
        self.rejected: dict[str, int] = {}
        self.events: dict[str, int] = {"time_resets": 0, "memory_resets": 0, "faults": 0}
        self.compute_ns = np.zeros(4096, dtype=np.int64)
        self.realtime_applied: dict[str, str] = {}
        self.delay: DelayEstimator | None = None
        self.delay_counts = np.zeros(8, dtype=np.int64)
        self.deadline_misses = 0
        self.skipped_states = 0
        self.latest_state: JointState | None = None
        self.state_sub = None
        self.listening = False
        self._early_state: JointState | None = None
        self._entities: list[object] = []
        self.create_service(SetBool, "~/enable", self.on_enable)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        if self.p["autostart"]:
            self.trigger_configure()
            self.trigger_activate()

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.p = ros_io.parameter_changes(
                [self.get_parameter(s.name) for s in NODE_PARAMS], NODE_PARAMS, self.p)
            self.ctl = build_controller({k: self.p[k] for k in _CORE})
            rt = realtime_config(self.p)
        except ParameterError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return _FAILURE
        # adaptive needs the wall clock: in simulated time (lockstep, deterministic) it is predict
        self.delay = (DelayEstimator(self.dt, self.p["delay_steps"], self.p["delay_margin"])
                      if self.p["delay_compensation"] == "adaptive" and self.realtime else None)
        self.delay_counts = np.zeros(8, dtype=np.int64)
        self._skip_bound = max(2, int(self.p["time_jump_threshold"] / self.dt))
        self.state_map = ros_io.JointMap(self.joints, ros_io.STATE_TOPIC)
        self.signal_names = [f"{g}/{j}" for g in ("q_d", "dq_d") + tuple(self.ctl.signal_groups)
                             for j in self.joints]
        self._signal_values = np.zeros(len(self.signal_names))
        self._cmd_msg = ros_io.make_joint_state(0, self.joints)
        self._group_msg = Float64MultiArray()
        self._internals_msg = ros_io.make_joint_state(0, self.signal_names)
        self._group_recorders = 0
        self.pub_cmd = self.create_publisher(JointState, ros_io.COMMAND_TOPIC, ros_io.LOOP_QOS)
        self.pub_group = self.create_publisher(Float64MultiArray, ros_io.GROUP_COMMAND_TOPIC,
                                               ros_io.LOOP_QOS)
        self.pub_internals = self.create_publisher(JointState, ros_io.INTERNALS_TOPIC, ros_io.LOOP_QOS)
        self.pub_diag = self.create_publisher(ros_io.DiagnosticArray, ros_io.DIAGNOSTICS_TOPIC,
                                              ros_io.DIAGNOSTICS_QOS)
        self._entities = [
            self.pub_cmd, self.pub_group, self.pub_internals, self.pub_diag,
            self.create_subscription(JointTrajectory, ros_io.REFERENCE_TOPIC, self.on_reference,
                                     ros_io.LATCHED_QOS),
            self.create_subscription(Bool, ros_io.ESTOP_TOPIC, self.on_estop, ros_io.LATCHED_QOS),
            self.create_timer(1.0, self.publish_diagnostics, clock=ros_io.steady_clock()),
        ]
        self._ready_timer = self.create_timer(0.02, self.try_ready, clock=ros_io.steady_clock())
        self._entities.append(self._ready_timer)
        if self.realtime:
            self._entities.append(self.create_timer(self.dt, self.state_watchdog,
                                                    clock=ros_io.steady_clock()))
            self._subscribe_states()
        self.configured = True
        applied, warnings = apply_realtime(rt)
        for warning in warnings:
            self.get_logger().warn(warning)
        self.realtime_applied = applied
        self.get_logger().info(f"{self.ctl.name} controller configured, joints {self.joints}, "
                               f"dt {self.dt} s, {'real time' if self.realtime else 'simulated time'}"
                               + (f", real-time options: {applied}" if applied else ""))
        return _SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        self.reset_memory("activated")
        self.get_logger().info("activated")
        return _SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.send_final("deactivated")
        return _SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.send_final("cleaned up")
        self._destroy_entities()
        return _SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        if self.configured:
            self.send_final("shut down")
            self._destroy_entities()
        return _SUCCESS

    def _destroy_entities(self) -> None:
        for entity in self._entities + ([self.state_sub] if self.state_sub else []):
            for destroy in (self.destroy_publisher, self.destroy_subscription, self.destroy_timer):
                if destroy(entity):
                    break
        self._entities, self.state_sub, self.configured, self.listening = [], None, False, False
        self.reference = ReferenceInput(self.dt)
        self.last_stamp, self.last_command = -1, None

    # ------------------------------------------------------------ inputs
    def on_reference(self, msg: JointTrajectory) -> None:
        first = not self.reference.ready
        try:
            points = ros_io.trajectory_to_arrays(msg, self.joints)
            now = self.last_stamp if self.last_stamp >= 0 and not self.stale else None
            replaced = self.reference.take(ros_io.stamp_to_ns(msg.header.stamp), points, now)
            self.reference.forget_before(max(self.last_stamp, 0))
        except ExoError as exc:
            self._reject("bad trajectory", str(exc))
            return
        if first:
            self.get_logger().info(f"reference received: {len(msg.points)} points, "
                                   f"stamp {ros_io.stamp_to_ns(msg.header.stamp)} ns")
        if replaced:
            self.reset_memory("new trajectory")

    def on_estop(self, msg: Bool) -> None:
        if bool(msg.data) == self.estop:
            return
        self.estop = bool(msg.data)
        if self.estop:
            self.get_logger().error("E-STOP: commanding the safe torque until cleared")
        else:
            self.get_logger().warn("e-stop cleared" + ("; call ~/enable true to resume"
                                                       if self.p["recovery"] == "manual" else ""))
            if self.p["recovery"] == "manual":
                self.enabled = False
            else:
                self.reset_memory("e-stop cleared")

    def on_enable(self, request, response):
        was = self.enabled and self.fault is None
        self.enabled = bool(request.data)
        if self.enabled:
            self.fault = None
            if not was:
                self.reset_memory("re-enabled")
        response.success = not (self.enabled and self.estop)
        response.message = ("enabled" if self.enabled else "disabled") + (
            " (e-stop active: safe torque until cleared)" if self.estop else "")
        self.get_logger().info(f"~/enable {request.data}: {response.message}")
        return response

    def _recorders_matched(self) -> bool:
        """Each output is matched to every node that subscribes to the internals (the
        recorders), and there are at least ``recorders`` of them."""
        want = self.p["recorders"]
        if want == 0:
            return True
        recorders = {(i.node_namespace, i.node_name)
                     for i in self.get_subscriptions_info_by_topic(ros_io.INTERNALS_TOPIC)}
        if len(recorders) < want:
            return False
        for pub in (self.pub_cmd, self.pub_group, self.pub_internals):
            infos = self.get_subscriptions_info_by_topic(pub.topic_name)
            if not recorders <= {(i.node_namespace, i.node_name) for i in infos} \
                    or pub.get_subscription_count() < len(infos):
                return False
        return True

    def _subscribe_states(self) -> None:
        """Lockstep: every state, in order. Real time: the newest state only."""
        self.state_sub = self.create_subscription(
            JointState, ros_io.STATE_TOPIC, self.on_state,
            ros_io.LATEST_QOS if self.realtime else ros_io.LOOP_QOS)

    def try_ready(self) -> None:
        """Answer states once the reference is here (and the recorders, if any, are matched),
        so that the first state is answered and every answer recorded.

        In real time nothing else is waited for, and the state subscription exists from
        configure on (its discovery runs while the reference comes; of the states before, the
        newest is answered now). In simulated time the lockstep plant starts when it sees the state
        subscription and waits for the answer on ``~/effort_command``, so the subscription is
        created only once that answer can be delivered (its reader is matched)."""
        if not self.reference.ready or not self._recorders_matched():
            return
        if not self.realtime and self.pub_cmd.get_subscription_count() < 1:
            return
        self._ready_timer.cancel()
        self._count_group_recorders()
        if self.state_sub is None:
            self._subscribe_states()
        self.listening = True
        if self.p["trigger"] == "timer":
            self._entities.append(self.create_timer(self.dt, self.on_timer))
        self.get_logger().info("listening to states")
        early, self._early_state = self._early_state, None
        if early is not None:
            self.on_state(early)

    # ------------------------------------------------------------ the step
    def on_state(self, msg: JointState) -> None:
        if not self.listening:
            self._early_state = msg          # answered as soon as the reference is here
            return
        if self.p["trigger"] == "timer":
            self.latest_state = msg
            return
        self.answer(msg)

    def on_timer(self) -> None:
        if self.latest_state is not None:
            self.answer(self.latest_state)
            self.latest_state = None

    def answer(self, msg: JointState) -> None:
        stamp = ros_io.stamp_to_ns(msg.header.stamp)
        if stamp == self.last_stamp and self.last_command is not None:
            self.pub_cmd.publish(self.last_command)
            return
        if self.last_stamp >= 0:
            if not self._time_ok(stamp):
                return
            gap = (stamp - self.last_stamp) // self.dt_ns - 1
            if 0 < gap < self._skip_bound:
                self.skipped_states += gap
        t0 = time.perf_counter_ns()
        try:
            x = ros_io.joint_state_to_state(msg, self.state_map)
        except InputError as exc:
            self._reject("bad joint state", str(exc))
            self._send(stamp, self.ctl.safety.safe(self.last_x), safe=True)
            return
        self.last_x = x
        self.last_state_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.get_logger().warn("joint states are back" + (
                "; call ~/enable true to resume" if self.p["recovery"] == "manual" else ""))
            if self.p["recovery"] == "manual":
                self.enabled = False
            else:
                self.reset_memory("joint states back")
        if self.reference.place_pending(stamp):
            self.get_logger().info(f"trajectory starts at the state stamped {stamp} ns")
            self.reset_memory("new trajectory")
        if not (self.active and self.enabled) or self.estop or self.fault is not None:
            self._send(stamp, self.ctl.safety.safe(x), safe=True)
            return
        lead = self._schedule(stamp)
        try:
            ref = self.reference.sample(stamp)
            ahead = self.reference.sample(stamp + lead) if lead else ref
        except InputError as exc:
            self._reject("no reference", str(exc))
            self.reference_lost = True
            self._send(stamp, self.ctl.safety.safe(x), safe=True)
            return
        self.reference_lost = False
        if self.pending is not None:
            self.ctl.update_config(*self.pending)
            self.pending = None
            self.get_logger().info("new gains applied")
        try:
            u = self.ctl.step(x, ahead)
        except Exception as exc:  # noqa: BLE001 - any failure of the law must end in the safe torque
            self._latch_fault(exc)
            self._send(stamp, self.ctl.safety.safe(x), safe=True)
            return
        self._send(stamp, u)
        elapsed = time.perf_counter_ns() - t0
        self.compute_ns[self.steps % len(self.compute_ns)] = elapsed
        if self.delay is not None:
            self.delay.computed(elapsed)
        if elapsed > self.dt * 1e9:
            self.deadline_misses += 1
        if self.steps == 0:
            self.get_logger().info(f"first command, answering the state stamped {stamp} ns")
        self.steps += 1
        if self.p["publish_internals"]:
            vals = self._signal_values
            n = len(self.joints)
            vals[:n], vals[n:2 * n] = ref.q, ref.dq
            vals[2 * n:] = self.ctl.signals.ravel()
            self.pub_internals.publish(ros_io.fill_joint_state(self._internals_msg, stamp,
                                                               position=vals.tolist()))

    def _schedule(self, stamp: int) -> int:
        """The delay compensated for this state [ns]: none, delay_steps, or (adaptive) the
        periods until the update after the command's expected arrival; the predictor is told
        the state's stamp, so that skipped states and a changing delay are accounted for."""
        predictor = self.ctl.predictor
        if predictor is None:
            return 0
        steps = (self.p["delay_steps"] if self.delay is None
                 else self.delay.steps(stamp, time.monotonic_ns()))
        predictor.schedule(stamp, steps)
        self.delay_counts[min(predictor.ahead, len(self.delay_counts)) - 1] += 1
        return predictor.ahead * self.dt_ns

    def _time_ok(self, stamp: int) -> bool:
        """False for a small step back in time (rejected); a jump by more than
        ``time_jump_threshold`` either way is a time reset: memory cleared."""
        jump = self.p["time_jump_threshold"] * 1e9
        if stamp < self.last_stamp:
            if self.last_stamp - stamp < jump:
                self._reject("out-of-order stamp", f"state stamped {stamp} ns after {self.last_stamp} ns")
                return False
            self.events["time_resets"] += 1
            self.reference.restart(stamp)
            self.reset_memory(f"time jumped back from {self.last_stamp} to {stamp} ns")
        elif stamp - self.last_stamp > jump and not self.stale:
            self.events["time_resets"] += 1
            self.reset_memory(f"time jumped forward from {self.last_stamp} to {stamp} ns")
        return True

    def _latch_fault(self, exc: BaseException) -> None:
        self.fault = f"{type(exc).__name__}: {exc}"
        self.events["faults"] += 1
        self.get_logger().error(f"FAULT in the control step, safe torque until ~/enable true: "
                                f"{self.fault}\n{traceback.format_exc()}")

    def _send(self, stamp: int, u: np.ndarray, safe: bool = False) -> None:
        """The command on ``~/effort_command``, and on the group topic when a node other than
        a recorder subscribes to it (a ros2_control effort controller); the final zero torque
        goes to both always (:meth:`send_final`)."""
        data = u.tolist()
        cmd = ros_io.fill_joint_state(self._cmd_msg, stamp, effort=data)
        self.pub_cmd.publish(cmd)
        if self.pub_group.get_subscription_count() > self._group_recorders:
            self._group_msg.data = data
            self.pub_group.publish(self._group_msg)
        self.last_command, self.last_stamp = cmd, stamp
        self.safe_steps += safe

    def _count_group_recorders(self) -> None:
        """How many subscriptions to the group command topic belong to recorders (nodes that
        subscribe to the internals); refreshed once a second."""
        recorders = {(i.node_namespace, i.node_name)
                     for i in self.get_subscriptions_info_by_topic(ros_io.INTERNALS_TOPIC)}
        self._group_recorders = sum(
            (i.node_namespace, i.node_name) in recorders
            for i in self.get_subscriptions_info_by_topic(ros_io.GROUP_COMMAND_TOPIC))

    def state_watchdog(self) -> None:
        """Real time only: no state for ``state_timeout`` → safe torque, every period
        (damping acts on the last measured velocity)."""
        if not self.listening or self.last_stamp < 0:
            return
        if time.monotonic() - self.last_state_wall <= self.p["state_timeout"]:
            return
        if not self.stale:
            self.stale = True
            self.get_logger().error(f"no joint state for {self.p['state_timeout']} s: safe torque")
        u = self.ctl.safety.safe(self.last_x)
        dt_ns = ros_io.step_to_ns(1, self.dt)
        waited = int((time.monotonic() - self.last_state_wall) * 1e9) // dt_ns
        stamp = self.last_stamp + max(waited - 1, 1) * dt_ns   # in the states' time base
        self.pub_group.publish(Float64MultiArray(data=u.tolist()))
        self.pub_cmd.publish(ros_io.make_joint_state(stamp, self.joints, effort=u))
        self.safe_steps += 1

    def send_final(self, why: str) -> None:
        """Zero torque on both command topics, published ``_FINAL_SENDS`` times one period
        apart (reliable QoS: a reader that is matched receives it), then an acknowledgement
        wait of at most ``_FINAL_ACK_S`` (Fast DDS acknowledges on its heartbeat, up to 3 s
        later, so its absence is reported, not waited for).

        Zero, not damping: a ros2_control effort controller holds the last command forever,
        and a held damping torque is a constant push. The JointState copy answers the last
        state again (its stamp)."""
        if not self.configured or self.last_stamp < 0:
            return
        u = np.zeros(len(self.joints))
        cmd = ros_io.make_joint_state(self.last_stamp, self.joints, effort=u)
        try:
            for k in range(_FINAL_SENDS):
                if k:
                    time.sleep(self.dt)
                self.pub_group.publish(Float64MultiArray(data=u.tolist()))
                self.pub_cmd.publish(cmd)
            acked = all([pub.wait_for_all_acked(Duration(seconds=_FINAL_ACK_S))
                         for pub in (self.pub_group, self.pub_cmd)])
        except Exception as exc:  # noqa: BLE001 - report, never mask the shutdown
            self.get_logger().error(f"could not send the final safe command ({why}): {exc}")
            return
        self.last_command = cmd
        self.get_logger().info(
            f"{why}: zero torque sent {_FINAL_SENDS}x on {ros_io.GROUP_COMMAND_TOPIC} "
            f"({self.pub_group.get_subscription_count()} readers) and {ros_io.COMMAND_TOPIC} "
            f"({self.pub_cmd.get_subscription_count()}), "
            + ("acknowledged" if acked else "acknowledgement pending"))

    def reset_memory(self, why: str) -> None:
        self.ctl.reset()
        if self.delay is not None:
            self.delay.reset()
        self.events["memory_resets"] += 1
        self.get_logger().info(f"controller memory reset ({why})")

    # ------------------------------------------------------------ run-time parameters
    def on_set_parameters(self, params):
        try:
            values = ros_io.parameter_changes(params, NODE_PARAMS, self.p)
            core = resolve(CONTROLLER_PARAMS, {k: values[k] for k in _CORE})
            configs = (getattr(law_configs(core), self.ctl.name), safety_config(core),
                       observer_config(core))
        except ParameterError as exc:
            return ros_io.result(False, str(exc))
        self.p = values
        self.pending = configs
        return ros_io.result(True)

    # ------------------------------------------------------------ reporting
    def _reject(self, cause: str, detail: str) -> None:
        n = self.rejected.get(cause, 0)
        self.rejected[cause] = n + 1
        if n == 0:
            self.get_logger().warn(f"rejected ({cause}): {detail} (further ones are counted)")

    def mode(self) -> str:
        if not self.configured:
            return "unconfigured"
        if self.estop:
            return "e-stop"
        if self.fault is not None:
            return "fault"
        if not self.active:
            return "inactive"
        if not self.enabled:
            return "disabled"
        if self.stale:
            return "stale states"
        if self.reference_lost:
            return "no reference"
        return "running" if self.listening else "waiting for reference"

    def stats(self) -> dict[str, object]:
        n = min(self.steps, len(self.compute_ns))
        us = self.compute_ns[:n] / 1e3
        out: dict[str, object] = {"controller_type": self.ctl.name, "mode": self.mode(),
                                  "steps": self.steps, "safe_torque_steps": self.safe_steps,
                                  "deadline_misses": self.deadline_misses,
                                  "skipped_states": self.skipped_states,
                                  "rejected": dict(self.rejected), **self.events,
                                  "limits": self.ctl.safety.count_table()}
        if self.realtime_applied:
            out["realtime"] = dict(self.realtime_applied)
        if self.ctl.predictor is not None:
            out["predicted_delay_steps"] = {
                (f"{i + 1}" if i + 1 < len(self.delay_counts) else f">={i + 1}"): int(n)
                for i, n in enumerate(self.delay_counts) if n}
        if self.fault is not None:
            out["fault"] = self.fault
        if n:
            p50, p99 = np.percentile(us, [50, 99])       # one sort, not two (1 Hz, in the loop's thread)
            out.update(compute_us_median=round(float(p50), 1), compute_us_p99=round(float(p99), 1),
                       compute_us_max=round(float(us.max()), 1))
        return out

    def publish_diagnostics(self) -> None:
        self._count_group_recorders()
        mode = self.mode()
        level = ("error" if mode in ("e-stop", "stale states", "fault", "no reference") else
                 "warn" if self.rejected or mode in ("disabled", "inactive") else "ok")
        self.pub_diag.publish(ros_io.diagnostics(self.get_clock().now().nanoseconds,
                                                 "exo_controller: loop", ros_io.LEVELS[level],
                                                 mode, self.stats()))

    def close(self) -> None:
        """On every exit: the final safe command, then the statistics."""
        self.active = False
        self.send_final("stopping")
        self.get_logger().info(f"stats: {self.stats()}")


def main(args: list[str] | None = None) -> None:
    raise SystemExit(ros_io.run_node(ControllerNode, args, NODE_PARAMS, __doc__))


if __name__ == "__main__":
    main()
