"""``exo_reference``: publishes the gait as a latched trajectory_msgs/JointTrajectory
(positions, velocities, accelerations — what joint_trajectory_controller takes), whole or as
rolling windows ahead of the clock, and the sampled reference as JointState for plots.

Stamps follow joint_trajectory_controller: ``time_from_start`` is relative to
``header.stamp``, and stamp 0 means "start on receipt". The whole trajectory (``window`` = 0)
is stamped 0, so it starts with the first state the controller answers, whatever the robot's
time base. Rolling windows are stamped in this node's clock: the gait starts when the node
starts, and each window's stamp is that start plus the window's offset in the gait.

With ``session.enabled`` the node runs a therapy session (:mod:`exo_reference.session`): it
stands, walks on ``~/start`` (std_srvs/Trigger), stops on ``~/stop``, takes live changes of
``gait.cadence_scale``, ``gait.rom_scale`` and ``gait.step_height_scale``, and goes to standing
with the reference frozen on the e-stop (``/exo/estop``) or when the controller reports one of
``session.stop_on`` on ``/diagnostics``; then only ``~/start`` walks again. Each mode change is
published on the latched ``/exo_reference/mode`` (diagnostic_msgs/DiagnosticArray: stamp = the
transition, message = the mode). Points lie on a fixed grid of ``point_spacing``, so a point
has the same time and values whichever window carries it, and a scripted session publishes the
same points in every run; a command re-publishes from the present.
"""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.errors import ParameterError
from exo_reference.config import REFERENCE_NODE_PARAMS, reference_source
from exo_reference.session import Session, Transition
from exo_reference.trajectory import sample_points

#: Parameters a session changes while running, and the session factor each sets.
LIVE = {"gait.cadence_scale": "cadence", "gait.rom_scale": "rom",
        "gait.step_height_scale": "step_height"}
#: How often the node checks for a mode change to announce [s].
MODE_PERIOD = 0.01
_CONTROLLER_STATUS = "exo_controller: loop"


