"""Real-time execution options of the loop's thread, as ros2_control's controller_manager
offers them (``thread_priority``, ``lock_memory``, ``cpu_affinity``), plus garbage-collector
control for a Python loop.

- ``thread_priority`` 1–99: SCHED_FIFO at that priority for the calling thread (the one that
  spins the executor); 0 leaves the scheduler alone. Where the process may not (no
  CAP_SYS_NICE, RLIMIT_RTPRIO too low) the thread stays as it was and one warning says why.
- ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so that no page of the process is
  paged out and no later page fault goes to disk; refused with a warning where RLIMIT_MEMLOCK
  or the privileges do not allow it.
- ``cpu_affinity``: the CPUs the thread may run on, as a Linux CPU list ("1", "0,2", "2-3";
  "" = any), checked against the CPUs this process may use.
- ``gc``: ``default`` or ``freeze``: after start-up, one full collection and then
  ``gc.freeze()``, which moves every object alive to a permanent generation that collections
  never scan again: no collection inside the loop walks the start-up heap (the nodes, numpy,
  rclpy), so the loop's own garbage is collected in the young generations only, in tens of µs.

Pure standard library, no rclpy: the nodes call :func:`apply` once, from the thread that will
spin, and log what it returns.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.param_spec import ParamSpec

GC_MODES = ("default", "freeze")
_MCL_CURRENT, _MCL_FUTURE = 1, 2


#: The node parameters (controller, and the plant as a ros2_control robot), named as
#: controller_manager names them.
REALTIME_PARAMS = [
    ParamSpec("thread_priority", 0, "0 = normal scheduling | 1-99: SCHED_FIFO priority of the "
              "thread that runs the loop (one warning and normal scheduling where not permitted)",
              0, 99),
    ParamSpec("lock_memory", False, "mlockall(MCL_CURRENT | MCL_FUTURE): no page of the process "
              "paged out (one warning where RLIMIT_MEMLOCK does not allow it)"),
    ParamSpec("cpu_affinity", "", 'CPUs the loop\'s thread may run on, a Linux CPU list ("1", '
              '"0,2", "2-3"; "" = any)'),
    ParamSpec("gc", "default", "default | freeze: after start-up, collect once and gc.freeze(), "
              "so that no collection in the loop walks the start-up heap", choices=GC_MODES),
]


def realtime_config(p) -> "RealtimeConfig":
    return RealtimeConfig(**{s.name: p[s.name] for s in REALTIME_PARAMS})


def parse_cpu_list(text: str, name: str = "cpu_affinity") -> tuple[int, ...]:
    """"0,2-3" → (0, 2, 3); "" → () (any CPU). ParameterError naming ``name`` otherwise."""
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ParameterError(name, 'a CPU list such as "1", "0,2" or "2-3" ("" = any CPU)',
                                 text) from None
        if first < 0 or last < first:
            raise ParameterError(name, "CPU numbers >= 0, ranges low-high", text)
        cpus.update(range(first, last + 1))
    if text.strip() and not cpus:
        raise ParameterError(name, 'a CPU list such as "1", "0,2" or "2-3" ("" = any CPU)', text)
    return tuple(sorted(cpus))


@dataclass(frozen=True)
class RealtimeConfig:
    thread_priority: int = 0
    lock_memory: bool = False
    cpu_affinity: str = ""
    gc: str = "default"

    def __post_init__(self) -> None:
        if isinstance(self.thread_priority, bool) or not isinstance(self.thread_priority, int) \
                or not 0 <= self.thread_priority <= 99:
            raise ParameterError("thread_priority", "0 (off) or a SCHED_FIFO priority 1-99",
                                 self.thread_priority)
        if self.gc not in GC_MODES:
            raise ParameterError("gc", "one of " + " | ".join(GC_MODES), self.gc)
        allowed = os.sched_getaffinity(0)
        outside = sorted(set(self.cpus) - allowed)
        if outside:
            raise ParameterError("cpu_affinity", f"CPUs this process may use ({sorted(allowed)})",
                                 self.cpu_affinity)

    @property
    def cpus(self) -> tuple[int, ...]:
        return parse_cpu_list(self.cpu_affinity)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def apply(config: RealtimeConfig) -> tuple[dict[str, str], list[str]]:
    """Apply ``config`` to the calling thread (and, for memory and gc, the process).

    Returns ``(applied, warnings)``: what is now in force per option, and one sentence per
    option that was asked for and could not be applied (the thread then runs as before)."""
    applied: dict[str, str] = {}
    warnings: list[str] = []
    if config.thread_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.thread_priority))
            applied["thread_priority"] = f"SCHED_FIFO {config.thread_priority}"
        except OSError as exc:
            applied["thread_priority"] = "not applied"
            warnings.append(f"thread_priority {config.thread_priority}: SCHED_FIFO refused "
                            f"({exc.strerror}); the loop runs at normal priority (needs "
                            f"CAP_SYS_NICE or an RLIMIT_RTPRIO of at least that, e.g. "
                            f"limits.conf rtprio)")
    if config.lock_memory:
        libc = _libc()
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            applied["lock_memory"] = "mlockall(MCL_CURRENT | MCL_FUTURE)"
        else:
            err = ctypes.get_errno()
            applied["lock_memory"] = "not applied"
            warnings.append(f"lock_memory: mlockall refused ({os.strerror(err)}); memory stays "
                            f"pageable (raise RLIMIT_MEMLOCK, e.g. limits.conf memlock)")
    if config.cpus:
        try:
            os.sched_setaffinity(0, config.cpus)
            applied["cpu_affinity"] = ",".join(map(str, config.cpus))
        except OSError as exc:
            applied["cpu_affinity"] = "not applied"
            warnings.append(f"cpu_affinity {config.cpu_affinity!r}: refused ({exc.strerror})")
    if config.gc == "freeze":
        gc.collect()
        gc.freeze()
        applied["gc"] = f"frozen ({gc.get_freeze_count()} objects)"
    return applied, warnings


def restore() -> None:
    """Normal scheduling and an unfrozen heap again, before the node is torn down: the
    middleware's shutdown (its threads joining, its objects freed) then runs as it was written
    to, not under a SCHED_FIFO thread that preempts its own helper threads."""
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    if gc.get_freeze_count():
        gc.unfreeze()
