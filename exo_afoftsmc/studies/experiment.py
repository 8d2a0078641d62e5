"""``exo_experiment``: the main job. Starts the recorder, reference, controller and plant as
separate processes with their YAML files (no launch system), runs the scenario, stops
everything cleanly and analyses the bags.

    exo_experiment [--controller NAME | --compare NAME ...] [--case nominal|mismatch|mismatch_offset]
                   [--duration S] [--output DIR] [--gait FILE] [--time-mode lockstep|realtime]
                   [-p node:name=value ...] [--no-record] [--isolated | --domain-id N]
                   [--foxglove [PORT]]

The nodes get this process's environment: its ROS_DOMAIN_ID (or ``--domain-id N``) and its
ROS discovery settings, so nodes on other hosts can join the run. ``--isolated`` instead runs
in a private ROS_DOMAIN_ID with discovery limited to this host. ``--foxglove [PORT]`` also
runs ``exo_foxglove`` (the live view for the Foxglove app, default port 8765) with the nodes.

Under DIR: one rosbag2 bag per controller run (``<controller>_<case>/``, each with its
metadata.yaml and a ``run.yaml`` that says how it was made), ``logs/``, ``report.md``,
``metrics.csv`` and the figures.
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Sequence

import yaml

from exo_afoftsmc.base.config_files import CASES, case_file, config_dir
from exo_afoftsmc.base.errors import ExoError, ParameterError
from exo_afoftsmc.base.param_spec import split_override
from exo_afoftsmc.base.processes import stop_process
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_afoftsmc.ros.discovery import private_domain_id

NODES = {  # role -> (module, node name)
    "recorder": ("exo_afoftsmc.bags.record", "exo_record"),
    "reference": ("exo_reference.node", "exo_reference"),
    "controller": ("exo_afoftsmc.controller.node", "exo_controller"),
    "plant": ("exo_plant_sim.node", "exo_plant_sim"),
    "foxglove": ("exo_afoftsmc.views.foxglove_bridge", "exo_foxglove"),
}
FOXGLOVE_PORT = 8765
START_TIMEOUT_S = 60.0
#: The two loops of a real-time run get controller_manager's real-time options (one warning
#: each and normal scheduling where not permitted; -p overrides them).
REALTIME_LOOPS = ("thread_priority:=50", "lock_memory:=true", "gc:=freeze")
STOP_TIMEOUT_S = 20.0
_PROGRESS = re.compile(r"progress: ([0-9.]+) s of ([0-9.]+) s")


class ExperimentError(ExoError):
    """A run failed: ``role`` names the process, the message says why."""


@dataclass
class Proc:
    role: str
    popen: subprocess.Popen
    log: Path

    def tail(self, lines: int = 15) -> str:
        text = self.log.read_text(errors="replace") if self.log.exists() else ""
        return "\n".join(text.splitlines()[-lines:])


@dataclass
class RunSpec:
    controller: str
    case: str
    out: Path
    duration: float | None = None
    gait: str | None = None
    time_mode: str = "lockstep"
    record: bool = True
    overrides: dict[str, list[str]] = field(default_factory=dict)
    foxglove: int | None = None

    @property
    def listeners(self) -> int:
        """The nodes besides the controller that subscribe to the loop (recorder, bridge): the
        controller waits for them on its outputs, the plant on its states."""
        return int(self.record) + int(self.foxglove is not None)

    @property
    def name(self) -> str:
        return f"{self.controller}_{self.case}"

    @property
    def bag(self) -> Path:
        return self.out / self.name


def _ros_args(role: str, spec: RunSpec) -> list[str]:
    cfg = config_dir()
    sim = spec.time_mode == "lockstep"
    args: list[str] = ["--ros-args"]
    if role == "reference":
        args += ["--params-file", str(cfg / "reference.yaml"),
                 "--params-file", str(case_file(spec.case))]
        if spec.gait:
            args += ["-p", f"gait.source:={spec.gait}"]
        if spec.duration:
            args += ["-p", f"duration:={spec.duration + 0.1}"]
    elif role == "controller":
        args += ["--params-file", str(cfg / f"{spec.controller}.yaml"),
                 "-p", f"recorders:={spec.listeners}"]
    elif role == "plant":
        args += ["--params-file", str(cfg / "plant_sim.yaml"),
                 "--params-file", str(case_file(spec.case)),
                 "-p", f"time_mode:={spec.time_mode}",
                 "-p", f"min_subscribers:={1 + spec.listeners}",
                 "-p", f"clock_subscribers:={(3 if sim else 1) if spec.record else 0}"]
        if spec.duration:
            args += ["-p", f"duration:={spec.duration}"]
    elif role == "foxglove":
        args += ["-p", f"port:={spec.foxglove}"]
    if role in ("controller", "recorder", "foxglove"):
        args += ["-p", f"use_sim_time:={'true' if sim else 'false'}"]
    if role == "reference":
        # the simulated plant's states are stamped kT in real time too (its /clock): rolling
        # windows and session modes must be stamped in that time base
        args += ["-p", "use_sim_time:=true"]
    if not sim and role in ("controller", "plant"):
        args += [a for opt in REALTIME_LOOPS for a in ("-p", opt)]
    for item in spec.overrides.get(role, []):
        args += ["-p", item]
    return args


def _command(role: str, spec: RunSpec) -> list[str]:
    module = NODES[role][0]
    cmd = [sys.executable, "-m", module]
    if role == "recorder":
        cmd += ["--output", str(spec.bag)]
    return cmd + _ros_args(role, spec)


class Runner:
    """Owns the processes of one run; never leaves one behind."""

    def __init__(self, spec: RunSpec, env: dict[str, str], show_progress: bool) -> None:
        self.spec = spec
        self.env = env
        self.show_progress = show_progress
        self.procs: list[Proc] = []
        self.logs = spec.out / "logs" / spec.name

    def start(self, role: str) -> Proc:
        self.logs.mkdir(parents=True, exist_ok=True)
        log = self.logs / f"{role}.log"
        with open(log, "wb") as fh:
            popen = subprocess.Popen(_command(role, self.spec), env=self.env, stdout=fh,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True)
        proc = Proc(role, popen, log)
        self.procs.append(proc)
        return proc

    def check_alive(self, except_role: str | None = None) -> None:
        for p in self.procs:
            if p.role != except_role and p.popen.poll() is not None:
                raise ExperimentError(f"{p.role} ({NODES[p.role][1]}) exited with code "
                                      f"{p.popen.returncode} during run {self.spec.name}:\n{p.tail()}")

    def run(self) -> None:
        spec = self.spec
        if spec.record:
            if spec.bag.exists():
                raise ExperimentError(f"{spec.bag} exists already: choose another --output")
            # Started with the others, not awaited: the controller answers no state before a
            # recorder is matched on all its outputs (recorders: 1), nor does the plant start
            # before it subscribes (min_subscribers, clock_subscribers).
            self.start("recorder")
        if spec.foxglove is not None:
            self.start("foxglove")
        self.start("reference")
        self.start("controller")
        plant = self.start("plant")
        self.follow(plant)
        if plant.popen.returncode != 0:
            raise ExperimentError(f"plant exited with code {plant.popen.returncode}:\n{plant.tail()}")
        self.check_alive(except_role="plant")
        self.stop_roles("controller", "reference")     # together; the recorder last, so that
        self.stop_roles("recorder", "foxglove")        # it has the final zero torque

    def follow(self, plant: Proc) -> None:
        last = ""
        deadline, started = time.monotonic() + START_TIMEOUT_S, False
        while plant.popen.poll() is None:
            self.check_alive(except_role="plant")
            if not started:
                started = "starting at" in plant.log.read_text(errors="replace")
                if not started and time.monotonic() > deadline:
                    tails = "\n".join(f"--- {p.role}:\n{p.tail()}" for p in self.procs)
                    raise ExperimentError(f"the plant did not start within {START_TIMEOUT_S:.0f} s "
                                          f"(it waits for its subscribers):\n{tails}")
            if self.show_progress:
                found = _PROGRESS.findall(plant.log.read_text(errors="replace"))
                if found and found[-1][0] != last:
                    last = found[-1][0]
                    sys.stderr.write(f"\r  {self.spec.name}: {last} s of {found[-1][1]} s simulated")
                    sys.stderr.flush()
            time.sleep(0.1)
        if self.show_progress and last:
            sys.stderr.write("\n")

    def stop_roles(self, *roles: str) -> None:
        procs = [p for p in self.procs if p.role in roles]
        for p in procs:
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGINT)
        for p in procs:
            _stop(p, signalled=True)
            if p.popen.returncode not in (0, -signal.SIGINT):
                raise ExperimentError(f"{p.role} exited with code {p.popen.returncode} when stopped:\n{p.tail()}")

    def cleanup(self) -> None:
        for p in reversed(self.procs):
            _stop(p)


def _stop(p: Proc, signalled: bool = False) -> None:
    stop_process(p.popen, STOP_TIMEOUT_S, signalled)


def write_run_info(spec: RunSpec) -> None:
    info = {"controller": spec.controller, "case": spec.case, "time_mode": spec.time_mode,
            "duration": spec.duration, "gait": spec.gait or "builtin",
            "overrides": spec.overrides, "created": datetime.now().isoformat(timespec="seconds")}
    (spec.bag / "run.yaml").write_text(yaml.safe_dump(info, sort_keys=False))


# Variables that would let an --isolated run's nodes reach other hosts.
_OFF_HOST_DISCOVERY = ("ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER")
#: Fast DDS reads its XML profiles from the first of these (2.x: FASTRTPS_, 3.x: FASTDDS_).
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
FASTDDS_PROFILES = "fastdds_profiles.xml"


def with_fastdds_profiles(env: dict[str, str]) -> dict[str, str]:
    """``env`` with config/fastdds_profiles.xml as Fast DDS's default profiles (fast
    heartbeats and announcements: acknowledgements in 50 ms, not up to 3 s), unless the user
    has profiles of their own."""
    profiles = config_dir() / FASTDDS_PROFILES
    if profiles.is_file() and not any(env.get(name) for name in PROFILE_VARIABLES):
        for name in PROFILE_VARIABLES:
            env[name] = str(profiles)
    return env


def ros_environment(domain_id: int | None, run_id: str, isolated: bool = False) -> dict[str, str]:
    """The nodes' environment; ``EXO_RUN_ID`` marks every process of this experiment.

    Without ``isolated`` the user's ROS discovery settings (``ROS_AUTOMATIC_DISCOVERY_RANGE``,
    ``ROS_STATIC_PEERS``, ...) are passed on as they are, so a run can span hosts (see
    docs/deployment.md). With ``isolated`` (``--isolated``, which also picks a private
    ``ROS_DOMAIN_ID``) discovery is limited to this host: ``ROS_AUTOMATIC_DISCOVERY_RANGE=
    LOCALHOST``, and no static peers or discovery server.
    """
    env = dict(os.environ)
    env["EXO_RUN_ID"] = run_id
    if isolated:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        for name in _OFF_HOST_DISCOVERY:
            env.pop(name, None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return with_fastdds_profiles(env)


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="exo_experiment", description=__doc__.split("\n\n")[0])
    who = ap.add_mutually_exclusive_group()
    who.add_argument("--controller", choices=CONTROLLER_TYPES, help="one controller (default afoftsmc)")
    who.add_argument("--compare", nargs="+", choices=CONTROLLER_TYPES, metavar="NAME",
                     help="run each of these and write one report")
    ap.add_argument("--case", default="nominal", help=f"{' | '.join(CASES)} or a case YAML file")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: plant_sim.yaml)")
    ap.add_argument("--output", type=Path, help="output directory (default bags/<timestamp>)")
    ap.add_argument("--gait", help="reference gait file (.mot/.sto/.csv) instead of the builtin one")
    ap.add_argument("--time-mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME=VALUE",
                    help="parameter override for reference|controller|plant|recorder|foxglove, e.g. "
                         "plant:disturbance=none or controller:afoftsmc.memory=300")
    ap.add_argument("--no-record", action="store_true", help="do not record a bag (no report)")
    ap.add_argument("--no-figures", action="store_true", help="report tables only")
    ap.add_argument("--no-report", action="store_true", help="record the bags, do not analyse them")
    ap.add_argument("--foxglove", nargs="?", type=int, const=FOXGLOVE_PORT, metavar="PORT",
                    help="also run exo_foxglove, the live view for the Foxglove app, on PORT "
                         f"(default {FOXGLOVE_PORT}; 0: any free port, in logs/<run>/foxglove.log)")
    ap.add_argument("--monte-carlo", type=int, metavar="N",
                    help="instead of a ROS run: the offline Monte-Carlo robustness study of N draws "
                         "(with --seed S [--workers W] [--output DIR] [--duration S] [--gait FILE ...] "
                         "[-p PART:NAME=VALUE] [--no-sweep] [--no-figures]; docs/robustness.md)")
    dom = ap.add_mutually_exclusive_group()
    dom.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the run's nodes")
    dom.add_argument("--isolated", action="store_true",
                     help="use a private ROS_DOMAIN_ID derived from the process id and keep "
                          "discovery on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); "
                          "without it the environment's ROS discovery settings apply")
    args = ap.parse_args(list(argv))
    if args.duration is not None and not args.duration > 0:
        ap.error("--duration must be > 0")
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        ap.error("--foxglove PORT must be in [0, 65535]")
    overrides: dict[str, list[str]] = {}
    for item in args.param:
        try:
            role, name, value = split_override(item, NODES, "NODE")
        except ParameterError as exc:
            ap.error(str(exc))
        overrides.setdefault(role, []).append(f"{name}:={value}")
    args.overrides = overrides
    return args


def _monte_carlo_requested(argv: Sequence[str]) -> bool:
    """``--monte-carlo`` (or an abbreviation argparse would take) selects the offline study."""
    names = [a.split("=", 1)[0] for a in argv if a.startswith("--m")]
    return any(len(n) >= 3 and "--monte-carlo".startswith(n) for n in names)


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if _monte_carlo_requested(argv):  # the offline Monte-Carlo study: no ROS processes
        from exo_afoftsmc.studies.monte_carlo.cli import main as monte_carlo_main
        raise SystemExit(monte_carlo_main(argv))
    args = parse_args(argv)
    controllers = args.compare or [args.controller or "afoftsmc"]
    out = args.output or Path("bags") / datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        case_file(args.case)
    except ExoError as exc:
        print(f"exo_experiment: {exc}", file=sys.stderr)
        raise SystemExit(2)
    case = Path(args.case).stem if Path(args.case).suffix else args.case
    domain = args.domain_id if args.domain_id is not None else (
        private_domain_id() if args.isolated else None)
    env = ros_environment(domain, str(out.resolve()), isolated=args.isolated)
    out.mkdir(parents=True, exist_ok=True)
    specs = [RunSpec(c, case, out, args.duration, args.gait, args.time_mode, not args.no_record,
                     args.overrides, args.foxglove) for c in controllers]
    interrupted = False
    for spec in specs:
        runner = Runner(spec, env, show_progress=sys.stderr.isatty())
        print(f"exo_experiment: running {spec.name} ({spec.time_mode}) -> {spec.bag if spec.record else 'no bag'}",
              flush=True)
        t0 = time.monotonic()
        try:
            runner.run()
        except KeyboardInterrupt:
            interrupted = True
            print("\nexo_experiment: interrupted, stopping every node", file=sys.stderr)
        except ExoError as exc:
            print(f"exo_experiment: run {spec.name} failed: {exc}", file=sys.stderr)
            raise SystemExit(1)
        finally:
            runner.cleanup()
        if interrupted:
            raise SystemExit(130)
        if spec.record:
            write_run_info(spec)
        print(f"exo_experiment: {spec.name} done in {time.monotonic() - t0:.1f} s wall", flush=True)
    if not (args.no_record or args.no_report):
        _analyse([s.bag for s in specs], out, not args.no_figures)


def _analyse(bags: list[Path], out: Path, figures: bool) -> None:
    from exo_afoftsmc.analysis.analyze import main as analyze_main
    argv = [str(b) for b in bags] + ["--output", str(out)]
    if not figures:
        argv.append("--no-figures")
    analyze_main(argv)


if __name__ == "__main__":
    main()
