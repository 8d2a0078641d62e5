"""``exo_plant_sim``: the simulated 2-DOF leg as a ROS 2 node.

Lockstep (default): the plant owns time. It publishes state k on ``/joint_states`` (and
``/clock`` = kT every ``clock_period``, 10 ms by default), waits for the effort command stamped
kT, applies it over one period and publishes k+1. Real time: it steps on a 1 kHz wall timer, and at each tick takes the newest
command for the next period (zero-order hold; a command answering state k acts from tick k+1
on: the one-sample delay of hardware), counting missed periods and state→command latency. ros2_control: it behaves on the
wire like a ros2_control robot (controller_manager with joint_state_broadcaster and
effort_controllers/JointGroupEffortController): every update (1/dt on the wall clock) it
publishes all the robot's joints on ``/joint_states`` stamped with the wall clock, and applies
the last ``std_msgs/Float64MultiArray`` received on ``/effort_controller/commands``, forever;
no ``/clock``. After ``duration`` it stops and the process exits 0.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import qos_profile_system_default
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.errors import ExoError, InputError, ParameterError, SimulationError
from exo_afoftsmc.base.realtime import apply as apply_realtime, realtime_config
from exo_plant_sim.config import (PLANT_NODE_PARAMS, PLANT_PARAMS, initial_state, make_plant,
                                  plant_config)
from exo_plant_sim.plant import Plant
from exo_plant_sim.ros2_control import (WRONG_SIZE, AgeStats, GroupCommand, Rejection,
                                        RobotJoints, periods_due)

NODE_PARAMS = PLANT_NODE_PARAMS
_READ_ONLY = tuple(s.name for s in NODE_PARAMS)

#: rclcpp::SystemDefaultsQoS(), which joint_state_broadcaster and forward_command_controller
#: use: the middleware's defaults (Fast DDS: reliable transient-local writers of depth 1,
#: best-effort volatile readers).
ROBOT_QOS = qos_profile_system_default


#: The node name the ROS graph gives an endpoint whose node has left it.
_UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


class PlantSimNode(Node):
    prog = "exo_plant_sim"

    def __init__(self) -> None:
        super().__init__("exo_plant_sim")
        p = ros_io.declare_parameters(self, NODE_PARAMS, read_only=_READ_ONLY)
        self.p = p
        self.plant_params = {k: p[k] for k in (s.name for s in PLANT_PARAMS)}
        plant_config(self.plant_params)
        self.realtime_options = realtime_config(p)
        self.dt = p["dt"]
        self.dt_ns = ros_io.step_to_ns(1, self.dt)
        self._clock_every = max(1, round(p["clock_period"] / self.dt))
        self.steps = int(round(p["duration"] / self.dt))
        self._progress_every = max(1, int(round(1.0 / self.dt)))
        self.joints = list(p["joint_names"])
        self.cmd_map = ros_io.JointMap(self.joints, ros_io.COMMAND_TOPIC)
        self.robot = p["time_mode"] == "ros2_control"
        if self.robot:
            self._init_robot()
        self.done = Future()
        self.exit_code = 0
        self.plant: Plant | None = None
        self.running = False
        self.k = 0
        self.command = np.zeros(2)
        self.command_k = -1
        self.latched = np.zeros(2)
        self.latched_k = -1
        self.rejected: dict[str, int] = {}
        self.resends = 0
        self.missed_periods = 0
        self.latency_ns = np.zeros(0 if self.robot else self.steps, dtype=np.int64)
        self.latency_n = 0
        self._publish_wall_ns = 0
        self._last_publish_wall = time.monotonic()
        self._step_resends = 0

        self.pub_diag = self.create_publisher(ros_io.DiagnosticArray, ros_io.DIAGNOSTICS_TOPIC,
                                              ros_io.DIAGNOSTICS_QOS)
        self.pub_clock = None
        if self.robot:
            self.pub_state = self.create_publisher(JointState, ros_io.STATE_TOPIC, ROBOT_QOS)
            self.create_subscription(Float64MultiArray, ros_io.GROUP_COMMAND_TOPIC,
                                     self.on_group_command, ROBOT_QOS)
        else:
            self.pub_state = self.create_publisher(JointState, ros_io.STATE_TOPIC, ros_io.LOOP_QOS)
            self.pub_clock = self.create_publisher(Clock, ros_io.CLOCK_TOPIC, ros_io.LOOP_QOS)
            self.create_subscription(JointState, ros_io.COMMAND_TOPIC, self.on_command,
                                     ros_io.LOOP_QOS)
        if p["start_on_reference"]:
            self.create_subscription(JointTrajectory, ros_io.REFERENCE_TOPIC, self.on_reference,
                                     ros_io.LATCHED_QOS)
        else:
            self._init_plant(None)
        from std_srvs.srv import Trigger
        self.create_service(Trigger, "~/start", self.on_start)
        self._start_requested = p["autostart"]
        self._start_timer = self.create_timer(0.02, self.try_start, clock=ros_io.steady_clock())
        self.create_timer(1.0, self.publish_diagnostics, clock=ros_io.steady_clock())
        self.get_logger().info(self._ready_text())

    def _init_robot(self) -> None:
        """The ros2_control mode's joint layout, command buffer and statistics."""
        if self.get_parameter("use_sim_time").value:
            raise ParameterError("use_sim_time", "false with time_mode = ros2_control (the "
                                 "robot's clock is the wall clock; nothing publishes /clock)", True)
        p = self.p
        self.robot_joints = RobotJoints(self.joints, p["ros2_control.joints"],
                                        p["ros2_control.command_joints"])
        self.group = GroupCommand(self.robot_joints,
                                  round(p["ros2_control.command_timeout"] * 1e9))
        self.ages = AgeStats()
        self.updates = 0
        self.written = np.zeros(2)
        self.written_source = "none (no command yet)"

    def _ready_text(self) -> str:
        p = self.p
        if not self.robot:
            return (f"plant ready: {p['time_mode']}, {self.steps} steps of {self.dt} s, "
                    f"joints {self.joints}")
        timeout = p["ros2_control.command_timeout"]
        return (f"robot ready (ros2_control): update_rate {1.0 / self.dt:g} Hz for "
                f"{p['duration']:g} s, {ros_io.STATE_TOPIC} joints {self.robot_joints.robot_joints}, "
                f"{ros_io.GROUP_COMMAND_TOPIC} joints {self.robot_joints.command_joints}, "
                f"command_timeout {f'{timeout:g} s' if timeout > 0 else 'off'}")

    # ------------------------------------------------------------ start
    def _init_plant(self, reference_x0: np.ndarray | None) -> None:
        self.plant = make_plant(self.plant_params, initial_state(self.plant_params, reference_x0))

    def on_reference(self, msg: JointTrajectory) -> None:
        """x0 from the reference's first point (its positions and velocities), whatever
        its stamps say."""
        if self.plant is not None:
            return
        try:
            _, q, dq, _ = ros_io.trajectory_to_arrays(msg, self.joints)
        except ExoError as exc:
            self.get_logger().error(f"cannot take the initial state from the reference: {exc}")
            return
        self._init_plant(np.concatenate([q[0], dq[0]]))

    def on_start(self, request, response):
        self._start_requested = True
        response.success = True
        response.message = "start requested"
        return response

    def _live_subscribers(self, publisher) -> int:
        """Matched subscriptions of nodes that are there: the reader of a node that has just
        gone (the previous run's controller, in the same domain) can stay matched for a while
        after its node's name has left the graph; it must not start the run."""
        named = sum(info.node_name != _UNKNOWN_NODE
                    for info in self.get_subscriptions_info_by_topic(publisher.topic_name))
        return min(named, publisher.get_subscription_count())

    def try_start(self) -> None:
        if self.running or self.plant is None or not self._start_requested:
            return
        if self._live_subscribers(self.pub_state) < self.p["min_subscribers"]:
            return
        if (self.pub_clock is not None
                and self._live_subscribers(self.pub_clock) < self.p["clock_subscribers"]):
            return
        self._start_timer.cancel()
        self.running = True
        applied, warnings = apply_realtime(self.realtime_options)
        for warning in warnings:
            self.get_logger().warn(warning)
        self.get_logger().info(f"starting at x0 = {np.round(self.plant.x, 6).tolist()}"
                               + (f", real-time options: {applied}" if applied else ""))
        if self.robot:
            self._t0 = time.monotonic_ns()
            self.robot_update()
            self.create_timer(self.dt, self.robot_update, clock=ros_io.steady_clock())
            return
        self.publish_state()
        if self.p["time_mode"] == "lockstep":
            self.create_timer(min(self.p["resend_period"], 0.25), self.lockstep_watchdog, clock=ros_io.steady_clock())
        else:
            self._t0 = time.monotonic_ns()
            self.create_timer(self.dt, self.realtime_tick)

    # ------------------------------------------------------------ stepping
    def publish_state(self) -> None:
        if self.k % self._clock_every == 0:
            self.pub_clock.publish(Clock(clock=ros_io.ns_to_stamp(self.k * self.dt_ns)))
        self.pub_state.publish(self._state_msg())
        self._publish_wall_ns = time.monotonic_ns()
        self._last_publish_wall = time.monotonic()
        self._step_resends = 0

    def _state_msg(self) -> JointState:
        x = self.plant.x
        return ros_io.make_joint_state(self.k * self.dt_ns, self.joints, x[:2], x[2:],
                                       self.plant.applied)

    def on_command(self, msg: JointState) -> None:
        """Lockstep: only the answer to the pending state advances the plant. Real time: the
        newest command answering any state up to now is held (zero-order hold); one stamped
        like the held one (a re-sent or final safe command for the same state) replaces it."""
        if not self.running:
            return
        stamp = ros_io.stamp_to_ns(msg.header.stamp)
        want = self.k * self.dt_ns
        lockstep = self.p["time_mode"] == "lockstep"
        held = self.command_k * self.dt_ns
        too_old = stamp < want if lockstep else stamp < held
        if stamp > want or too_old:
            self._reject("future stamp" if stamp > want else "stale stamp",
                         f"command stamped {stamp} ns while at {want} ns")
            return
        try:
            u = ros_io.joint_state_efforts(msg, self.cmd_map)
        except InputError as exc:
            self._reject("bad command", str(exc))
            u = self.safe_torque()
        first_answer = lockstep or stamp != held
        if stamp == want and first_answer and self.latency_n < len(self.latency_ns):
            self.latency_ns[self.latency_n] = time.monotonic_ns() - self._publish_wall_ns
            self.latency_n += 1
        if lockstep:
            self.advance(u)
        else:
            self.command, self.command_k = u, stamp // self.dt_ns

    def _integrate(self, u: np.ndarray) -> bool:
        """One period; False (and the run ended with the error) if the simulation diverged."""
        try:
            self.plant.step(u)
        except SimulationError as exc:
            self.finish(1, f"{exc}; stopping")
            return False
        self.k += 1
        if self.k % self._progress_every == 0:
            self.get_logger().info(f"progress: {self.k * self.dt:.3f} s of {self.steps * self.dt:.3f} s")
        return True

    def advance(self, u: np.ndarray) -> None:
        if not self._integrate(u):
            return
        if self.k >= self.steps:
            self.finish(0, f"finished {self.steps} steps ({self.steps * self.dt:.3f} s simulated)")
        else:
            self.publish_state()

    def realtime_tick(self) -> None:
        """Advance the plant to the wall clock under the command latched at the previous tick,
        publish the state, then latch the newest command for the next period.

        As on hardware (and in the ros2_control mode) a command computed from state k, which
        arrives during period k, acts from tick k+1 on: x(k+1) = F(x(k), u(k−1)), one sample of
        delay at least. A tick that comes late integrates every period it missed with the
        latched command, as the physical leg would under the command its drive holds; only the
        newest state is published, the others are counted as missed periods."""
        if not self.running:
            return
        due = (time.monotonic_ns() - self._t0) // self.dt_ns
        behind = int(due) - self.k
        if behind < 1:
            return
        self.missed_periods += behind - 1
        stale = self.latched_k < self.k - int(self.p["command_timeout"] / self.dt)
        u = self.safe_torque() if stale else self.latched
        for _ in range(min(behind, self.steps - self.k) - 1):
            if not self._integrate(u):
                return
        self.advance(u)
        self.latched, self.latched_k = self.command, self.command_k

    def safe_torque(self) -> np.ndarray:
        if self.p["safe_torque"] == "damping":
            return -np.asarray(self.p["safe_damping"]) * self.plant.x[2:]
        return np.zeros(2)

    def lockstep_watchdog(self) -> None:
        if not self.running:
            return
        waited = time.monotonic() - self._last_publish_wall
        if waited > self.p["lockstep_timeout"]:
            self.finish(1, f"no effort command for step {self.k} within "
                           f"lockstep_timeout = {self.p['lockstep_timeout']} s; stopping")
        elif waited > self.p["resend_period"] * (self._step_resends + 1):
            self._step_resends += 1
            self.resends += 1
            self.get_logger().warn(f"no command for step {self.k} after {waited:.2f} s: re-sending state")
            self.pub_state.publish(self._state_msg())

    # ------------------------------------------------------------ ros2_control
    def robot_update(self) -> None:
        """One controller_manager update, in its order: read (the leg integrated over the
        whole periods of wall time since the last update, under the torque written then:
        zero-order hold), joint_state_broadcaster publishes, the effort controller takes the
        newest command, write (it acts until the next update). A command received during a
        period thus acts from the next update on, as on the robot. The state is stamped with
        the update's time, taken before the read, as controller_manager does."""
        if not self.running:
            return
        now = time.monotonic_ns()
        due = periods_due(now, self._t0, self.dt_ns, self.k)
        if due < 1 and self.updates > 0:
            return
        stamp_ns = self.get_clock().now().nanoseconds
        self.missed_periods += max(due - 1, 0)
        for _ in range(min(due, self.steps - self.k)):
            if not self._integrate(self.written):
                return
        self.pub_state.publish(self._robot_state_msg(stamp_ns))
        self._write_command(now)
        self.updates += 1
        if self.k >= self.steps:
            self.finish(0, f"finished {self.steps * self.dt:.3f} s of wall time "
                           f"({self.updates} updates, {self.missed_periods} missed periods)")

    def _robot_state_msg(self, stamp_ns: int) -> JointState:
        """joint_state_broadcaster's message: every robot joint, stamped ``stamp_ns``."""
        position, velocity, effort = self.robot_joints.state_arrays(self.plant.x,
                                                                    self.plant.applied)
        return ros_io.make_joint_state(stamp_ns, self.robot_joints.robot_joints, position,
                                       velocity, effort)

    def _write_command(self, now_ns: int) -> None:
        """The torque the actuators hold until the next update: the newest accepted command,
        zero before any, the safe torque while the robot-side watchdog has expired."""
        watch = self.group.watch(now_ns)
        age = self.group.age_ns(now_ns)
        if age is not None:
            self.ages.add(age)
        if watch.started:
            self.get_logger().warn(
                f"no command for {age * 1e-9:.3f} s (ros2_control.command_timeout = "
                f"{self.p['ros2_control.command_timeout']} s): applying the safe torque "
                f"({self.p['safe_torque']})")
        elif watch.ended:
            self.get_logger().info("commands are back: applying them again")
        if watch.expired:
            self.written, self.written_source = self.safe_torque(), "safe torque (command timeout)"
        elif self.group.value is not None:
            self.written, self.written_source = self.group.torque(), "command"

    def on_group_command(self, msg: Float64MultiArray) -> None:
        """forward_command_controller's subscription: keep the command for the next update
        (or refuse it, see :class:`~exo_plant_sim.ros2_control.GroupCommand`)."""
        rejection = self.group.receive(msg.data, time.monotonic_ns(), active=self.running)
        if rejection is not None:
            self._log_rejection(rejection)

    def _log_rejection(self, rejection: Rejection) -> None:
        if rejection.cause == WRONG_SIZE:
            self.get_logger().error(rejection.detail, throttle_duration_sec=1.0)
        elif self.group.rejected[rejection.cause] == 1:
            self.get_logger().warn(f"{rejection.detail} (further ones are counted)")

    def _reject(self, cause: str, detail: str) -> None:
        n = self.rejected.get(cause, 0)
        self.rejected[cause] = n + 1
        if n == 0:
            self.get_logger().warn(f"rejected {cause}: {detail} (further ones are counted)")

    # ------------------------------------------------------------ reporting
    def stats(self) -> dict[str, object]:
        lat = self.latency_ns[:self.latency_n] / 1e3
        out: dict[str, object] = {
            "time_mode": self.p["time_mode"], "step": self.k, "steps": self.steps,
            "saturation_count": self.plant.saturation_count.tolist() if self.plant else [0, 0],
            "joint_limit_count": self.plant.limit_count.tolist() if self.plant else [0, 0],
            "resends": self.resends, "missed_periods": self.missed_periods,
            "rejected": dict(self.group.rejected if self.robot else self.rejected),
        }
        if lat.size:
            out.update(latency_us_p50=round(float(np.percentile(lat, 50)), 1),
                       latency_us_p99=round(float(np.percentile(lat, 99)), 1),
                       latency_us_max=round(float(lat.max()), 1))
        if self.robot:
            out.update(self._robot_stats())
        return out

    def _robot_stats(self) -> dict[str, object]:
        """updates, commands, the held command (our joint order, before saturation) and the
        age of the command each update applied (since it arrived; updates with a command)."""
        return {"updates": self.updates, "commands_received": self.group.received,
                "held_command": self.written.tolist(), "held_command_source": self.written_source,
                "command_timeouts": self.group.timeouts, **self.ages.summary()}

    def _stamp_ns(self) -> int:
        return self.get_clock().now().nanoseconds if self.robot else self.k * self.dt_ns

    def publish_diagnostics(self, level: bytes = ros_io.LEVELS["ok"], message: str = "") -> None:
        stats = self.stats()
        if not message:
            message = "running" if self.running else "waiting to start"
        self.pub_diag.publish(ros_io.diagnostics(self._stamp_ns(), "exo_plant_sim: loop",
                                                 level, message, stats))

    def finish(self, code: int, message: str) -> None:
        self.running = False
        self.exit_code = code
        log = self.get_logger().info if code == 0 else self.get_logger().error
        log(message)
        stats = self.stats()
        self.get_logger().info(f"stats: {stats}")
        self.publish_diagnostics(ros_io.LEVELS["ok" if code == 0 else "error"], message)
        for pub in (self.pub_state, self.pub_clock, self.pub_diag):
            if pub is not None:
                pub.wait_for_all_acked(Duration(seconds=2.0))
        if not self.done.done():
            self.done.set_result(code)

    def close(self) -> None:
        """On SIGINT/SIGTERM before the end: log the stats line all the same."""
        if self.running:
            self.running = False
            self.get_logger().info(f"stopped at step {self.k} of {self.steps}")
            self.get_logger().info(f"stats: {self.stats()}")


def main(args: list[str] | None = None) -> None:
    raise SystemExit(ros_io.run_node(PlantSimNode, args, NODE_PARAMS, __doc__))


if __name__ == "__main__":
    main()
