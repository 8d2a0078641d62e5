"""The closed loop over ROS topics: lockstep (separate processes and composed), real time.

Each run is a real ``exo_experiment`` (or ``exo_afoftsmc.studies.composed``) child process; its figures
come from the nodes' own logs: the plant logs "starting at" when the loop starts and
"finished" when the last step is done (the time between is the loop's wall time; start-up is
left out), and a ``stats: {...}`` line with deadline misses and state→command latency. While
a run goes, the CPU time of each of its processes is read from /proc, so the cost per step
can be split by process.
"""
from __future__ import annotations

import ast
import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

from common import BENCH, PYTHON, Child, run_json, start

_TICK = os.sysconf("SC_CLK_TCK")
_STAMP = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] \[([\w/]+)\]: (.*)$")
ROLE_OF_MODULE = {"exo_afoftsmc.bags.record": "recorder", "exo_reference.node": "reference",
                  "exo_afoftsmc.controller.node": "controller", "exo_plant_sim.node": "plant",
                  "exo_afoftsmc.studies.composed": "composed (3 nodes)"}


# ------------------------------------------------------------------ the floor

def pingpong(domain: int, env_for, count: int, executor: str = "events",
             in_process: bool = False, timeout: float = 180.0) -> dict:
    """Round trips of the bare ping-pong (bench/pingpong.py); two processes or one."""
    script = str(BENCH / "pingpong.py")
    env = env_for(domain)
    common = ["--count", str(count), "--executor", executor]
    if in_process:
        return run_json([PYTHON, script, "both", *common], env, timeout)
    pong = start([PYTHON, script, "pong", *common], env, capture=True)
    try:
        res = run_json([PYTHON, script, "ping", *common], env, timeout)
        try:
            os.killpg(pong.popen.pid, signal.SIGINT)
            out, _ = pong.popen.communicate(timeout=30)
            lines = [ln for ln in out.splitlines() if ln.startswith("{")]
            res["cpu_s_pong"] = json.loads(lines[-1])["cpu_s_this_process"] if lines else None
        except subprocess.TimeoutExpired:
            res["cpu_s_pong"] = None
        if res.get("cpu_s_pong") is not None:
            res["cpu_us_per_delivery"] = ((res["cpu_s_this_process"] + res["cpu_s_pong"])
                                          / (2 * count) * 1e6)
        return res
    finally:
        pong.stop()


# ------------------------------------------------------------------ logs and /proc

def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _cpu_and_role(pid: int) -> tuple[float, str] | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    args = [a.decode(errors="replace") for a in cmd]
    role = next((ROLE_OF_MODULE[a] for a in args if a in ROLE_OF_MODULE), None)
    if role is None:
        return None
    return (int(stat[11]) + int(stat[12])) / _TICK, role


def watch(children: list[Child], timeout: float, log: Path) -> dict[str, float]:
    """Wait for the first child to exit, reading the CPU seconds of every process of the run
    (the children and their children); returns CPU s per role spent between the plant's
    'starting at' and 'finished' log lines (start-up and shut-down left out)."""
    deadline = time.monotonic() + timeout
    cpu: dict[int, tuple[float, str]] = {}
    at_start: dict[int, tuple[float, str]] | None = None
    at_finish: dict[int, tuple[float, str]] | None = None
    main = children[0]
    while main.popen.poll() is None:
        if time.monotonic() > deadline:
            for c in children:
                c.stop()
            raise RuntimeError(f"run timed out after {timeout:.0f} s: {' '.join(main.args[:6])}")
        pids = [c.popen.pid for c in children]
        pids += [k for p in list(pids) for k in _children(p)]
        for pid in pids:
            got = _cpu_and_role(pid)
            if got:
                cpu[pid] = got
        if at_finish is None:
            text = log.read_text(errors="replace") if log.exists() else ""
            if at_start is None and "starting at" in text:
                at_start = dict(cpu)
            if at_start is not None and "]: finished" in text:
                at_finish = dict(cpu)
        time.sleep(0.02)
    at_start, at_finish = at_start or {}, at_finish or cpu
    by_role: dict[str, float] = {}
    for pid, (seconds, role) in at_finish.items():
        begin = at_start.get(pid, (0.0, role))[0]
        by_role[role] = by_role.get(role, 0.0) + seconds - begin
    return by_role


