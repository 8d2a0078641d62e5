"""``exo_reference``: publishes the gait as a latched trajectory_msgs/JointTrajectory
(positions, velocities, accelerations — what joint_trajectory_controller takes), whole or as
rolling windows ahead of the clock, and the sampled reference as JointState for plots.

Stamps follow joint_trajectory_controller: ``time_from_start`` is relative to
``header.stamp``, and stamp 0 means "start on receipt". The whole trajectory (``window`` = 0)
is stamped 0, so it starts with the first state the controller answers, whatever the robot's
time base. Rolling windows are stamped in this node's clock: the gait starts when the node
starts, and each window's stamp is that start plus the window's offset in the gait."""
from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc import ros_io
from exo_reference.config import GAIT_PARAMS, REFERENCE_NODE_PARAMS, gait_config
from exo_reference.gait import GaitReference
from exo_reference.trajectory import sample_points


class ReferenceNode(Node):
    prog = "exo_reference"

    def __init__(self) -> None:
        super().__init__("exo_reference")
        p = ros_io.declare_parameters(self, REFERENCE_NODE_PARAMS,
                                      read_only=[s.name for s in REFERENCE_NODE_PARAMS])
        self.p = p
        self.gait = GaitReference(gait_config({s.name: p[s.name] for s in GAIT_PARAMS}))
        self.joints = list(p["joint_names"])
        self.pub_traj = self.create_publisher(JointTrajectory, ros_io.REFERENCE_TOPIC,
                                              ros_io.LATCHED_QOS)
        self.pub_sample = self.create_publisher(JointState, ros_io.SAMPLED_REFERENCE_TOPIC,
                                                ros_io.LOOP_QOS)
        self.window_end = 0.0
        self.start_ns = self.get_clock().now().nanoseconds
        if p["window"] > 0.0:
            self.publish_window(0.0)
            self.create_timer(p["window"] / 4.0, self.on_window_timer)
        else:
            self.publish_window(0.0, p["duration"])
        if p["sample_rate"] > 0.0:
            self.create_timer(1.0 / p["sample_rate"], self.publish_sample)
        self.get_logger().info(
            f"reference: period {self.gait.period:.4f} s, fit rms {self.gait.fit_rms.round(5).tolist()} rad, "
            + ("whole trajectory" if p["window"] == 0 else f"rolling windows of {p['window']} s"))
        for line in self.gait.conventions:
            self.get_logger().info(f"gait {p['gait.source']}: {line}")

    def gait_time(self) -> float:
        """Seconds since the gait started."""
        return (self.get_clock().now().nanoseconds - self.start_ns) * 1e-9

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


def main(args: list[str] | None = None) -> None:
    raise SystemExit(ros_io.run_node(ReferenceNode, args, REFERENCE_NODE_PARAMS, __doc__))


if __name__ == "__main__":
    main()
