"""Shared bench plumbing: the machine, the load, timing statistics, child processes, tables.

Every figure in BENCHMARKS.md is a ratio against a baseline measured in the same run, because
the machines this runs on are shared: absolute times move with the other sessions' load, ratios
of interleaved measurements much less. The load average is sampled before and after each
section and printed with it.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
PYTHON = sys.executable


# ------------------------------------------------------------------ machine and load

def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def git_state() -> str:
    def git(*args: str) -> str:
        out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True)
        return out.stdout.strip()
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return head + (f" + uncommitted changes in {len(dirty.splitlines())} file(s)" if dirty else "")


def machine() -> dict[str, str]:
    return {
        "CPU": cpu_model(),
        "cores (os.cpu_count)": str(os.cpu_count()),
        "kernel": platform.release(),
        "Python": platform.python_version(),
        "numpy": np.__version__,
        "rclpy (ros-jazzy-rclpy wheel)": _version("ros-jazzy-rclpy"),
        "rosbags": _version("rosbags"),
        "mcap": _version("mcap"),
        "RMW": os.environ.get("RMW_IMPLEMENTATION", "default (rmw_fastrtps_cpp)"),
        "code": git_state(),
    }


def loadavg() -> tuple[float, float, float]:
    return os.getloadavg()


def load_text(before: Sequence[float], after: Sequence[float]) -> str:
    return (f"load average (1/5/15 min) before {before[0]:.2f}/{before[1]:.2f}/{before[2]:.2f}, "
            f"after {after[0]:.2f}/{after[1]:.2f}/{after[2]:.2f} on {os.cpu_count()} cores")


# ------------------------------------------------------------------ statistics

def ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def fmt(x: float, digits: int = 1) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    if abs(x) >= 10000:
        return f"{x:,.0f}"
    return f"{x:.{digits}f}"


# ------------------------------------------------------------------ child processes

def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0",
               PYTHONPATH=os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p))
    venv = Path(PYTHON).resolve().parents[1]
    if str(venv) not in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(
            p for p in (str(venv), env.get("AMENT_PREFIX_PATH")) if p)
    env.update(extra)
    return env


def bench_domain(offset: int = 0) -> int:
    """A ROS domain id in [201, 230], away from the tests' [100, 199] and --isolated's [1, 100]."""
    return 201 + (os.getpid() + offset) % 30


@dataclass
class Child:
    """A process this bench started (own session, so its whole group is stopped with it)."""

    args: list[str]
    popen: subprocess.Popen
    log: Path | None = None
    stopped: bool = field(default=False)

    def stop(self, timeout: float = 15.0) -> int:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.popen.pid, signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()
        self.stopped = True
        return self.popen.returncode


_CHILDREN: list[Child] = []


def start(args: Sequence[str], env: dict[str, str], log: Path | None = None,
          capture: bool = False) -> Child:
    """Start ``args`` in its own session; stdout+stderr to ``log`` (or a pipe with ``capture``).

    The working directory is ``env["EXO_BENCH_TREE"]`` when set (``python -m`` puts the working
    directory first on sys.path, ahead of the editable install: that is how a baseline code
    tree is run), else the repository."""
    out = subprocess.PIPE if capture else (open(log, "wb") if log else subprocess.DEVNULL)
    try:
        popen = subprocess.Popen(list(args), env=env, stdout=out,
                                 stderr=subprocess.STDOUT if not capture else subprocess.PIPE,
                                 stdin=subprocess.DEVNULL, start_new_session=True,
                                 text=capture or None, cwd=env.get("EXO_BENCH_TREE", REPO))
    finally:
        if log and not capture:
            out.close()
    child = Child(list(args), popen, log)
    _CHILDREN.append(child)
    return child


def stop_all() -> None:
    """Stop every child still running (by its own process group, never by name)."""
    for child in reversed(_CHILDREN):
        child.stop(timeout=5.0)


@contextlib.contextmanager
def children() -> Iterator[None]:
    try:
        yield
    finally:
        stop_all()


def run_json(args: Sequence[str], env: dict[str, str], timeout: float) -> dict:
    """Run a child that prints one JSON object as its last stdout line; stopped on timeout."""
    child = start(args, env, capture=True)
    try:
        out, err = child.popen.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        child.stop(timeout=5.0)
        raise RuntimeError(f"{' '.join(args[:4])} ... timed out after {timeout:.0f} s") from None
    if child.popen.returncode != 0:
        raise RuntimeError(f"{' '.join(args[:4])} ... exited {child.popen.returncode}:\n"
                           + "\n".join((err or out or "").splitlines()[-15:]))
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"{' '.join(args[:4])} ... printed no result:\n{out[-2000:]}\n{err[-2000:]}")
    return json.loads(lines[-1])


# ------------------------------------------------------------------ report

@dataclass
class Section:
    """One part of BENCHMARKS.md: a title, prose, tables, and whether each target was met."""

    key: str
    title: str
    lines: list[str] = field(default_factory=list)
    targets: list[tuple[str, str, bool | None]] = field(default_factory=list)
    load: str = ""

    def text(self, line: str = "") -> None:
        self.lines.append(line)

    def table(self, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
        self.lines.append("| " + " | ".join(header) + " |")
        self.lines.append("|" + "|".join("---" for _ in header) + "|")
        for row in rows:
            self.lines.append("| " + " | ".join(str(c) for c in row) + " |")
        self.lines.append("")

    def target(self, what: str, measured: str, met: bool | None) -> None:
        """``met`` None: not measurable here (say why in ``measured``)."""
        self.targets.append((what, measured, met))

    def markdown(self) -> str:
        out = [f"## {self.title}", ""]
        if self.load:
            out += [f"_{self.load}_", ""]
        out += self.lines
        return "\n".join(out).rstrip() + "\n"


def verdict(met: bool | None) -> str:
    return {True: "met", False: "**missed**", None: "not measured"}[met]