class ReferenceNode(Node):
    prog = "exo_reference"

    def __init__(self) -> None:
        super().__init__("exo_reference")
        p = ros_io.declare_parameters(self, REFERENCE_NODE_PARAMS,
                                      read_only=[s.name for s in REFERENCE_NODE_PARAMS
                                                 if s.name not in LIVE])
        self.p = p
        if p["session.enabled"] and p["window"] <= 0.0:
            raise ParameterError("window", "> 0 with session.enabled (rolling windows carry "
                                 "the session's commands to the controller)", p["window"])
        self.gait = reference_source(p)
        self.session = self.gait if isinstance(self.gait, Session) else None
        self.joints = list(p["joint_names"])
        self.pub_traj = self.create_publisher(JointTrajectory, ros_io.REFERENCE_TOPIC,
                                              ros_io.LATCHED_QOS)
        self.pub_sample = self.create_publisher(JointState, ros_io.SAMPLED_REFERENCE_TOPIC,
                                                ros_io.LOOP_QOS)
        self.window_end = 0.0
        self.start_ns = self.get_clock().now().nanoseconds
        if self.session is not None:
            self._start_session()
        elif p["window"] > 0.0:
            self.publish_window(0.0)
            self.create_timer(p["window"] / 4.0, self.on_window_timer)
        else:
            self.publish_window(0.0, p["duration"])
        if p["sample_rate"] > 0.0:
            self.create_timer(1.0 / p["sample_rate"], self.publish_sample)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        base = self.gait.gait if self.session is not None else self.gait
        self.get_logger().info(
            f"reference: period {base.period:.4f} s, fit rms {base.fit_rms.round(5).tolist()} rad, "
            + ("session" if self.session is not None else
               "whole trajectory" if p["window"] == 0 else f"rolling windows of {p['window']} s"))
        for line in base.conventions:
            self.get_logger().info(f"gait {p['gait.source']}: {line}")

    def gait_time(self) -> float:
        """Seconds since the gait started."""
        return (self.get_clock().now().nanoseconds - self.start_ns) * 1e-9

    # ------------------------------------------------------------ the periodic gait
    def publish_window(self, t0: float, length: float | None = None) -> None:
        """The gait from t0 to t0 + length [s of gait time]; a whole trajectory is stamped 0
        (start on receipt), a rolling window start + t0."""
        whole = length is not None
        length = self.p["window"] if length is None else length
        times, q, dq, ddq = sample_points(self.gait, t0, t0 + length, self.p["point_spacing"])
        stamp = 0 if whole else self.start_ns + round(t0 * 1e9)
        self.pub_traj.publish(ros_io.make_trajectory(self.joints, times - t0, q, dq, ddq, stamp))
        self.window_end = float(times[-1])

    def on_window_timer(self) -> None:
        t = self.gait_time()
        if self.window_end - t < self.p["window"] / 2.0:
            spacing = self.p["point_spacing"]
            self.publish_window(max(0.0, round(t / spacing) * spacing))

    def publish_sample(self) -> None:
        ns = self.get_clock().now().nanoseconds
        q, dq, ddq = self.gait.evaluate([(ns - self.start_ns) * 1e-9])
        self.pub_sample.publish(ros_io.make_joint_state(ns, self.joints, q[0], dq[0], ddq[0]))

    # ------------------------------------------------------------ the session
    def _start_session(self) -> None:
        spacing = self.p["point_spacing"]
        self.spacing_ns = round(spacing * 1e9)
        self.window_points = int(math.ceil(self.p["window"] / spacing - 1e-9)) + 1
        self.half_points = max(1, round(self.p["window"] / 2.0 / spacing))
        self.next_window = 0
        self.announced: set[tuple[float, str]] = set()
        self.estop_active = False
        self.controller_fault: str | None = None
        self.pub_mode = self.create_publisher(DiagnosticArray, ros_io.MODE_TOPIC, ros_io.MODE_QOS)
        self.create_service(Trigger, "~/start", self.on_start)
        self.create_service(Trigger, "~/stop", self.on_stop)
        self.create_subscription(Bool, ros_io.ESTOP_TOPIC, self.on_estop, ros_io.LATCHED_QOS)
        self.create_subscription(DiagnosticArray, ros_io.DIAGNOSTICS_TOPIC, self.on_diagnostics,
                                 ros_io.DIAGNOSTICS_QOS)
        self.on_session_timer()
        self.create_timer(min(MODE_PERIOD, self.p["window"] / 8.0), self.on_session_timer)
        script = self.session.config.script
        self.get_logger().info("session: " + ("script " + "; ".join(map(str, script)) if script
                                              else "standing; call ~/start to walk"))

    def publish_grid(self, first: int) -> None:
        """The session's points first, first + 1, ... (grid indices of point_spacing): the same
        index always gives the same time and values, whichever window carries it."""
        index = first + np.arange(self.window_points)
        q, dq, ddq = self.session.evaluate(index * self.p["point_spacing"])
        rel = (index - first) * self.p["point_spacing"]
        self.pub_traj.publish(ros_io.make_trajectory(
            self.joints, rel, q, dq, ddq, self.start_ns + first * self.spacing_ns))

    def on_session_timer(self) -> None:
        """Window n (from point n * window/2) goes out once it starts: the newest window, all
        a late subscriber gets, always covers the present, and the one before still reaches
        window/2 ahead."""
        t = self.gait_time()
        spacing = self.p["point_spacing"]
        while self.next_window * self.half_points * spacing <= t + 1e-9:
            self.publish_grid(self.next_window * self.half_points)
            self.next_window += 1
        self.announce(t)

    def announce(self, t: float) -> None:
        """Publish every transition up to gait time t not published yet, in order."""
        for tr in self.session.transitions:
            key = (tr.t, tr.mode)
            if tr.t > t or key in self.announced:
                continue
            self.announced.add(key)
            self.pub_mode.publish(self._mode_message(tr))
            text = f"mode {tr.previous or '-'} -> {tr.mode} at t = {tr.t:.3f} s ({tr.reason})"
            if tr.forced:
                self.get_logger().warn(text)
            else:
                self.get_logger().info(text)

    def _mode_message(self, tr: Transition) -> DiagnosticArray:
        values = {"mode": tr.mode, "previous": tr.previous, "reason": tr.reason,
                  "gait_time": repr(tr.t), "cadence": repr(tr.cadence), "rom": repr(tr.rom),
                  "step_height": repr(tr.step_height)}
        level = ros_io.LEVELS["warn" if tr.forced else "ok"]
        return ros_io.diagnostics(self.start_ns + round(tr.t * 1e9), ros_io.SESSION_STATUS,
                                  level, tr.mode, values)

    def command(self, commands: list[tuple[str, float | None]], reason: str = "") -> list:
        """Pass commands to the session now; on success re-publish from when they act."""
        now = self.gait_time()
        decisions = self.session.request_all(commands, now, reason)
        if all(d.accepted for d in decisions):
            self.publish_grid(max(0, int(math.floor(now / self.p["point_spacing"] + 1e-9))))
            self.announce(now)
        for d in decisions:
            if d.accepted:
                self.get_logger().info(f"{d.command}: accepted: {d.reason}")
            else:
                self.get_logger().warn(f"{d.command}: refused: {d.reason}")
        return decisions

    def _refusal(self) -> str:
        if self.estop_active:
            return "the e-stop is active (/exo/estop): clear it first"
        if self.controller_fault is not None:
            return (f"the controller reports '{self.controller_fault}' on /diagnostics: clear it "
                    "first (e.g. its ~/enable)")
        return ""

    def on_start(self, request, response):
        refusal = self._refusal()
        if refusal:
            response.success, response.message = False, refusal
            self.get_logger().warn(f"start: refused: {refusal}")
            return response
        decision = self.command([("start", None)])[0]
        response.success, response.message = decision.accepted, decision.reason
        return response

    def on_stop(self, request, response):
        decision = self.command([("stop", None)])[0]
        response.success, response.message = decision.accepted, decision.reason
        return response

    def on_estop(self, msg: Bool) -> None:
        active = bool(msg.data)
        if active and not self.estop_active:
            self.command([("estop", None)], "e-stop (/exo/estop)")
        elif self.estop_active and not active:
            self.get_logger().warn("e-stop cleared: standing; call ~/start to walk again")
        self.estop_active = active

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name != _CONTROLLER_STATUS:
                continue
            fault = status.message if status.message in self.p["session.stop_on"] else None
            if fault is not None and self.controller_fault is None:
                self.command([("estop", None)], f"controller fault: {fault}")
            elif fault is None and self.controller_fault is not None:
                self.get_logger().warn(f"the controller reports '{status.message}' again; "
                                       "call ~/start to walk again")
            self.controller_fault = fault

    def on_set_parameters(self, params):
        live = [p for p in params if p.name in LIVE]
        if not live:
            return ros_io.result(True)
        try:
            values = ros_io.parameter_changes(live, REFERENCE_NODE_PARAMS, self.p)
        except ParameterError as exc:
            return ros_io.result(False, str(exc))
        if self.session is None:
            return ros_io.result(False, f"{live[0].name} changes while running only in a "
                                 "session (session.enabled: true)")
        decisions = self.command([(LIVE[p.name], values[p.name]) for p in live],
                                 f"{', '.join(p.name for p in live)} set")
        refused = [f"{p.name}: {d.reason}" for p, d in zip(live, decisions) if not d.accepted]
        if refused:
            return ros_io.result(False, "; ".join(refused))
        self.p = values
        return ros_io.result(True)


def main(args: list[str] | None = None) -> None:
    raise SystemExit(ros_io.run_node(ReferenceNode, args, REFERENCE_NODE_PARAMS, __doc__))


if __name__ == "__main__":
    main()
