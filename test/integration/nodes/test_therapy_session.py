"""The therapy session over real DDS: the reference node's services, live parameters, e-stop
and controller-fault handling in simulated time driven by the test, the trajectory windows it
publishes, and a scripted session of the three nodes in lockstep (bit-identical across runs,
equal to the offline loop, per-mode analysis)."""
from __future__ import annotations

import csv
import subprocess
import sys
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from exo_afoftsmc.ros import ros_io
from exo_afoftsmc.base.config_files import config_dir
from exo_afoftsmc.studies.scenario import load_scenario
from exo_reference.gait import GaitConfig, GaitReference
from helpers import (assert_matches_offline, STARTUP_TIMEOUT_S, by_name, domain_id_for, read_bag, read_log, ros_env,
                     run_experiment, running, stamps, step_commands, stop, test_node)

JOINTS = ["hip_flexion_r", "knee_flexion_r"]
T_NS = 1_000_000
TICK_NS = 10 * T_NS
#: A short scripted session for the lockstep runs (about 4.1 s, then standing).
SCRIPT = "stand 0.3; walk 2 cadence=1.4; walk 1 cadence=1.1 rom=0.9; stop"
DURATION = 4.5


def node_cmd(module, *args):
    return [sys.executable, "-m", module, "--ros-args", *args]


def reference_cmd(*extra):
    return node_cmd("exo_reference.node", "--params-file", str(config_dir() / "reference.yaml"),
                    "-p", "session.enabled:=true", "-p", "window:=1.0", "-p", "sample_rate:=100.0",
                    "-p", "use_sim_time:=true", *extra)


class Operator:
    """The therapist's side in the test process: drives /clock, calls the services, sets the
    parameters, and collects the mode changes and trajectory windows."""

    def __init__(self, node) -> None:
        self.node = node
        self.t_ns = 0
        self.modes: list[tuple[int, str, str, int]] = []
        self.windows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.sample_ns = -1
        self.clock = node.create_publisher(Clock, "/clock", 10)
        self.estop = node.create_publisher(Bool, ros_io.ESTOP_TOPIC, ros_io.LATCHED_QOS)
        self.diagnostics = node.create_publisher(DiagnosticArray, ros_io.DIAGNOSTICS_TOPIC,
                                                 ros_io.DIAGNOSTICS_QOS)
        node.create_subscription(DiagnosticArray, ros_io.MODE_TOPIC, self.on_mode, ros_io.MODE_QOS)
        node.create_subscription(JointTrajectory, ros_io.REFERENCE_TOPIC, self.on_window,
                                 ros_io.LATCHED_QOS)
        node.create_subscription(JointState, ros_io.SAMPLED_REFERENCE_TOPIC, self.on_sample,
                                 ros_io.LOOP_QOS)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

    def on_mode(self, msg: DiagnosticArray) -> None:
        status = msg.status[0]
        values = {kv.key: kv.value for kv in status.values}
        self.modes.append((ros_io.stamp_to_ns(msg.header.stamp), status.message, values["reason"],
                           status.level[0] if isinstance(status.level, bytes) else int(status.level)))

    def on_window(self, msg: JointTrajectory) -> None:
        start = ros_io.stamp_to_ns(msg.header.stamp)
        times, q, dq, ddq = ros_io.trajectory_to_arrays(msg, JOINTS)
        self.windows.append((start + np.rint(times * 1e9).astype(np.int64), q, dq, ddq))

    def on_sample(self, msg: JointState) -> None:
        self.sample_ns = max(self.sample_ns, ros_io.stamp_to_ns(msg.header.stamp))

    def spin_until(self, condition, timeout: float, what: str, again=None) -> None:
        """Spin until ``condition()``; ``again`` (if given) is called every 0.2 s meanwhile."""
        deadline = time.monotonic() + timeout
        retry = time.monotonic() + 0.2
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            if again is not None and time.monotonic() > retry:
                again()
                retry = time.monotonic() + 0.2
            self.executor.spin_once(timeout_sec=0.01)

    def advance_to(self, seconds: float) -> None:
        """Simulated time moves on in 10 ms ticks; each tick is awaited until the reference
        node has taken it (its sampled reference carries the tick's stamp). rclpy takes /clock
        best effort, so a tick not taken is sent again; and its sim-time timer now and then
        skips a period (about 1 in 1500 here), so after three sends the next tick goes out."""
        target = round(seconds * 1e9)
        while self.t_ns < target:
            self.t_ns = min(self.t_ns + TICK_NS, target)
            tick = Clock(clock=ros_io.ns_to_stamp(self.t_ns))
            sends = [tick]
            self.clock.publish(tick)

            def again() -> None:
                sends.append(tick)
                self.clock.publish(tick)

            self.spin_until(lambda: self.sample_ns >= self.t_ns or len(sends) > 3,
                            STARTUP_TIMEOUT_S, f"the reference at t = {self.t_ns} ns", again)

    def call(self, srv_type, name: str, request=None):
        client = self.node.create_client(srv_type, name)
        self.spin_until(client.service_is_ready, STARTUP_TIMEOUT_S, f"service {name}")
        future = client.call_async(request if request is not None else srv_type.Request())
        self.spin_until(future.done, STARTUP_TIMEOUT_S, f"the answer of {name}")
        self.node.destroy_client(client)
        return future.result()

    def trigger(self, name: str):
        return self.call(Trigger, f"/exo_reference/{name}")

    def set_parameter(self, name: str, value: float):
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self.call(SetParameters, "/exo_reference/set_parameters", request).results[0]

    def wait_for_modes(self, count: int) -> None:
        self.spin_until(lambda: len(self.modes) >= count, STARTUP_TIMEOUT_S, f"{count} mode messages")

    def controller_reports(self, mode: str) -> None:
        status = DiagnosticStatus(level=b"\x02" if mode == "fault" else b"\x00",
                                  name="exo_controller: loop", message=mode)
        self.diagnostics.publish(DiagnosticArray(status=[status]))

    def effective_reference(self) -> tuple[np.ndarray, ...]:
        """What a controller ends up sampling: each window replaces the points from its first
        time on (joint_trajectory_controller's and exo_controller's rule)."""
        points: dict[int, tuple] = {}
        for times, q, dq, ddq in self.windows:
            for key in [k for k in points if k >= times[0]]:
                del points[key]
            points.update({int(t): (q[i], dq[i], ddq[i]) for i, t in enumerate(times)})
        keys = np.array(sorted(points))
        rows = [points[k] for k in keys]
        return keys, *(np.array([r[j] for r in rows]) for j in range(3))


