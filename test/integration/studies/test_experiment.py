"""exo_experiment: the runner's clean-up when a node fails, on Ctrl-C, and its command line."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import domain_id_for, read_bag, ros_env, stamps, wait_until


def run_processes(marker: str) -> list[int]:
    """PIDs of live processes whose environment carries EXO_RUN_ID=marker."""
    found = []
    needle = f"EXO_RUN_ID={marker}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes()
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        if state != "Z" and needle in env.split(b"\0"):
            found.append(int(entry.name))
    return found


def experiment_cmd(out: Path, domain: int, *args: str) -> list[str]:
    return [sys.executable, "-m", "exo_afoftsmc.studies.experiment", "--output", str(out),
            "--domain-id", str(domain), "--no-report", *args]


def test_a_node_failing_at_start_is_named_and_nothing_is_left(tmp_path):
    domain = domain_id_for("experiment-bad-param")
    proc = subprocess.run(experiment_cmd(tmp_path, domain, "--controller", "afoftsmc",
                                         "-p", "controller:afoftsmc.alpha=1.5"),
                          env=ros_env(domain), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert "controller (exo_controller) exited with code 2" in proc.stderr
    assert "afoftsmc.alpha" in proc.stderr
    assert run_processes(str(tmp_path.resolve())) == []


def test_a_node_killed_mid_run_is_reported_and_the_rest_stopped(tmp_path):
    domain = domain_id_for("experiment-kill")
    marker = str(tmp_path.resolve())
    runner = subprocess.Popen(experiment_cmd(tmp_path, domain, "--controller", "csmc",
                                             "--duration", "120"),
                              env=ros_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    plant_log = tmp_path / "logs" / "csmc_nominal" / "plant.log"
    wait_until(lambda: plant_log.exists() and "progress:" in plant_log.read_text(), 180,
               "the plant to make progress", runner)
    ctl = [p for p in run_processes(marker)
           if b"exo_afoftsmc.controller.node" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(ctl) == 1
    os.kill(ctl[0], signal.SIGKILL)
    out, err = runner.communicate(timeout=300)
    assert runner.returncode == 1
    assert "controller (exo_controller) exited with code -9" in err
    assert run_processes(marker) == []
    bag = tmp_path / "csmc_nominal"
    assert (bag / "metadata.yaml").exists(), "the recorder must close the bag when a node fails"


def test_ctrl_c_stops_every_node_and_closes_the_bag(tmp_path):
    domain = domain_id_for("experiment-sigint")
    marker = str(tmp_path.resolve())
    runner = subprocess.Popen(experiment_cmd(tmp_path, domain, "--controller", "ftsmc",
                                             "--duration", "120"),
                              env=ros_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    plant_log = tmp_path / "logs" / "ftsmc_nominal" / "plant.log"
    wait_until(lambda: plant_log.exists() and "progress:" in plant_log.read_text(), 180,
               "the plant to make progress", runner)
    runner.send_signal(signal.SIGINT)
    out, err = runner.communicate(timeout=300)
    assert runner.returncode == 130
    assert "interrupted" in err
    assert run_processes(marker) == []
    assert (tmp_path / "ftsmc_nominal" / "metadata.yaml").exists()


@pytest.mark.parametrize("args,message", [
    (["--case", "nosuchcase"], "unknown case 'nosuchcase'"),
    (["--duration", "-1"], "--duration must be > 0"),
    (["-p", "plant=duration"], "NODE:NAME=VALUE with NODE one of"),
    (["--controller", "pid"], "invalid choice"),
    (["--foxglove", "70000"], "--foxglove PORT must be in [0, 65535]"),
])
def test_bad_command_line_exits_2(tmp_path, args, message):
    proc = subprocess.run([sys.executable, "-m", "exo_afoftsmc.studies.experiment", "--output",
                           str(tmp_path), *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr


def test_foxglove_runs_alongside_the_nodes_and_stops_with_them(tmp_path):
    """``--foxglove``: the bridge serves during the run, the recorder still misses nothing (the
    controller and the plant wait for both listeners), and no process is left afterwards."""
    domain = domain_id_for("experiment-foxglove")
    proc = subprocess.run(experiment_cmd(tmp_path, domain, "--controller", "csmc",
                                         "--duration", "0.3", "--foxglove", "0"),
                          env=ros_env(domain), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = (tmp_path / "logs" / "csmc_nominal" / "foxglove.log").read_text()
    assert "serving Foxglove WebSocket on ws://127.0.0.1:" in log
    bag = read_bag(tmp_path / "csmc_nominal")
    assert len(bag["/joint_states"]) == 300
    assert len(bag["/exo_controller/internals"]) == 300
    assert stamps(bag["/joint_states"])[0] == 0         # from the very first state
    assert run_processes(str(tmp_path.resolve())) == []
