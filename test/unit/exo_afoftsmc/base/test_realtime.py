"""Real-time execution options (exo_afoftsmc/base/realtime.py), applied in a child process so that
the test runner's own scheduling is never changed; read back from the kernel (/proc,
sched_getscheduler, sched_getaffinity), not from what the module reports."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.realtime import RealtimeConfig, parse_cpu_list

CHILD = """
import gc, json, os, sys
from exo_afoftsmc.base.realtime import RealtimeConfig, apply
if len(sys.argv) > 2:                  # become an unprivileged user (after the imports)
    os.setgroups([]); os.setgid(int(sys.argv[2])); os.setuid(int(sys.argv[2]))
applied, warnings = apply(RealtimeConfig(**json.loads(sys.argv[1])))
status = dict(line.split(":", 1) for line in open("/proc/self/status"))
print(json.dumps({"applied": applied, "warnings": warnings,
                  "policy": os.sched_getscheduler(0), "priority": os.sched_getparam(0).sched_priority,
                  "cpus": sorted(os.sched_getaffinity(0)), "locked_kb": int(status["VmLck"].split()[0]),
                  "frozen": gc.get_freeze_count()}))
"""
NOBODY = 65534


def run_child(as_user: int | None = None, **options) -> dict:
    user = [] if as_user is None else [str(as_user)]
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(options), *user],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_cpu_list_parsing():
    assert parse_cpu_list("") == ()
    assert parse_cpu_list("0, 2-3") == (0, 2, 3)
    assert parse_cpu_list("1-1") == (1,)
    for bad in ("a", "3-1", "-1", ",", "1-"):
        with pytest.raises(ParameterError, match="cpu_affinity"):
            parse_cpu_list(bad)


def test_invalid_options_are_refused_with_their_name():
    with pytest.raises(ParameterError, match="thread_priority"):
        RealtimeConfig(thread_priority=100)
    with pytest.raises(ParameterError, match="gc"):
        RealtimeConfig(gc="off")
    missing = max(os.sched_getaffinity(0)) + 1
    with pytest.raises(ParameterError, match="cpu_affinity.*CPUs this process may use"):
        RealtimeConfig(cpu_affinity=str(missing))


def test_defaults_change_nothing():
    out = run_child()
    assert out["applied"] == {} and out["warnings"] == []
    assert out["policy"] == os.SCHED_OTHER and out["frozen"] == 0
    assert out["cpus"] == sorted(os.sched_getaffinity(0))


@pytest.mark.skipif(os.geteuid() != 0, reason="the options need root here (sessions and CI run as root)")
def test_each_option_is_in_force_after_apply():
    cpu = min(os.sched_getaffinity(0))
    out = run_child(thread_priority=20, lock_memory=True, cpu_affinity=str(cpu), gc="freeze")
    assert out["warnings"] == []
    assert (out["policy"], out["priority"]) == (os.SCHED_FIFO, 20)
    assert out["cpus"] == [cpu]
    assert out["locked_kb"] > 10_000          # the interpreter, numpy: tens of MB locked
    assert out["frozen"] > 10_000


@pytest.mark.skipif(os.geteuid() != 0, reason="dropping to an unprivileged user needs root")
def test_without_privileges_each_option_falls_back_with_one_warning():
    out = run_child(as_user=NOBODY, thread_priority=20, lock_memory=True)
    assert out["policy"] == os.SCHED_OTHER
    assert out["applied"] == {"thread_priority": "not applied", "lock_memory": "not applied"}
    assert len(out["warnings"]) == 2
    assert "thread_priority 20: SCHED_FIFO refused" in out["warnings"][0]
    assert "lock_memory: mlockall refused" in out["warnings"][1]


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root here")
def test_restore_returns_to_normal_scheduling_and_an_unfrozen_heap():
    proc = subprocess.run([sys.executable, "-c", """
import gc, os
from exo_afoftsmc.base.realtime import RealtimeConfig, apply, restore
apply(RealtimeConfig(thread_priority=20, gc="freeze"))
assert os.sched_getscheduler(0) == os.SCHED_FIFO and gc.get_freeze_count() > 0
restore()
print(os.sched_getscheduler(0), gc.get_freeze_count())
"""], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [str(os.SCHED_OTHER), "0"]