def gait_bounds(cadence: float) -> list[np.ndarray]:
    """The largest one-sample (1 ms) change of q, dq, ddq over a cycle of the plain gait."""
    t = np.arange(0.0, 2.0, 1e-3)
    return [np.abs(np.diff(x, axis=0)).max(axis=0)
            for x in GaitReference(GaitConfig(cadence_scale=cadence)).evaluate(t)]


@pytest.fixture
def operator(tmp_path, ros_domain):
    with test_node("therapist", ros_domain) as node, \
         running(reference_cmd(), ros_env(ros_domain), tmp_path / "ref.log") as ref:
        op = Operator(node)
        op.clock.publish(Clock(clock=ros_io.ns_to_stamp(0)))
        op.wait_for_modes(1)
        yield op, ref
        stop(ref)


def test_live_session_over_services_parameters_estop_and_controller_fault(operator):
    op, ref = operator
    assert op.modes[0][:3] == (0, "standing", "session start")
    op.advance_to(0.5)
    refused = op.trigger("stop")
    assert not refused.success and "while standing" in refused.message
    started = op.trigger("start")
    assert started.success and "starting at t = 0.600 s" in started.message
    again = op.trigger("start")
    assert not again.success and "already starting" in again.message
    op.advance_to(2.0)
    op.wait_for_modes(3)
    assert [m[1] for m in op.modes] == ["standing", "starting", "walking"]
    assert op.modes[1][0] == 600 * T_NS                        # command_lead 0.1 s after 0.5 s
    assert op.modes[2][0] == pytest.approx((0.6 + 1.2289) * 1e9, abs=1)   # 2 steps at cadence 1

    too_far = op.set_parameter("gait.rom_scale", 3.0)
    assert not too_far.successful and "range of motion" in too_far.reason
    faster = op.set_parameter("gait.cadence_scale", 1.3)
    assert faster.successful, faster.reason
    op.advance_to(4.0)
    stopped = op.trigger("stop")
    assert stopped.success and "standing at t =" in stopped.message
    held = op.set_parameter("gait.cadence_scale", 1.0)
    assert not held.successful and "held while stopping" in held.reason
    op.advance_to(7.0)
    op.wait_for_modes(5)
    assert [m[1:3] for m in op.modes[3:5]] == [("stopping", "stop requested"), ("standing", "stopped")]

    assert op.trigger("start").success
    op.advance_to(9.0)
    op.estop.publish(Bool(data=True))
    op.spin_until(lambda: op.modes[-1][2].startswith("e-stop"), STARTUP_TIMEOUT_S, "the e-stop")
    stamp, mode, reason, level = op.modes[-1]
    assert mode == "standing" and level == 1 and 9_000 * T_NS <= stamp <= 9_010 * T_NS
    blocked = op.trigger("start")
    assert not blocked.success and "e-stop is active" in blocked.message
    op.estop.publish(Bool(data=False))
    op.advance_to(10.5)
    assert op.modes[-1][1] == "standing"                       # no walk without a start
    assert op.trigger("start").success
    op.advance_to(11.0)
    assert op.modes[-1][1] == "starting"

    op.controller_reports("fault")
    op.spin_until(lambda: "controller fault" in op.modes[-1][2], STARTUP_TIMEOUT_S, "the fault")
    assert op.modes[-1][1] == "standing" and op.modes[-1][3] == 1
    faulted = op.trigger("start")
    assert not faulted.success and "reports 'fault'" in faulted.message
    op.controller_reports("running")
    op.spin_until(lambda: "again" in read_log(ref), STARTUP_TIMEOUT_S, "the controller back")
    assert op.trigger("start").success
    op.advance_to(12.0)

    # the points a controller samples: at every transition and at the ends of the cadence ramp
    # (2.1 to 3.1 s) they change by no more than one sample of the smooth gait does; nowhere
    # (ramps included) is there a seam; e-stops excepted, the one deliberate discontinuity
    times, q, dq, ddq = op.effective_reference()
    assert np.all(np.diff(times) == T_NS) and times[0] == 0 and times[-1] >= 12_000 * T_NS
    forced = [m[0] for m in op.modes if m[3] != 0]
    instants = [m[0] for m in op.modes[1:] if m[3] == 0] + [2_100 * T_NS, 3_100 * T_NS]
    after = times[1:]
    smooth = np.all([np.abs(after - f) > 2 * T_NS for f in forced], axis=0)
    at = np.any([np.abs(after - i) <= T_NS for i in instants], axis=0)
    assert at.sum() >= 2 * len(instants)
    for name, x, bound in zip(("q", "dq", "ddq"), (q, dq, ddq), gait_bounds(1.3)):
        jumps = np.abs(np.diff(x, axis=0))
        assert np.all(jumps[at & smooth] <= bound * 1.0001), f"{name} at a transition"
        assert np.all(jumps[smooth] <= 1.5 * bound), f"{name}: {jumps[smooth].max(axis=0)} > {bound}"
    index = {int(t): i for i, t in enumerate(times)}
    for w_times, w_q, _, _ in op.windows[1:]:
        i = index.get(int(w_times[0]))
        if i is not None and not any(abs(int(w_times[0]) - f) <= 2 * T_NS for f in forced):
            np.testing.assert_allclose(w_q[0], q[i], atol=1e-12)
    log = read_log(ref)
    assert "stop: refused: cannot stop while standing" in log and "Traceback" not in log


