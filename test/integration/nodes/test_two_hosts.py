"""The lockstep loop across two hosts: ``exo_controller`` on the "exoskeleton PC",
``exo_plant_sim``, ``exo_reference`` and ``exo_record`` on the "lab PC".

The two hosts are two network namespaces this test creates, joined by a veth pair with a
private /24 that exists only inside them (each with ``lo`` up), each with its own /dev/shm, so
the veth is the only way between them. Two ways of finding each other are tested (see
``DISCOVERY`` and docs/deployment.md), both with a ROS_DOMAIN_ID of the test's own:

- ``multicast``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (Jazzy's default) with a multicast
  route over the veth; the controller's PC runs UDPv4 only (``FASTDDS_BUILTIN_TRANSPORTS``).
- ``static_peers``: all multicast dropped on the link; ``LOCALHOST`` plus ``ROS_STATIC_PEERS``
  naming the other PC, on both PCs.

The test checks that

- the run completes (the plant exits 0 after its 0.5 s) and the recorder on the lab PC got one
  state per step with consecutive stamps;
- the states are bit-identical to the same four processes on one host (all on the lab PC,
  same environment), and match the offline closed loop as closely as test_nodes_lockstep.py
  asks;
- the traffic really went over the veth: the exoskeleton end's byte counters grew by at least
  the CDR payload of the messages that had to cross it (with multicast discovery also: by far
  less while the controller ran on the lab PC), and the UDPv4-only controller mapped no Fast
  DDS shared-memory segment.

Needs root and iproute2 (``ip``, ``tc``); without them the test fails (it does not skip): CI
runs as root with iproute2 (.ci/run installs it when ``ip`` is missing).
"""
from __future__ import annotations

import contextlib
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from exo_afoftsmc.bags.reader import read_raw
from exo_afoftsmc.base.config_files import case_file, config_dir
from exo_afoftsmc.studies.scenario import load_scenario
from helpers import (by_name, domain_id_for, read_bag, read_log, ros_env, spawn, stamps, stop,
                     wait_for_line)

CONTROLLER = "afoftsmc"
CASE = "mismatch_offset"
DURATION_S = 0.5
STEPS = 500
T_NS = 1_000_000
JOINTS = ["hip_flexion_r", "knee_flexion_r"]
RUN_TIMEOUT_S = 60.0
NET_PREFIX = "10.231.0"      # a /24 that exists only inside the test's two namespaces
# Topics the controller receives from the lab PC, and the ones it sends there.
TO_CONTROLLER = ("/joint_states", "/clock", "/exo_reference/joint_trajectory")
FROM_CONTROLLER = ("/exo_controller/effort_command", "/effort_controller/commands",
                   "/exo_controller/internals")

pytestmark = pytest.mark.timeout(180)

_counter = itertools.count()


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise AssertionError(f"`{' '.join(cmd)}` failed ({proc.returncode}): "
                             f"{proc.stderr.strip()}")
    return proc


def _ip(*args: str) -> subprocess.CompletedProcess:
    return _run(["ip", *args])


def multicast_dropped(host: "Host") -> int:
    """Multicast datagrams the no-multicast link dropped on ``host``'s way out."""
    out = _run(["tc", "-n", host.netns, "-s", "-j", "qdisc", "show", "dev", host.dev]).stdout
    return sum(q.get("drops", 0) for q in json.loads(out) if q.get("handle") == "10:")


@dataclass
class Host:
    """One "PC": a network namespace, its end of the veth pair, its own /dev/shm (a directory
    bind-mounted over /dev/shm for its processes only, as two PCs share no memory) and the
    environment its ROS processes get."""

    netns: str
    dev: str
    address: str
    shm: Path
    env: dict[str, str] = field(default_factory=dict)

    def wrap(self, cmd: list[str]) -> list[str]:
        # `ip netns exec` gives each process a mount namespace of its own (a slave of ours),
        # so the bind mount is seen by that process only and never by this host.
        return ["ip", "netns", "exec", self.netns, "sh", "-c",
                'mount --bind "$0" /dev/shm && exec "$@"', str(self.shm), *cmd]

    def counters(self) -> tuple[int, int]:
        """(rx, tx) bytes of this host's veth end."""
        link = json.loads(_ip("-n", self.netns, "-j", "-s", "link", "show", "dev",
                              self.dev).stdout)[0]
        stats = link.get("stats64") or link["stats"]
        return stats["rx"]["bytes"], stats["tx"]["bytes"]


