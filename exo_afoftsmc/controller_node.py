"""``exo_controller``: the 1 kHz sliding-mode controller as a ROS 2 node.

Per state on ``/joint_states`` it samples the reference trajectory at the state's stamp,
calls the law and its safety filter once (``u = controller.step(x, ref)``) and publishes the
torques as a JointState effort command (stamp = the state's), as std_msgs/Float64MultiArray on
``/effort_controller/commands`` (ros2_control JointGroupEffortController), and its internals
on ``/exo_controller/internals`` (a JointState whose names label each signal).

Safety: ``~/enable`` (std_srvs/SetBool) and the latched e-stop topic ``/exo/estop``
(std_msgs/Bool) force the safe torque; in real time a state older than ``state_timeout`` does
too. Bad messages are rejected (counted per cause, logged once per cause) and answered with
the safe torque; they never reach the law.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc import ros_io
from exo_afoftsmc.controller_config import (CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS,
                                            build_controller, law_configs, safety_config)
from exo_afoftsmc.errors import ExoError, InputError, ParameterError
from exo_afoftsmc.param_spec import resolve
from exo_reference.trajectory import TrajectorySampler

NODE_PARAMS = CONTROLLER_NODE_PARAMS
#: what cannot change while running (the law's structure); gains and limits can.
_READ_ONLY = ("controller_type", "joint_names", "dt", "trigger", "publish_internals", "recorders",
              "afoftsmc.memory", "afoftsmc.lambda", "start_enabled") + tuple(
    s.name for s in CONTROLLER_PARAMS if s.name.startswith("model."))
_CORE = tuple(s.name for s in CONTROLLER_PARAMS)


class ControllerNode(Node):
    prog = "exo_controller"

    def __init__(self) -> None:
        super().__init__("exo_controller")
        self.p = ros_io.declare_parameters(self, NODE_PARAMS, read_only=_READ_ONLY)
        self.ctl = build_controller({k: self.p[k] for k in _CORE})
        self.dt = self.p["dt"]
        self.joints = list(self.p["joint_names"])
        self.realtime = not self.get_parameter("use_sim_time").value
        self.state_map = ros_io.JointMap(self.joints, ros_io.STATE_TOPIC)
        self.sampler: TrajectorySampler | None = None
        self.pending = None
        self.enabled = self.p["start_enabled"]
        self.estop = False
        self.stale = False
        self.last_stamp = -1
        self.last_x = np.zeros(4)
        self.last_state_wall = time.monotonic()
        self.last_command: JointState | None = None
        self.steps = 0
        self.safe_steps = 0
        self.rejected: dict[str, int] = {}
        self.events: dict[str, int] = {"time_resets": 0, "memory_resets": 0}
        self.compute_ns = np.zeros(4096, dtype=np.int64)
        self.deadline_misses = 0
        self.latest_state: JointState | None = None
        self.signal_names = [f"{g}/{j}" for g in ("q_d", "dq_d") + tuple(self.ctl.signal_groups)
                             for j in self.joints]
        self._signal_values = np.zeros(len(self.signal_names))

        self.pub_cmd = self.create_publisher(JointState, ros_io.COMMAND_TOPIC, ros_io.LOOP_QOS)
        self.pub_group = self.create_publisher(Float64MultiArray, ros_io.GROUP_COMMAND_TOPIC,
                                               ros_io.LOOP_QOS)
        self.pub_internals = self.create_publisher(JointState, ros_io.INTERNALS_TOPIC, ros_io.LOOP_QOS)
        self.pub_diag = self.create_publisher(ros_io.DiagnosticArray, ros_io.DIAGNOSTICS_TOPIC,
                                              ros_io.DIAGNOSTICS_QOS)
        self.create_subscription(JointTrajectory, ros_io.REFERENCE_TOPIC, self.on_reference,
                                 ros_io.LATCHED_QOS)
        self.create_subscription(Bool, ros_io.ESTOP_TOPIC, self.on_estop, ros_io.LATCHED_QOS)
        self.create_service(SetBool, "~/enable", self.on_enable)
        self.state_sub = None
        self._ready_timer = self.create_timer(0.02, self.try_ready, clock=ros_io.steady_clock())
        if self.realtime:
            self.create_timer(self.dt, self.state_watchdog, clock=ros_io.steady_clock())
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f"{self.ctl.name} controller, joints {self.joints}, dt {self.dt} s, "
                               f"{'real time' if self.realtime else 'simulated time'}")

    # ------------------------------------------------------------ inputs
    def on_reference(self, msg: JointTrajectory) -> None:
        try:
            times, q, dq, ddq = ros_io.trajectory_to_arrays(msg, self.joints)
            if self.sampler is not None and times[0] > self.sampler.start:
                self.sampler.extend(times, q, dq, ddq)
                self.sampler.discard_before(self.last_stamp * 1e-9 - 1.0)
                return
            replaced = self.sampler is not None
            self.sampler = TrajectorySampler(times, q, dq, ddq, self.dt)
        except ExoError as exc:
            self._reject("bad trajectory", str(exc))
            return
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
        was = self.enabled
        self.enabled = bool(request.data)
        if self.enabled and not was:
            self.reset_memory("re-enabled")
        response.success = not (self.enabled and self.estop)
        response.message = ("enabled" if self.enabled else "disabled") + (
            " (e-stop active: safe torque until cleared)" if self.estop else "")
        self.get_logger().info(f"~/enable {request.data}: {response.message}")
        return response

    def try_ready(self) -> None:
        """Listen to states only once the reference is here and every output is matched,
        so the first state is answered and the answer is delivered (and recorded)."""
        r = self.p["recorders"]
        if (self.sampler is None or self.pub_cmd.get_subscription_count() < 1 + r
                or self.pub_group.get_subscription_count() < r
                or (self.p["publish_internals"] and self.pub_internals.get_subscription_count() < r)):
            return
        self._ready_timer.cancel()
        self.state_sub = self.create_subscription(JointState, ros_io.STATE_TOPIC, self.on_state,
                                                  ros_io.LOOP_QOS)
        if self.p["trigger"] == "timer":
            self.create_timer(self.dt, self.on_timer)
        self.get_logger().info("reference received and outputs matched: listening to states")

    # ------------------------------------------------------------ the step
    def on_state(self, msg: JointState) -> None:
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
        if stamp < self.last_stamp:
            if self.last_stamp - stamp < self.p["time_jump_threshold"] * 1e9:
                self._reject("out-of-order stamp", f"state stamped {stamp} ns after {self.last_stamp} ns")
                return
            self.events["time_resets"] += 1
            self.reset_memory(f"time jumped back from {self.last_stamp} to {stamp} ns")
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
        if not self.enabled or self.estop:
            self._send(stamp, self.ctl.safety.safe(x), safe=True)
            return
        try:
            ref = self.sampler.sample(stamp * 1e-9)
        except InputError as exc:
            self._reject("no reference", str(exc))
            self._send(stamp, self.ctl.safety.safe(x), safe=True)
            return
        if self.pending is not None:
            self.ctl.update_config(*self.pending)
            self.pending = None
            self.get_logger().info("new gains applied")
        u = self.ctl.step(x, ref)
        self._send(stamp, u)
        if self.p["publish_internals"]:
            vals = self._signal_values
            n = len(self.joints)
            vals[:n], vals[n:2 * n] = ref.q, ref.dq
            vals[2 * n:] = self.ctl.signals.ravel()
            self.pub_internals.publish(ros_io.make_joint_state(stamp, self.signal_names, position=vals))
        elapsed = time.perf_counter_ns() - t0
        self.compute_ns[self.steps % len(self.compute_ns)] = elapsed
        if elapsed > self.dt * 1e9:
            self.deadline_misses += 1
        self.steps += 1

    def _send(self, stamp: int, u: np.ndarray, safe: bool = False) -> None:
        cmd = ros_io.make_joint_state(stamp, self.joints, effort=u)
        self.pub_cmd.publish(cmd)
        self.pub_group.publish(Float64MultiArray(data=u.tolist()))
        self.last_command, self.last_stamp = cmd, stamp
        self.safe_steps += safe

    def state_watchdog(self) -> None:
        """Real time only: no state for ``state_timeout`` → safe torque, every period."""
        if self.state_sub is None or self.last_stamp < 0:
            return
        if time.monotonic() - self.last_state_wall <= self.p["state_timeout"]:
            return
        if not self.stale:
            self.stale = True
            self.get_logger().error(f"no joint state for {self.p['state_timeout']} s: safe torque")
        u = self.ctl.safety.safe(np.zeros(4))
        dt_ns = ros_io.step_to_ns(1, self.dt)
        waited = int((time.monotonic() - self.last_state_wall) * 1e9) // dt_ns
        stamp = self.last_stamp + max(waited - 1, 1) * dt_ns   # in the states' time base
        self.pub_group.publish(Float64MultiArray(data=u.tolist()))
        self.pub_cmd.publish(ros_io.make_joint_state(stamp, self.joints, effort=u))
        self.safe_steps += 1

    def reset_memory(self, why: str) -> None:
        self.ctl.reset()
        self.events["memory_resets"] += 1
        self.get_logger().info(f"controller memory reset ({why})")

    # ------------------------------------------------------------ run-time parameters
    def on_set_parameters(self, params):
        try:
            values = ros_io.parameter_changes(params, NODE_PARAMS, self.p)
            core = resolve(CONTROLLER_PARAMS, {k: values[k] for k in _CORE})
            configs = (getattr(law_configs(core), self.ctl.name), safety_config(core))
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
        if self.estop:
            return "e-stop"
        if not self.enabled:
            return "disabled"
        if self.stale:
            return "stale states"
        return "running" if self.state_sub is not None else "waiting for reference/plant"

    def stats(self) -> dict[str, object]:
        n = min(self.steps, len(self.compute_ns))
        us = self.compute_ns[:n] / 1e3
        out: dict[str, object] = {"controller_type": self.ctl.name, "mode": self.mode(),
                                  "steps": self.steps, "safe_torque_steps": self.safe_steps,
                                  "deadline_misses": self.deadline_misses,
                                  "rejected": dict(self.rejected), **self.events,
                                  "limits": self.ctl.safety.count_table()}
        if n:
            out.update(compute_us_median=round(float(np.median(us)), 1),
                       compute_us_p99=round(float(np.percentile(us, 99)), 1),
                       compute_us_max=round(float(us.max()), 1))
        return out

    def publish_diagnostics(self) -> None:
        mode = self.mode()
        level = ("error" if mode in ("e-stop", "stale states") else
                 "warn" if self.rejected or mode == "disabled" else "ok")
        self.pub_diag.publish(ros_io.diagnostics(self.get_clock().now().nanoseconds,
                                                 "exo_controller: loop", ros_io.LEVELS[level],
                                                 mode, self.stats()))

    def close(self) -> None:
        self.get_logger().info(f"stats: {self.stats()}")


def main(args: list[str] | None = None) -> None:
    raise SystemExit(ros_io.run_node(ControllerNode, args, NODE_PARAMS, __doc__))


if __name__ == "__main__":
    main()