@pytest.mark.parametrize("override, name, rule", [
    ("window:=0.0", "window", "> 0 with session.enabled"),
    ("session.script:=walk 3 speed=2", "session.script", "settings only on 'walk'"),
    ("session.standing:=[0.0, 3.0]", "session.standing", "inside the range of motion"),
    ("session.stop_phases:=[1.5]", "session.stop_phases", "[0, 1)"),
])
def test_bad_session_parameters_exit_naming_them(tmp_path, ros_domain, override, name, rule):
    proc = subprocess.run(reference_cmd("-p", override), env=ros_env(ros_domain),
                          capture_output=True, text=True, timeout=120)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 2, text
    assert name in text and rule in text and "Traceback" not in text, text


# ------------------------------------------------------------------ scripted, lockstep

def once_per_stamp(bag):
    """The bag with each state once: a state the plant re-sent (no answer within
    resend_period, e.g. when the controller is slow to start) is an identical copy."""
    states, seen = [], {}
    for entry in bag["/joint_states"]:
        stamp = ros_io.stamp_to_ns(entry[1].header.stamp)
        if stamp in seen:
            first = seen[stamp][1]
            assert (list(first.position), list(first.velocity), list(first.effort)) == \
                (list(entry[1].position), list(entry[1].velocity), list(entry[1].effort))
            continue
        seen[stamp] = entry
        states.append(entry)
    return {**bag, "/joint_states": states}


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("session")
    domain = domain_id_for("session-lockstep")
    bags = []
    for name in ("a", "b"):
        proc = run_experiment(out / name, "afoftsmc", "session", domain, "--duration", str(DURATION),
                              "-p", f"reference:session.script={SCRIPT}")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        bags.append(out / name / "afoftsmc_session")
    return bags