def _require_root_and_iproute2() -> None:
    problems = []
    if os.geteuid() != 0:
        problems.append(f"it must run as root (euid is {os.geteuid()})")
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            problems.append(f"iproute2's `{tool}` is not on PATH (apt-get install iproute2)")
    if problems:
        pytest.fail("test_two_hosts needs network namespaces: " + "; ".join(problems),
                    pytrace=False)


@contextlib.contextmanager
def two_hosts(tmp_path: Path, multicast: bool) -> Iterator[tuple[Host, Host]]:
    """("exoskeleton PC", "lab PC"): two namespaces and a veth pair, removed on exit even when
    the test fails. ``multicast`` False drops all multicast on the veth (a network where it
    does not work). (A context manager, not a fixture: a missing prerequisite is a failure of
    the test, not an error of its set-up.)"""
    _require_root_and_iproute2()
    tag = f"{os.getpid()}x{next(_counter)}"
    exo = Host(f"exo_pc_{tag}", f"vexo{tag}"[:15], f"{NET_PREFIX}.1", tmp_path / "shm_exo")
    lab = Host(f"lab_pc_{tag}", f"vlab{tag}"[:15], f"{NET_PREFIX}.2", tmp_path / "shm_lab")
    for host in (exo, lab):
        host.shm.mkdir()
    created: list[str] = []
    try:
        for host in (exo, lab):
            _ip("netns", "add", host.netns)
            created.append(host.netns)
        # Both ends are created directly inside their namespaces: nothing appears in ours.
        _ip("link", "add", exo.dev, "netns", exo.netns, "type", "veth",
            "peer", "name", lab.dev, "netns", lab.netns)
        for host in (exo, lab):
            _ip("-n", host.netns, "link", "set", "lo", "up")
            _ip("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", host.dev)
            if multicast:
                _ip("-n", host.netns, "link", "set", host.dev, "up")
                _ip("-n", host.netns, "route", "add", "224.0.0.0/4", "dev", host.dev)
            else:
                # No multicast crosses the link: every IPv4 multicast datagram leaving the veth
                # is classified into a queue of length 0, i.e. dropped (iproute2's tc with
                # htb, u32 and pfifo only; the interface's MULTICAST flag alone stops nothing).
                _ip("-n", host.netns, "link", "set", host.dev, "up")
                tc = ["tc", "-n", host.netns]
                for args in (["qdisc", "add", "dev", host.dev, "root", "handle", "1:", "htb"],
                             ["class", "add", "dev", host.dev, "parent", "1:", "classid", "1:10",
                              "htb", "rate", "1gbit"],
                             ["qdisc", "add", "dev", host.dev, "parent", "1:10", "handle", "10:",
                              "pfifo", "limit", "0"],
                             ["filter", "add", "dev", host.dev, "parent", "1:", "protocol", "ip",
                              "u32", "match", "ip", "dst", "224.0.0.0/4", "classid", "1:10"]):
                    _run([*tc, *args])
        yield exo, lab
    finally:
        for netns in created:
            _kill_all_in(netns)
            # Deleting a namespace destroys the veth end in it, and so the pair.
            subprocess.run(["ip", "netns", "delete", netns], capture_output=True, timeout=30)
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(n in left for n in created), f"namespaces left behind: {left}"


def _kill_all_in(netns: str) -> None:
    """Kills whatever still runs in ``netns`` (only this test's processes can be there)."""
    pids = subprocess.run(["ip", "netns", "pids", netns], capture_output=True, text=True).stdout
    for pid in pids.split():
        try:
            os.kill(int(pid), 9)
        except (ProcessLookupError, ValueError):
            pass


def node_env(domain: int, **settings: str) -> dict[str, str]:
    """The test's environment without any discovery or transport setting of the user's
    (ROS_LOCALHOST_ONLY=1, deprecated, would still win over the range in Jazzy), plus
    ``settings``."""
    env = ros_env(domain)
    for name in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
                 "ROS_DISCOVERY_SERVER", "FASTDDS_BUILTIN_TRANSPORTS",
                 "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                 "RMW_IMPLEMENTATION"):
        env.pop(name, None)
    env.update(settings)
    return env