def parse_log(path: Path, node: str = "exo_plant_sim") -> dict:
    """Loop start/finish wall times [s] and the ``stats`` dict the node logged."""
    out: dict = {}
    for line in path.read_text(errors="replace").splitlines():
        m = _STAMP.match(line)
        if not m or not m.group(2).endswith(node):
            continue
        t, text = float(m.group(1)), m.group(3)
        if text.startswith("starting at"):
            out["start"] = t
        elif text.startswith("finished"):
            out["finish"] = t
        elif text.startswith("stats: "):
            out["stats"] = ast.literal_eval(text[len("stats: "):])
        if line.startswith("[ERROR]") and "error" not in out:
            out["error"] = text
    return out


def _loop_figures(plant: dict, duration: float, cpu: dict[str, float]) -> dict:
    if "start" not in plant or "finish" not in plant:
        raise RuntimeError("the plant log has no 'starting at'/'finished' lines")
    wall = plant["finish"] - plant["start"]
    steps = int(round(duration / 0.001))
    return {"loop_wall_s": wall, "rtf": duration / wall, "per_step_us": wall / steps * 1e6,
            "steps": steps, "plant_stats": plant.get("stats", {}), "cpu_s": cpu}


# ------------------------------------------------------------------ runs

def experiment(controller: str, case: str, duration: float, domain: int, env_for, out: Path,
               record: bool = True, time_mode: str = "lockstep",
               params: tuple[str, ...] = (), extra: tuple[str, ...] = ()) -> dict:
    """One ``exo_experiment`` run (recorder, reference, controller, plant as processes);
    ``extra``: more exo_experiment options (e.g. ``--foxglove 0``)."""
    args = [PYTHON, "-m", "exo_afoftsmc.studies.experiment", "--controller", controller, "--case", case,
            "--duration", str(duration), "--output", str(out), "--domain-id", str(domain),
            "--no-report", "--time-mode", time_mode]
    if not record:
        args.append("--no-record")
    for p in params:
        args += ["-p", p]
    args += list(extra)
    out.mkdir(parents=True, exist_ok=True)
    child = start(args, env_for(domain), log=out / "experiment.log")
    logs = out / "logs" / f"{controller}_{case}"
    try:
        cpu = watch([child], timeout=120 + 30 * duration, log=logs / "plant.log")
    finally:
        child.stop()
    plant = parse_log(logs / "plant.log") if (logs / "plant.log").exists() else {}
    if child.popen.returncode != 0 and not ("stats" in plant and "start" in plant):
        raise RuntimeError(f"exo_experiment exited {child.popen.returncode}:\n"
                           + (out / "experiment.log").read_text()[-2000:])
    if child.popen.returncode != 0:
        # the plant stopped the run itself (e.g. the simulation diverged): report it
        plant.setdefault("finish", plant["start"] + duration)
        res = _loop_figures(plant, duration, cpu)
        res["failed"] = plant.get("error", f"exo_experiment exited {child.popen.returncode}")
        res["exit_code"] = child.popen.returncode
        return res
    res = _loop_figures(plant, duration, cpu)
    res["controller_stats"] = parse_log(logs / "controller.log", "exo_controller").get("stats", {})
    res["bag"] = str(out / f"{controller}_{case}") if record else None
    if record:
        res["recorded"] = recorded_counts(logs / "recorder.log")
    return res