def test_scripted_session_is_bit_identical_across_runs(lockstep_runs):
    a, b = (once_per_stamp(read_bag(bag)) for bag in lockstep_runs)
    steps = int(round(DURATION / 1e-3))
    for field in ("position", "velocity", "effort"):
        assert np.array_equal(by_name(a["/joint_states"], field, JOINTS),
                              by_name(b["/joint_states"], field, JOINTS)), field
    assert np.array_equal(by_name(step_commands(a, steps), "effort", JOINTS),
                          by_name(step_commands(b, steps), "effort", JOINTS))
    modes = [[(ros_io.stamp_to_ns(m.header.stamp), m.status[0].message) for _, m in bag["/exo_reference/mode"]]
             for bag in (a, b)]
    assert modes[0] == modes[1]
    assert [m for _, m in modes[0]] == ["standing", "starting", "walking", "stopping", "standing"]


def test_scripted_session_over_topics_matches_the_offline_loop(lockstep_runs):
    bag = once_per_stamp(read_bag(lockstep_runs[0]))
    offline = load_scenario("afoftsmc", "session", duration=DURATION,
                            overrides={"reference": {"session.script": SCRIPT}}).run()
    q = assert_matches_offline(bag, offline, JOINTS)
    np.testing.assert_allclose(q[0], [0.0, 0.0], atol=1e-12)   # the plant starts standing
    offline_modes = [(round(tr.t * 1e9), tr.mode) for tr in
                     load_scenario("afoftsmc", "session", overrides={"reference": {
                         "session.script": SCRIPT}}).build()[0].transitions]
    recorded = [(ros_io.stamp_to_ns(m.header.stamp), m.status[0].message)
                for _, m in bag["/exo_reference/mode"]]
    assert recorded == offline_modes
    assert stamps(bag["/joint_states"])[0] == 0


def test_session_report_has_metrics_per_mode(lockstep_runs, tmp_path):
    bag = lockstep_runs[0]
    proc = subprocess.run([sys.executable, "-m", "exo_afoftsmc.analysis.analyze", str(bag), "--output",
                           str(tmp_path), "--no-figures"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = (tmp_path / "report.md").read_text()
    assert "Per mode" in report
    with open(tmp_path / "metrics_by_mode.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["mode"], r["joint"]) for r in rows} == {
        (m, j) for m in ("standing", "starting", "walking", "stopping") for j in JOINTS}
    steps = {r["mode"]: int(r["steps"]) for r in rows if r["joint"] == JOINTS[0]}
    changes = [(ros_io.stamp_to_ns(m.header.stamp), m.status[0].message)
               for _, m in read_bag(bag)["/exo_reference/mode"]]
    k_ns = np.arange(int(round(DURATION / 1e-3))) * T_NS
    owner = np.searchsorted([c[0] for c in changes], k_ns, side="right") - 1
    for mode in steps:
        assert steps[mode] == sum(changes[i][1] == mode for i in owner), mode


def test_hardware_reference_stands_until_started(tmp_path, ros_domain):
    """reference_hardware.yaml (wall clock): the leg is held standing, whatever time passes,
    until ~/start."""
    cmd = node_cmd("exo_reference.node", "--params-file", str(config_dir() / "reference_hardware.yaml"))
    with test_node("therapist", ros_domain) as node, \
         running(cmd, ros_env(ros_domain), tmp_path / "ref.log") as ref:
        op = Operator(node)
        op.spin_until(lambda: op.modes and len(op.windows) >= 2, STARTUP_TIMEOUT_S, "two windows")
        assert op.modes[0][1:3] == ("standing", "session start")
        for times, q, dq, ddq in op.windows:
            assert np.all(q == 0.0) and np.all(dq == 0.0) and np.all(ddq == 0.0)
        started = op.trigger("start")
        assert started.success, started.message
        op.spin_until(lambda: op.modes[-1][1] == "starting", STARTUP_TIMEOUT_S, "starting")
        op.spin_until(lambda: np.any(op.windows[-1][1] != 0.0), STARTUP_TIMEOUT_S, "the gait")
        stop(ref)