#: How the two PCs find each other (docs/deployment.md), as (exoskeleton PC, lab PC) settings:
#: - multicast: the Jazzy default (SUBNET: SPDP multicast over the veth). The controller's PC
#:   uses UDPv4 only (FASTDDS_BUILTIN_TRANSPORTS): its node must map no Fast DDS
#:   shared-memory segment. The lab PC keeps the default transports (shared memory between
#:   its own processes, as on any PC).
#: - static_peers: no multicast on the link; each PC discovers only itself (LOCALHOST) and
#:   the other PC's address (ROS_STATIC_PEERS). rmw_fastrtps then uses its own transports
#:   (shared memory + UDPv4) whatever FASTDDS_BUILTIN_TRANSPORTS says.
DISCOVERY = {
    "multicast": lambda exo, lab: (
        dict(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4"),
        dict(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")),
    "static_peers": lambda exo, lab: (
        dict(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=lab.address),
        dict(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=exo.address)),
}


def commands(bag: Path) -> dict[str, list[str]]:
    """The four nodes as exo_experiment starts them for a recorded lockstep run."""
    cfg = config_dir()
    sim = ["-p", "use_sim_time:=true"]
    return {
        "recorder": [sys.executable, "-m", "exo_afoftsmc.bags.record", "--output", str(bag),
                     "--ros-args", *sim],
        "reference": [sys.executable, "-m", "exo_reference.node", "--ros-args",
                      "--params-file", str(cfg / "reference.yaml"),
                      "-p", f"duration:={DURATION_S + 0.1}", *sim],
        # Waits for the recorder on its outputs, so the bag holds what crossed the veth.
        "controller": [sys.executable, "-m", "exo_afoftsmc.controller.node", "--ros-args",
                       "--params-file", str(cfg / f"{CONTROLLER}.yaml"),
                       "-p", "recorders:=1", *sim],
        # Starts once the controller and the recorder subscribe /joint_states, and the three
        # sim-time nodes /clock.
        "plant": [sys.executable, "-m", "exo_plant_sim.node", "--ros-args",
                  "--params-file", str(cfg / "plant_sim.yaml"),
                  "--params-file", str(case_file(CASE)),
                  "-p", "min_subscribers:=2", "-p", "clock_subscribers:=3",
                  "-p", f"duration:={DURATION_S}"],
    }


def shm_segments(pid: int) -> set[str]:
    """Fast DDS shared-memory segments mapped by process ``pid``."""
    maps = Path(f"/proc/{pid}/maps").read_text()
    return {line.split()[-1] for line in maps.splitlines() if "/dev/shm/fastrtps" in line}


def run_loop(where: dict[str, Host], out: Path) -> dict[str, object]:
    """Runs the four nodes, each on the host ``where`` gives; returns the bag and facts."""
    cmds = commands(out / "bag")
    procs: dict[str, subprocess.Popen] = {}
    t0 = time.monotonic()
    try:
        def start(role: str) -> subprocess.Popen:
            procs[role] = spawn(where[role].wrap(cmds[role]), where[role].env,
                                out / f"{role}.log")
            return procs[role]

        wait_for_line(start("recorder"), r"recording to")
        start("reference")
        start("controller")
        plant = start("plant")
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while plant.poll() is None:
            dead = [r for r, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                why = (f"{', '.join(dead)} exited during the run" if dead else
                       f"the run did not complete within {RUN_TIMEOUT_S} s")
                raise AssertionError(why + "\n" + "\n".join(
                    f"--- {r}.log\n{read_log(p)[-3000:]}" for r, p in procs.items()))
            time.sleep(0.05)
        assert plant.returncode == 0, \
            f"plant exited with {plant.returncode}:\n{read_log(plant)[-4000:]}"
        assert f"finished {STEPS} steps" in read_log(plant), read_log(plant)[-4000:]
        wall = time.monotonic() - t0
        for role in ("controller", "reference", "recorder"):
            assert procs[role].poll() is None, f"{role} died:\n{read_log(procs[role])[-4000:]}"
        shm = shm_segments(procs["controller"].pid)
        for role in ("controller", "reference", "recorder"):   # as exo_experiment accepts
            assert stop(procs[role]) in (0, -signal.SIGINT), \
                f"{role} on SIGINT:\n{read_log(procs[role])[-4000:]}"
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {"bag": read_bag(out / "bag"), "path": out / "bag", "wall": wall, "shm": shm}


def payload_bytes(bag: Path, topics: tuple[str, ...]) -> int:
    """Total serialized (CDR) size of the recorded messages on ``topics``."""
    return sum(len(m.data) for m in read_raw(bag, list(topics)))


@pytest.mark.parametrize("discovery", sorted(DISCOVERY))
def test_controller_on_another_host_runs_the_same_loop(tmp_path, capsys, discovery):
    with two_hosts(tmp_path, multicast=discovery == "multicast") as (exo, lab):
        domain = domain_id_for(f"two-hosts-{discovery}")
        exo_settings, lab_settings = DISCOVERY[discovery](exo, lab)
        exo.env, lab.env = node_env(domain, **exo_settings), node_env(domain, **lab_settings)
        check_two_host_loop(exo, lab, tmp_path, capsys, discovery)


def check_two_host_loop(exo: Host, lab: Host, tmp_path: Path, capsys, discovery: str) -> None:
    # The reference: every node on the lab PC.
    start = exo.counters()
    one = run_loop(dict.fromkeys(("recorder", "reference", "controller", "plant"), lab),
                   tmp_path / "one_host")

    # The controller on the exoskeleton PC, the rest on the lab PC.
    before = exo.counters()
    idle_rx = before[0] - start[0]       # the lab's discovery traffic only
    two = run_loop({"recorder": lab, "reference": lab, "controller": exo, "plant": lab},
                   tmp_path / "two_hosts")
    after = exo.counters()
    rx, tx = after[0] - before[0], after[1] - before[1]

    # The run completed with one state per step, recorded on the lab PC.
    bag = two["bag"]
    for run in (one, two):
        np.testing.assert_array_equal(stamps(run["bag"]["/joint_states"]),
                                      np.arange(STEPS) * T_NS)

    # Bit-identical to the one-host run (effort is the torque applied, i.e. the controller's
    # command of the step before), and the offline loop's trajectory.
    for field in ("position", "velocity", "effort"):
        np.testing.assert_array_equal(by_name(bag["/joint_states"], field, JOINTS),
                                      by_name(one["bag"]["/joint_states"], field, JOINTS),
                                      err_msg=field)
    offline = load_scenario(CONTROLLER, CASE, duration=DURATION_S).run()
    np.testing.assert_allclose(by_name(bag["/joint_states"], "position", JOINTS),
                               offline.x[:, :2], atol=1e-9)
    np.testing.assert_allclose(by_name(bag["/joint_states"], "velocity", JOINTS),
                               offline.x[:, 2:], atol=1e-7)

    # The data crossed the veth: at least the payload that had to (RTPS, UDP, IP and
    # Ethernet headers, heartbeats and acknowledgements come on top).
    must_rx = payload_bytes(two["path"], TO_CONTROLLER)
    must_tx = payload_bytes(two["path"], FROM_CONTROLLER)
    assert rx >= must_rx, f"exoskeleton PC received {rx} B over the veth, < {must_rx} B of states"
    assert tx >= must_tx, f"exoskeleton PC sent {tx} B over the veth, < {must_tx} B of commands"
    # The veth is the only way between the two PCs (own network namespaces, own /dev/shm), so
    # the completed run already proves the loop crossed it. With multicast discovery the
    # counters also measure the loop rather than background traffic: while the controller ran
    # on the lab PC, the exoskeleton end saw far less (the lab's SPDP multicast). (Static peers
    # are chattier: each lab process announces itself to 32 ports of the peer address.)
    if discovery == "multicast":
        assert idle_rx < must_rx, f"{idle_rx} B reached the idle exoskeleton PC over the veth"
        # FASTDDS_BUILTIN_TRANSPORTS=UDPv4 is honoured by this Fast DDS build (and the lab PC's
        # controller of the one-host run, with default transports, did use shared memory).
        assert not two["shm"], f"the controller mapped shared memory: {two['shm']}"
        assert one["shm"], "a node with the default transports mapped no shared memory"

    with capsys.disabled():
        print(f"\n  {discovery}: one-host run {one['wall']:.1f} s, two-host run "
              f"{two['wall']:.1f} s wall; exoskeleton veth rx {rx} B (payload {must_rx} B), tx {tx} B "
              f"(payload {must_tx} B); rx during the one-host run {idle_rx} B"
              + ("" if discovery == "multicast" else
                 f"; multicast datagrams dropped on the link "
                 f"{multicast_dropped(exo) + multicast_dropped(lab)}"))