def recorded_counts(log: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for line in log.read_text(errors="replace").splitlines():
        m = re.match(r"^\s+(/\S+): (\d+)$", line)
        if m:
            counts[m.group(1)] = int(m.group(2))
    return counts


def composed(controller: str, case: str, duration: float, domain: int, env_for, out: Path,
             record: bool = True, time_mode: str = "lockstep") -> dict:
    """The three nodes in one process (exo_afoftsmc.studies.composed), optionally a recorder beside."""
    out.mkdir(parents=True, exist_ok=True)
    env = env_for(domain)
    rec = None
    try:
        if record:
            rec = start([PYTHON, "-m", "exo_afoftsmc.bags.record", "--output", str(out / "bag"),
                         "--ros-args", "-p",
                         f"use_sim_time:={'true' if time_mode == 'lockstep' else 'false'}"],
                        env, log=out / "recorder.log")
            _wait_for(out / "recorder.log", "recording to", rec, 60.0)
        args = [PYTHON, "-m", "exo_afoftsmc.studies.composed", "--controller", controller, "--case", case,
                "--duration", str(duration), "--time-mode", time_mode,
                "--recorders", "1" if record else "0"]
        child = start(args, env, log=out / "composed.log")
        children = [child] + ([rec] if rec else [])
        try:
            cpu = watch(children, timeout=120 + 30 * duration, log=out / "composed.log")
        finally:
            child.stop()
        if child.popen.returncode != 0:
            raise RuntimeError(f"composed run exited {child.popen.returncode}:\n"
                               + (out / "composed.log").read_text()[-2000:])
        res = _loop_figures(parse_log(out / "composed.log"), duration, cpu)
        res["controller_stats"] = parse_log(out / "composed.log", "exo_controller").get("stats", {})
        if rec is not None:
            rec.stop()
            res["recorded"] = recorded_counts(out / "recorder.log")
        return res
    finally:
        if rec is not None:
            rec.stop()


def _wait_for(log: Path, text: str, child: Child, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text(errors="replace"):
            return
        if child.popen.poll() is not None:
            raise RuntimeError(f"{child.args[2]} exited before '{text}':\n{log.read_text()[-1500:]}")
        time.sleep(0.05)
    raise RuntimeError(f"no '{text}' in {log} within {timeout:.0f} s")


def timer_probe(duration: float, domain: int, env_for, thread_priority: int = 0) -> dict:
    """The floor of the real-time figures: a bare 1 kHz wall timer, same executor, same
    missed-period count as the plant's realtime tick (bench/timer_probe.py)."""
    return run_json([PYTHON, str(BENCH / "timer_probe.py"), "--duration", str(duration),
                     "--thread-priority", str(thread_priority)],
                    env_for(domain), timeout=60 + 2 * duration)


def robot(controller: str, duration: float, domain: int, env_for, out: Path, trigger: str = "state",
          thread_priority: int = 50) -> dict:
    """exo_controller (config/<controller>_hardware.yaml) against the plant as a ros2_control
    robot (config/robot_ros2_control.yaml) for ``duration`` s of wall time, with the reference
    node; no recorder (a robot run). Both loops at SCHED_FIFO ``thread_priority`` (0: normal
    scheduling). Returns the robot's and the controller's stats lines and the CPU per process."""
    from common import REPO
    cfg = REPO / "config"
    out.mkdir(parents=True, exist_ok=True)
    env = env_for(domain)
    rt = ["-p", f"thread_priority:={thread_priority}", "-p", f"lock_memory:={'true' if thread_priority else 'false'}"]
    ref = start([PYTHON, "-m", "exo_reference.node", "--ros-args", "--params-file", str(cfg / "reference.yaml"),
                 "-p", "use_sim_time:=false", "-p", "window:=2.0"], env, log=out / "reference.log")
    ctl = start([PYTHON, "-m", "exo_afoftsmc.controller.node", "--ros-args", "--params-file",
                 str(cfg / f"{controller}_hardware.yaml"), "-p", f"trigger:={trigger}", *rt],
                env, log=out / "controller.log")
    _wait_for(out / "controller.log", "reference received", ctl, 60.0)
    plant = start([PYTHON, "-m", "exo_plant_sim.node", "--ros-args", "--params-file",
                   str(cfg / "robot_ros2_control.yaml"), "-p", f"duration:={duration}", *rt],
                  env, log=out / "plant.log")
    try:
        cpu = watch([plant, ctl, ref], timeout=120 + 2 * duration, log=out / "plant.log")
    finally:
        plant.stop()
        ctl.stop()
        ref.stop()
    res = {"plant_stats": parse_log(out / "plant.log").get("stats", {}),
           "controller_stats": parse_log(out / "controller.log", "exo_controller").get("stats", {}),
           "cpu_s": cpu, "trigger": trigger, "thread_priority": thread_priority}
    if not res["plant_stats"]:
        raise RuntimeError("the robot logged no stats:\n" + (out / "plant.log").read_text()[-2000:])
    return res

