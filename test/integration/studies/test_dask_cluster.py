"""exo_experiment --monte-carlo on a real Dask cluster: a `dask scheduler` and two `dask worker`
processes on localhost give the same runs.csv, byte for byte, as the local process pool, and
are stopped cleanly afterwards."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

DASK = Path(sys.executable).with_name("dask")
STUDY = ["--monte-carlo", "6", "--seed", "21", "--duration", "0.3", "--no-sweep", "--no-figures",
         "--variants", "afoftsmc", "csmc", "afoftsmc+predict"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([str(DASK), *args], stdout=open(log, "w"), stderr=subprocess.STDOUT,
                            start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _wait_for(predicate, timeout: float, what: str, procs) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        dead = [p.args for p in procs if p.poll() is not None]
        assert not dead, f"exited while waiting for {what}: {dead}"
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


def _experiment(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "exo_afoftsmc.studies.experiment", *STUDY, *args],
                          capture_output=True, text=True, timeout=600)


@pytest.mark.timeout(600)
def test_a_dask_cluster_gives_the_local_runs_csv(tmp_path):
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = _start(["scheduler", "--host", "127.0.0.1", "--port", str(port),
                        "--no-dashboard"], tmp_path / "scheduler.log")
    procs = [scheduler]
    try:
        _wait_for(lambda: f"127.0.0.1:{port}" in (tmp_path / "scheduler.log").read_text(), 60,
                  "the scheduler", procs)
        for i in range(2):
            procs.append(_start(["worker", address, "--nworkers", "1", "--nthreads", "1",
                                 "--no-dashboard", "--local-directory", str(tmp_path / f"w{i}")],
                                tmp_path / f"worker{i}.log"))
        with Client(address, timeout=30) as client:
            _wait_for(lambda: len(client.scheduler_info()["workers"]) == 2, 120,
                      "two workers", procs)
        cluster = _experiment("--scheduler", address, "--output", str(tmp_path / "cluster"))
        assert cluster.returncode == 0, cluster.stdout + cluster.stderr
        assert f"scheduler {address}" in cluster.stdout
    finally:
        codes = [_stop(p) for p in reversed(procs)]
    local = _experiment("--workers", "2", "--output", str(tmp_path / "local"))
    assert local.returncode == 0, local.stdout + local.stderr
    runs = (tmp_path / "cluster" / "runs.csv").read_bytes()
    assert runs == (tmp_path / "local" / "runs.csv").read_bytes()
    assert runs.count(b"\n") == 1 + 6 * 3
    assert all(p.poll() is not None for p in procs), codes


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path):
    address = f"tcp://127.0.0.1:{_free_port()}"
    result = _experiment("--scheduler", address, "--output", str(tmp_path / "x"))
    assert result.returncode == 2
    assert "cannot reach the scheduler" in result.stderr and address in result.stderr
    assert not (tmp_path / "x").exists()
