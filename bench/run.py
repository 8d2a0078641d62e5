"""exo_afoftsmc benchmarks: measure, and write BENCHMARKS.md.

    python bench/run.py [--quick] [--only SECTION ...] [--before REV] [--output FILE]
                        [--keep DIR] [--domain-id N]

Sections: laws (controller compute per step), offline (the loop without middleware),
controller (the node's state → command path, bench/controller_path.py), lockstep (the loop over
topics, separate processes, against a bare ping-pong), composed (the three nodes in one
process), realtime (1 kHz wall clock), robot (exo_controller against the plant as a
ros2_control robot, with the real-time options), recorder, analyzer, foxglove (the lockstep
loop with and without the exo_foxglove live view, bench/foxglove_overhead.py). ``--quick`` shortens
every run (for a smoke test; figures are noisier). ``--before REV`` also measures the code
with the hot-path files (HOT_PATH below) as they were at REV, everything else as in the
working tree, alternately with the current code: the before/after section.

Every figure is a ratio against a baseline measured in the same run (the machines are shared);
the load average is printed with each section. Plain script, no timed assertions: nothing
here fails because the machine is slow. Sections not run this time are kept from FILE, each
with its own date and load line; the hand-written notes between ``<!-- notes -->`` markers
are kept as well.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import bags  # noqa: E402
import foxglove_overhead  # noqa: E402
import studies  # noqa: E402
import rosloop  # noqa: E402
from common import (BENCH, PYTHON, REPO, Section, bench_domain, children, fmt, load_text,  # noqa: E402
                    loadavg, machine, ratio, ros_env, run_json, verdict)

SECTIONS = ("laws", "offline", "controller", "lockstep", "composed", "realtime", "robot",
            "bags", "recorder", "analyzer", "foxglove", "studies")
#: The core hot-path files this benchmark work may edit (``--before`` takes them from REV).
#: (exo_reference/gait.py left the list when the gait-file work changed its interface: a
#: ``--before`` older than that would mix two versions.)
HOT_PATH = ("exo_afoftsmc/control/sliding_mode.py", "exo_afoftsmc/control/fractional.py",
            "exo_afoftsmc/base/dynamics.py", "exo_reference/trajectory.py",
            "exo_afoftsmc/controller/node.py", "exo_afoftsmc/controller/reference_input.py",
            "exo_afoftsmc/ros/ros_io.py", "exo_afoftsmc/control/safety.py")
PACKAGES = ("exo_afoftsmc", "exo_plant_sim", "exo_reference", "config")
#: Middleware deliveries (one publish reaching one subscriber) per lockstep step, 4 processes.
#: /joint_states to controller and recorder, the effort command to plant and recorder, the
#: internals to the recorder, and /clock (every 10 steps) to reference, controller, recorder.
#: (No Float64MultiArray: its only subscriber is the recorder, so the controller does not send it.)
DELIVERIES_PER_STEP = 5.3
#: What-if lockstep runs with existing parameters (full mode): who pays for which message.
ABLATIONS = (
    ("reference without sim time (no /clock to it)",
     ("reference:use_sim_time=false", "plant:clock_subscribers=2")),
    ("controller publish_internals=false", ("controller:publish_internals=false",)),
)
#: the controller's final zero torque on stopping is published this many times (controller_node)
FINAL_SENDS = 3
CORE_LAWS = ("csmc", "ftsmc", "afoftsmc L=100", "afoftsmc L=1000", "afoftsmc L=3000")


# ------------------------------------------------------------------ code trees

def before_tree(rev: str, where: Path) -> Path:
    """The working tree's packages with the HOT_PATH files as of ``rev``."""
    tree = where / f"before_{rev[:12]}"
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    for path in HOT_PATH:
        old = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=REPO, capture_output=True)
        if old.returncode == 0:
            (tree / path).write_bytes(old.stdout)
    return tree


def env_factory(tree: Path | None):
    def env_for(domain: int) -> dict[str, str]:
        if tree is None:
            return ros_env(domain)
        return ros_env(domain, PYTHONPATH=str(tree), EXO_BENCH_TREE=str(tree))
    return env_for


def core_json(trees: dict[str, Path], quick: bool, only: list[str]) -> dict:
    args = [PYTHON, str(BENCH / "core.py"), "--only", *only]
    if quick:
        args.append("--quick")
    for name, tree in trees.items():
        args += ["--tree", f"{name}={tree}"]
    return run_json(args, ros_env(0), timeout=3600)


# ------------------------------------------------------------------ sections

class Bench:
    def __init__(self, args: argparse.Namespace, work: Path) -> None:
        self.args = args
        self.quick = args.quick
        self.work = work
        self.domain = args.domain_id if args.domain_id is not None else bench_domain()
        self.env_for = env_factory(None)
        self.before = before_tree(args.before, work) if args.before else None
        self.sections: list[Section] = []
        self.bag_for_analyzer: Path | None = None
        self.core_res: dict | None = None
        self.floor: dict | None = None

    def saved_us_per_step(self) -> float | None:
        """µs per lockstep step the hot-path edits save (core figures, this run)."""
        res = self.core_res
        if not res or "before" not in res.get("parts", {}):
            return None
        def saving(now: dict, old: dict) -> float:
            # before = now × (before / now), the block-by-block ratio of the same run
            return now["median"] * (old["ratio_to_now"] - 1.0)
        names = ("plant.step (RK4, 10 sub-steps)", "TrajectorySampler.sample (controller node)")
        saved = sum(saving(res["parts"]["now"][n], res["parts"]["before"][n]) for n in names)
        law = "afoftsmc L=100"   # the shipped afoftsmc.yaml memory
        return saved + saving(res["laws"]["now"][law], res["laws"]["before"][law])

    def failed(self, key: str, exc: Exception) -> None:
        """A section that could not be measured says why (its partial text is dropped)."""
        print(f"bench: {key} failed: {exc}", flush=True)
        self.sections = [s for s in self.sections if s.key != key]
        s = self.section(key, f"{key}: not measured in the last run")
        s.text("The run failed:")
        s.text()
        s.text("```")
        s.text(f"{type(exc).__name__}: {exc}"[-3000:])
        s.text("```")
        self.close(s)

    def section(self, key: str, title: str) -> Section:
        s = Section(key, title)
        s.started = loadavg()
        self.sections.append(s)
        return s

    def close(self, s: Section) -> None:
        s.load = (f"measured {datetime.now().isoformat(timespec='minutes')}; "
                  + load_text(s.started, loadavg()))

    # ---------------------------------------------------------- laws + offline (core)
    def core(self, want: list[str]) -> None:
        only = (["laws", "parts"] if "laws" in want else []) + (
            ["offline"] if "offline" in want else [])
        trees = {"now": REPO}
        if self.before is not None:
            trees["before"] = self.before
            only.append("parity")
        s_laws = self.section("laws", "Controller compute per step") if "laws" in want else None
        s_off = self.section("offline", "Offline loop (no middleware)") if "offline" in want else None
        res = core_json(trees, self.quick, only)
        self.core_res = res
        if s_laws:
            self.write_laws(s_laws, res)
            self.close(s_laws)
        if s_off:
            self.write_offline(s_off, res)
            self.close(s_off)
        if "parity" in res:
            self.write_parity(res["parity"]["before"])

    def write_laws(self, s: Section, res: dict) -> None:
        laws = res["laws"]["now"]
        prev = res["laws"].get("before")
        s.text("`u = law.step(x, ref)` per call, on the states and references of the paper's "
               "nominal 3 s run (`bench/core.py`); the five laws (of both code trees, with "
               "`--before`) run round-robin in blocks of 500 calls in one process, so that they "
               "share the machine's load; a ratio is the median over blocks of the per-block "
               "median ratio (*after / before*: the working tree against the HOT_PATH files "
               "as of the `--before` revision, block by block; the two trees' overall medians "
               "are not compared, the load moves between blocks). Wall time per call: the p99 "
               "includes the scheduler's preemptions on this shared machine.")
        s.text()
        head = ["law", "median µs", "p99 µs", "ratio to CSMC (median)"]
        if prev:
            head += ["after / before (median)"]
        rows = []
        for name in CORE_LAWS:
            r = laws[name]
            row = [name, fmt(r["median"]), fmt(r["p99"]), fmt(r["ratio_to_csmc"], 2)]
            if prev:
                row += [fmt(1.0 / prev[name]["ratio_to_now"], 2)]
            rows.append(row)
        s.table(head, rows)
        a = laws["afoftsmc L=1000"]
        s.target("AFOFTSMC L=1000 ≤ 50 µs median", f"{fmt(a['median'])} µs", a["median"] <= 50.0)
        s.target("AFOFTSMC L=1000 ≤ 3× CSMC", f"{fmt(a['ratio_to_csmc'], 2)}×",
                 a["ratio_to_csmc"] <= 3.0)
        base = laws["csmc"]["median"]
        s.text("The parts of one loop step, per call, interleaved the same way (ratio to the "
               "CSMC step measured above):")
        s.text()
        head = ["part", "median µs", "p99 µs", "ratio to CSMC step"]
        if prev:
            head += ["after / before (median)"]
        rows = []
        prev_parts = res["parts"].get("before") if prev else None
        for name, r in res["parts"]["now"].items():
            row = [name, fmt(r["median"]), fmt(r["p99"]), fmt(ratio(r["median"], base), 2)]
            if prev_parts is not None:
                b = prev_parts.get(name)
                row += [fmt(1.0 / b["ratio_to_now"], 2) if b else "–"]
            rows.append(row)
        s.table(head, rows)
        if prev_parts is not None:
            s.text("(GLOperator.push and the safety filter are not edited: their after/before "
                   "ratio shows how evenly the two trees shared the machine.)")
            s.text()

    def write_offline(self, s: Section, res: dict) -> None:
        off = res["offline"]["now"]
        prev = res["offline"].get("before")
        plant = off["plant_only"]["plant"]
        s.text("Steps per second of `closed_loop.run` on the paper's nominal 3 s scenario (best "
               "of a few whole runs, the variants alternated). *law only*: reference sampling + `law.step` over the run's "
               "states; *plant only*: `plant.step` (RK4, 10 sub-steps) over the run's torques; "
               "*with safety filter*: the controller `load_scenario(...).build()` returns now "
               "(law + safety chain). Ratios against the plant-only rate of the same run.")
        s.text()
        head = ["law", "loop steps/s", "law only", "plant only", "loop with safety filter",
                "loop / plant only"]
        if prev:
            head += ["before: loop steps/s", "after / before"]
        rows = []
        for name in CORE_LAWS:
            loop = off["loop"][name]
            row = [name, fmt(loop, 0), fmt(off["law_only"][name], 0), fmt(plant, 0),
                   fmt(off["with_controller"].get(name), 0) if off["with_controller"] else "–",
                   fmt(ratio(loop, plant), 2)]
            if prev:
                b = prev["loop"][name]
                row += [fmt(b, 0), fmt(ratio(loop, b), 2)]
            rows.append(row)
        s.table(head, rows)
        c, a = off["loop"]["csmc"], off["loop"]["afoftsmc L=1000"]
        s.target("offline loop CSMC ≥ 100 000 steps/s", f"{fmt(c, 0)} steps/s "
                 f"(law only {fmt(off['law_only']['csmc'], 0)}, plant only {fmt(plant, 0)})",
                 c >= 100_000)
        s.target("offline loop AFOFTSMC L=1000 ≥ 30 000 steps/s",
                 f"{fmt(a, 0)} steps/s (law only {fmt(off['law_only']['afoftsmc L=1000'], 0)})",
                 a >= 30_000)
        s.text("Growth with duration (steps/s; ratio to the 1 s run — flat means O(1) per step, "
               "no history growing with time):")
        s.text()
        durs = list(next(iter(off["duration"].values())).keys())
        rows = []
        for name, by_d in off["duration"].items():
            first = by_d[durs[0]]
            rows.append([name] + [f"{fmt(by_d[d], 0)} ({fmt(ratio(by_d[d], first), 2)})"
                                  for d in durs])
        s.table(["law"] + [f"{float(d):g} s" for d in durs], rows)
        s.text("Growth with the GL memory L (AFOFTSMC, 3 s; ratio to L = 100):")
        s.text()
        mem = off["memory"]
        first = mem[next(iter(mem))]
        s.table(["L"] + list(mem), [["steps/s"] + [fmt(v, 0) for v in mem.values()],
                                    ["ratio to L=100"] + [fmt(ratio(v, first), 2)
                                                          for v in mem.values()]])

    def write_parity(self, diffs: dict[str, float]) -> None:
        s = self.section("parity", "Hot-path edits: outputs before and after")
        rows = [[key, "bit-identical" if d == 0.0 else f"max abs difference {d:.3g}"]
                for key, d in diffs.items()]
        s.text(f"The HOT_PATH files as of `{self.args.before}` against the working tree, "
               "everything else the same: each law's offline run (state x, torque u, every "
               "internal signal; 1 s) on several cases and options, and the controller's "
               "trajectory sampler at three point spacings.")
        s.text()
        s.table(["output", "before vs after"], rows)
        self.close(s)

    # ---------------------------------------------------------- lockstep
    def floor_runs(self, count: int) -> dict:
        return rosloop.pingpong(self.domain, self.env_for, count)

    def lockstep(self) -> None:
        s = self.section("lockstep", "Lockstep loop over topics (separate processes)")
        duration = 3.0 if self.quick else 10.0
        count = 3000 if self.quick else 10000
        laws = ("afoftsmc",) if self.quick else ("afoftsmc", "csmc", "ftsmc")
        floors, runs = [], []
        for law in laws:
            floors.append(self.floor_runs(count))
            out = self.work / f"lockstep_{law}"
            res = rosloop.experiment(law, "nominal", duration, self.domain, self.env_for, out)
            res.update(law=law, tag="now", record=True)
            runs.append(res)
            if law == "afoftsmc":
                self.bag_for_analyzer = Path(res["bag"])
        floors.append(self.floor_runs(count))
        pairs = []
        if self.before is not None:
            # before/after of the hot-path edits: AFOFTSMC runs alternated, same load
            for i in range(1 if self.quick else 4):
                pair = {}
                order = (("before", self.before), ("now", None))
                for tag, tree in (order if i % 2 == 0 else order[::-1]):   # ABBA: no drift bias
                    out = self.work / f"lockstep_pair{i}_{tag}"
                    pair[tag] = rosloop.experiment("afoftsmc", "nominal", duration,
                                                   self.domain, env_factory(tree), out)
                pairs.append(pair)
        out = self.work / "lockstep_norecord"
        res = rosloop.experiment("afoftsmc", "nominal", duration, self.domain, self.env_for, out,
                                 record=False)
        res.update(law="afoftsmc", tag="now", record=False)
        runs.append(res)
        if not self.quick:
            # what-if runs, existing parameters only: who pays for which message
            for what, params in ABLATIONS:
                out = self.work / f"lockstep_{what.split()[0]}"
                res = rosloop.experiment("afoftsmc", "nominal", duration, self.domain,
                                         self.env_for, out, params=params)
                res.update(law="afoftsmc", tag="now", record=True, what=what)
                runs.append(res)
            floors.append(self.floor_runs(count))
        single = None
        if not self.quick:
            single = rosloop.pingpong(self.domain, self.env_for, count // 2, executor="single")
        floor = _median_floor(floors)
        self.floor = floor
        s.text(f"Real-time factor (simulated s per wall s) of the lockstep loop, {duration:g} s "
               "simulated, nominal case: `exo_experiment` with the recorder, reference, "
               "controller and plant as separate processes, timed from the plant's 'starting "
               "at' to its 'finished' log line (start-up excluded). Floor: `bench/pingpong.py`, "
               "a bare two-process JointState ping-pong with the same QoS and executor "
               f"(EventsExecutor, spin_once loop), {count} round trips, run "
               f"{len(floors)} times between the experiments; its median per-step time "
               f"{fmt(floor['per_step_us'])} µs (round trip median "
               f"{fmt(floor['rtt_us_median'])} µs, p99 {fmt(floor['rtt_us_p99'])} µs). The "
               "design notes measured 246 µs on an idle machine of this kind. *CPU µs per "
               "step*: user + system time of each process (all its threads, from /proc) between "
               "the plant's start and finish lines, divided by the steps; on 2 cores the sum "
               "bounds the wall time per step from below.")
        s.text()
        rows = []
        for r in runs:
            what = (f"{r['law']}, 4 processes (with recorder)" if r["record"]
                    else f"{r['law']}, 3 processes (--no-record)")
            if r["tag"] == "before":
                what += f", hot path as of {self.args.before}"
            if r.get("what"):
                what = f"{r['law']}, 4 processes, {r['what']}"
            rows.append([what, fmt(r["per_step_us"]), fmt(r["rtf"], 2),
                         fmt(ratio(r["per_step_us"], floor["per_step_us"]), 2),
                         _cpu_text(r["cpu_s"], r["steps"]), _lossless(r)])
        rows.append(["floor: ping-pong, 2 processes, EventsExecutor", fmt(floor["per_step_us"]),
                     fmt(1000.0 / floor["per_step_us"], 2), "1.00", "–", "–"])
        if single:
            rows.append(["ping-pong, 2 processes, SingleThreadedExecutor",
                         fmt(single["per_step_us"]), fmt(1000.0 / single["per_step_us"], 2),
                         fmt(ratio(single["per_step_us"], floor["per_step_us"]), 2), "–", "–"])
        s.table(["configuration", "wall µs per step", "RTF", "per step / floor",
                 "CPU µs per step by process", "recorded every step"], rows)
        if not self.quick:
            s.text("The --no-record and what-if rows (existing parameters only) are single "
                   "runs: read the CPU of the process they change; wall time, and CPU with it, "
                   "move with the other sessions' load from one run to the next.")
            s.text()
        if pairs:
            wall = [p["now"]["per_step_us"] / p["before"]["per_step_us"] for p in pairs]
            cpu = [sum(p["now"]["cpu_s"].values()) / sum(p["before"]["cpu_s"].values())
                   for p in pairs]
            saved = self.saved_us_per_step()
            loop_cpu = sum(runs[0]["cpu_s"].values()) / runs[0]["steps"] * 1e6
            s.text(f"Before/after of the hot-path edits in this loop: {len(pairs)} pairs of "
                   f"AFOFTSMC runs (HOT_PATH files as of `{self.args.before}` and the working "
                   "tree, one right after the other, the order alternated). Wall time per step "
                   "after/before: " + ", ".join(fmt(w, 2) for w in wall)
                   + f" (median {fmt(float(np.median(wall)), 2)}); total CPU per step "
                   "after/before: " + ", ".join(fmt(c, 2) for c in cpu)
                   + f" (median {fmt(float(np.median(cpu)), 2)}). "
                   + (f"The per-call savings of the parts table (plant step, AFOFTSMC step, "
                      f"trajectory sampler) add up to {fmt(saved)} µs per step, "
                      f"{fmt(100.0 * saved / loop_cpu)} % of the {fmt(loop_cpu, 0)} µs of CPU "
                      "per step of the loop. Runs of this loop differ by more than that from "
                      "one to the next, so it cannot resolve the edits' effect: no gain is "
                      "claimed for the loop from the medians above."
                      if saved is not None else "")
                   )
            s.text()
        main = [r for r in runs if r["record"] and r["tag"] == "now" and not r.get("what")]
        per_delivery = floor.get("cpu_us_per_delivery")
        if per_delivery:
            r0 = main[0]
            total = sum(r0["cpu_s"].values()) / r0["steps"] * 1e6
            s.text(f"Where the time goes. The floor costs {fmt(per_delivery)} µs of CPU per "
                   "message delivery (ping + pong CPU over the timed round trips / 2 "
                   "deliveries; all threads, so the middleware's own threads count). One "
                   "lockstep step with the recorder makes "
                   f"{DELIVERIES_PER_STEP} deliveries (/joint_states to controller and recorder; "
                   "the effort command to plant and recorder; the internals to the recorder; "
                   "/clock every 10 steps to reference, controller and recorder; no "
                   "Float64MultiArray, which only the recorder would read): "
                   f"{DELIVERIES_PER_STEP} × {fmt(per_delivery)} = "
                   f"{fmt(DELIVERIES_PER_STEP * per_delivery, 0)} µs, against "
                   f"{fmt(total, 0)} µs of CPU measured per step for the four processes "
                   f"({r0['law']}). With 2 cores the wall time per step cannot be less than "
                   "half the CPU per step: at the CPU cost measured in this run the RTF could "
                   f"not exceed about {fmt(2000.0 / total, 1)} even with both cores to itself, "
                   "(the RTF target: 2).")
            s.text()
        worst_rtf = min(r["rtf"] for r in main)
        worst_ratio = max(ratio(r["per_step_us"], floor["per_step_us"]) for r in main)
        s.target("lockstep RTF ≥ 3 (4 processes)", f"{fmt(worst_rtf, 2)} (worst law)",
                 worst_rtf >= 3.0)
        s.target("lockstep per-step cost ≤ 1.5× ping-pong floor",
                 f"{fmt(worst_ratio, 2)}× (worst law)", worst_ratio <= 1.5)
        s.target("issue 13: lockstep RTF ≥ 2 (4 processes)", f"{fmt(worst_rtf, 2)} (worst law)",
                 worst_rtf >= 2.0)
        s.target("issue 13: lockstep per-step cost ≤ 3× ping-pong floor",
                 f"{fmt(worst_ratio, 2)}× (worst law)", worst_ratio <= 3.0)
        ctl = main[0].get("controller_stats", {})
        if ctl:
            s.text(f"The controller's own compute per state (its `stats` log line, "
                   f"{main[0]['law']}: state message → command published, including 3 "
                   f"publishes): median {ctl.get('compute_us_median')} µs, p99 "
                   f"{ctl.get('compute_us_p99')} µs; plant's state→command latency median "
                   f"{main[0]['plant_stats'].get('latency_us_p50')} µs.")
        self.close(s)

    # ---------------------------------------------------------- composed
    def composed(self) -> None:
        s = self.section("composed", "Composed: reference, controller, plant in one process")
        duration = 3.0 if self.quick else 10.0
        count = 3000 if self.quick else 10000
        floors, runs = [], []
        for record in (False, True):
            floors.append(rosloop.pingpong(self.domain, self.env_for, count, in_process=True))
            out = self.work / f"composed_{'rec' if record else 'norec'}"
            res = rosloop.composed("afoftsmc", "nominal", duration, self.domain, self.env_for,
                                   out, record=record)
            res["record"] = record
            runs.append(res)
        floors.append(rosloop.pingpong(self.domain, self.env_for, count, in_process=True))
        floor = _median_floor(floors)
        s.text("`python -m exo_afoftsmc.studies.composed` (new: the three node classes in one "
               "EventsExecutor, the same YAML files as the separate processes; a recorder, when "
               f"there is one, is a separate `exo_record` process), AFOFTSMC, {duration:g} s "
               "nominal. Floor: the same ping-pong with both nodes in one process and one "
               f"executor, median per step {fmt(floor['per_step_us'])} µs (round trip median "
               f"{fmt(floor['rtt_us_median'])} µs; design notes: 64 µs idle), "
               f"{fmt(floor.get('cpu_us_per_delivery'))} µs of CPU per delivery. A composed "
               "step makes 4 deliveries inside the process (/clock to reference and "
               "controller, the state, the command), plus 5 to a recorder process when there "
               "is one.")
        s.text()
        rows = []
        for r in runs:
            rows.append(["composed" + (" + recorder process" if r["record"] else ", no recorder"),
                         fmt(r["per_step_us"]), fmt(r["rtf"], 2),
                         fmt(ratio(r["per_step_us"], floor["per_step_us"]), 2),
                         _cpu_text(r["cpu_s"], r["steps"]), _lossless(r)])
        rows.append(["floor: ping-pong in one process", fmt(floor["per_step_us"]),
                     fmt(1000.0 / floor["per_step_us"], 2), "1.00", "–", "–"])
        if self.floor:
            rows.append(["(two-process floor, lockstep section)", fmt(self.floor["per_step_us"]),
                         fmt(1000.0 / self.floor["per_step_us"], 2),
                         fmt(ratio(self.floor["per_step_us"], floor["per_step_us"]), 2), "–", "–"])
        s.table(["configuration", "wall µs per step", "RTF", "per step / in-process floor",
                 "CPU µs per step by process", "recorded every step"], rows)
        best = runs[0]["rtf"]
        s.target("composed RTF ≥ 10", f"{fmt(best, 2)} without recorder, "
                 f"{fmt(runs[1]['rtf'], 2)} with", best >= 10.0)
        s.target("issue 13: composed RTF ≥ 5", f"{fmt(best, 2)} without recorder", best >= 5.0)
        self.close(s)

    # ---------------------------------------------------------- realtime
    def realtime(self) -> None:
        s = self.section("realtime", "Real-time mode, 1 kHz")
        duration = 10.0 if self.quick else 60.0
        # CSMC first: AFOFTSMC's near-deadbeat law is unstable with the real-time one-sample
        # delay (README), so its run may stop early; it is reported, the verdict is CSMC's.
        laws = ("csmc",) if self.quick else ("csmc", "afoftsmc")
        probes = [rosloop.timer_probe(min(duration, 20.0), self.domain, self.env_for)]
        runs = []
        for law in laws:
            out = self.work / f"realtime_{law}"
            res = rosloop.experiment(law, "nominal", duration, self.domain, self.env_for, out,
                                     time_mode="realtime")
            res["law"] = law
            runs.append(res)
            probes.append(rosloop.timer_probe(min(duration, 20.0), self.domain, self.env_for))
        if not self.quick:
            out = self.work / "realtime_composed"
            res = rosloop.composed("csmc", "nominal", duration, self.domain, self.env_for, out,
                                   time_mode="realtime")
            res["law"] = "csmc"
            res["composed"] = True
            runs.append(res)
            probes.append(rosloop.timer_probe(min(duration, 20.0), self.domain, self.env_for))
        rtt = (self.floor or {}).get("rtt_us_median")
        s.text(f"`exo_experiment --time-mode realtime`, nominal case, {duration:g} s, all four "
               "processes (the plant on a 1 kHz wall timer with zero-order hold of the latest "
               "command, the controller answering each state). Missed periods and "
               "state→command latency from the plant's `stats` log line; the miss rate is over "
               "the periods the plant ran. Baseline: `bench/timer_probe.py`, a bare 1 kHz "
               "timer alone in one process, same executor, same missed-period rule, run before, "
               "between and after.")
        s.text()
        rows, verdicts = [], []
        for r in runs:
            st = r["plant_stats"]
            ran = max(1, int(st.get("step", r["steps"])))
            miss = st.get("missed_periods", 0) / ran
            what = f"{r['law']}, 4 processes"
            if r.get("composed"):
                what = f"{r['law']}, composed (3 nodes in one process) + recorder process"
            if r.get("failed"):
                what += f" — **stopped at step {st.get('step')}**: {r['failed']}"
            rows.append([what, f"{st.get('missed_periods')} of {ran}", f"{miss * 100:.3f} %",
                         st.get("latency_us_p50"), st.get("latency_us_p99"),
                         st.get("latency_us_max"),
                         fmt(ratio(st.get("latency_us_p50", float("nan")), rtt), 2) if rtt
                         else "–", "–" if r.get("failed") else _cpu_text(r["cpu_s"], ran)])
            verdicts.append((r["law"] + (" composed" if r.get("composed") else ""), miss,
                             bool(r.get("failed"))))
        for p in probes:
            rows.append([f"baseline: bare 1 kHz timer ({p['steps'] / 1000:g} s)",
                         f"{p['missed_periods']} of {p['steps']}", f"{p['miss_rate'] * 100:.3f} %",
                         f"(tick late p50 {fmt(p['tick_late_us_p50'])})",
                         f"({fmt(p['tick_late_us_p99'])})", f"({fmt(p['tick_late_us_max'])})",
                         "–", "–"])
        s.table(["run", "missed periods", "miss rate", "latency p50 µs", "p99 µs", "max µs",
                 "p50 / ping-pong RTT", "CPU µs per period by process"], rows)
        for r in runs:
            ctl = r.get("controller_stats", {})
            if ctl:
                who = r["law"] + (", composed" if r.get("composed") else ", 4 processes")
                s.text(f"Controller ({who}): {ctl.get('steps')} states answered, "
                       f"{ctl.get('deadline_misses')} took over 1 ms; compute median "
                       f"{ctl.get('compute_us_median')} µs, p99 {ctl.get('compute_us_p99')} µs, "
                       f"max {ctl.get('compute_us_max')} µs.")
                s.text()
        probe_rate = min(p["miss_rate"] for p in probes)
        law, miss, failed = verdicts[0]
        others = "; ".join(f"{w} {m * 100:.3f} %" + (", stopped early" if f else "")
                           for w, m, f in verdicts[1:])
        s.target("real time: ≤ 0.1 % missed periods",
                 f"{miss * 100:.3f} % ({law}{', stopped early' if failed else ''}"
                 f"{'; ' + others if others else ''}; bare 1 kHz timer alone "
                 f"{probe_rate * 100:.3f} %)", miss <= 0.001 and not failed)
        s.target("issue 13: real time, 4 processes: ≤ 1 % missed periods",
                 f"{miss * 100:.3f} % ({law}; bare timer {probe_rate * 100:.3f} %)",
                 miss <= 0.01 and not failed)
        self.close(s)

    # ---------------------------------------------------------- controller path, robot
    def controller(self) -> None:
        s = self.section("controller", "Controller state → command path")
        trees = {"now": REPO}
        if self.before is not None:
            trees["before"] = self.before
        args = [PYTHON, str(BENCH / "controller_path.py"), "--rounds", "2" if self.quick else "5",
                "--states", "1000" if self.quick else "2000", "--domain-id", str(self.domain)]
        for name, tree in trees.items():
            args += ["--tree", f"{name}={tree}"]
        res = run_json(args, ros_env(self.domain), timeout=1800)
        s.text("`bench/controller_path.py`: the real `ControllerNode` (config/afoftsmc.yaml, real "
               "time) and `ReferenceNode` in one process; the node's state callback body "
               "(`answer`) is called on the paper's gait states, and a sink process subscribes to "
               "the three outputs as the plant and a recorder do, so that every publish has a "
               "matched reader in another process. *compute* is the node's own figure (its "
               "`stats` compute_us: state in → command published); *whole call* adds the "
               "internals publish after the command. Trees run in alternating blocks, each a "
               "fresh process; *before* is the code as of `--before` (if given).")
        s.text()
        rows = []
        for name, r in res.items():
            c, w = r["compute_us"], r["call_us"]
            rows.append([name, fmt(c["median"]), fmt(c["p99"]), fmt(c["max"]), fmt(w["median"]),
                         fmt(w["p99"]), c["n"]])
        s.table(["code", "compute median µs", "p99 µs", "max µs", "whole call median µs",
                 "p99 µs", "states"], rows)
        now = res["now"]["compute_us"]
        if "before" in res:
            b = res["before"]["compute_us"]
            s.text(f"Before → now: median {fmt(b['median'])} → {fmt(now['median'])} µs "
                   f"({fmt(ratio(now['median'], b['median']), 2)}×), p99 {fmt(b['p99'])} → "
                   f"{fmt(now['p99'])} µs.")
            s.text()
        s.target("controller state → command p50 ≤ 150 µs", f"{fmt(now['median'])} µs",
                 now["median"] <= 150)
        s.target("controller state → command p99 ≤ 600 µs", f"{fmt(now['p99'])} µs",
                 now["p99"] <= 600)
        self.close(s)

    def robot(self) -> None:
        s = self.section("robot", "Against a ros2_control robot, 1 kHz")
        duration = 10.0 if self.quick else 60.0
        runs = [("csmc", "state", 50), ("csmc", "timer", 50), ("csmc", "state", 0),
                ("afoftsmc", "state", 50)]
        if self.quick:
            runs = runs[:2]
        probe_s = min(duration, 20.0)
        probes = {50: [], 0: []}
        results = []
        floor = rosloop.pingpong(self.domain, self.env_for, 2000 if self.quick else 10000)
        for law, trigger, prio in runs:
            probes[prio].append(rosloop.timer_probe(probe_s, self.domain, self.env_for, prio))
            out = self.work / f"robot_{law}_{trigger}_{prio}"
            results.append(rosloop.robot(law, duration, self.domain, self.env_for, out, trigger, prio))
        for prio in (50, 0):
            probes[prio].append(rosloop.timer_probe(probe_s, self.domain, self.env_for, prio))
        s.text(f"exo_controller (`config/<law>_hardware.yaml`: delay compensation, limits, "
               f"SCHED_FIFO 50 + mlockall + gc freeze unless the row says otherwise) against "
               f"`exo_plant_sim` as a ros2_control robot (`config/robot_ros2_control.yaml`: "
               f"its own 1 kHz update on the wall clock, SystemDefaultsQoS, the last command held), "
               f"with exo_reference in rolling windows; {duration:g} s of wall time, no recorder. "
               f"*fresh command*: updates whose applied command arrived less than 2 ms before "
               f"(the robot's `stale_2ms_fraction`, over the updates that had a command). Missed "
               f"periods: the robot's update loop, against `bench/timer_probe.py` (a bare 1 kHz "
               f"timer) with the same priority settings, run before each run and at the end. "
               f"Two-process ping-pong round trip in this run: median "
               f"{fmt(floor['rtt_us_median'])} µs, p99 {fmt(floor['rtt_us_p99'])} µs.")
        s.text()
        rows = []
        for r in results:
            st, ctl = r["plant_stats"], r["controller_stats"]
            updates = max(1, int(st.get("updates", 0)))
            fresh = 1.0 - float(st.get("stale_2ms_fraction", 1.0))
            r["fresh"] = fresh
            r["miss"] = st.get("missed_periods", 0) / updates
            rows.append([f"{ctl.get('controller_type')}, trigger {r['trigger']}, "
                         + (f"SCHED_FIFO {r['thread_priority']}" if r["thread_priority"] else "normal scheduling"),
                         f"{fresh * 100:.2f} %", st.get("command_age_us_p50"), st.get("command_age_us_p99"),
                         f"{st.get('missed_periods')} of {updates} ({r['miss'] * 100:.3f} %)",
                         ctl.get("skipped_states"), ctl.get("compute_us_median"), ctl.get("compute_us_p99"),
                         ctl.get("compute_us_max"), _cpu_text(r["cpu_s"], updates)])
        s.table(["run", "fresh command", "command age p50 µs", "p99 µs", "robot missed periods",
                 "states skipped", "compute p50 µs", "p99 µs", "max µs", "CPU µs per period"], rows)
        for prio, ps in probes.items():
            rates = ", ".join(f"{p['miss_rate'] * 100:.3f} %" for p in ps)
            s.text(f"Bare 1 kHz timer, {'SCHED_FIFO ' + str(prio) if prio else 'normal scheduling'}: "
                   f"missed {rates} ({probe_s:g} s each).")
            s.text()
        main = results[0]
        base = max(min(p["miss_rate"] for p in probes[50]), 1e-6)
        s.target("robot: a command younger than 2 ms in ≥ 99.5 % of periods",
                 f"{main['fresh'] * 100:.2f} % (csmc, trigger state, FIFO 50)", main["fresh"] >= 0.995)
        s.target("robot: missed periods ≤ 2× bare timer (same priority)",
                 f"{fmt(main['miss'] / base, 2)}× ({main['miss'] * 100:.3f} % vs "
                 f"{base * 100:.3f} %)", main["miss"] <= 2 * base)
        self.close(s)

    # ---------------------------------------------------------- recorder, analyzer
    def recorder(self) -> None:
        s = self.section("recorder", "Recorder throughput")
        rates = (1000, 5000, 20000, 0) if self.quick else (1000, 2000, 5000, 10000, 20000, 0)
        seconds = 2.0 if self.quick else 5.0
        unpaced = 20000 if self.quick else 50000
        rows, results = [], []
        raw = bags.raw_writes(unpaced, repeats=2 if self.quick else 3)
        runs = [(rate, 1) for rate in rates] + [(0, 2)]
        for rate, publishers in runs:
            count = int(rate * seconds) if rate else unpaced
            r = bags.recorder_at(rate, count, self.domain, self.env_for, self.work, publishers)
            results.append(r)
            what = f"{rate:,}" if rate else "unpaced"
            if publishers > 1:
                what += f", {publishers} publisher processes"
            rows.append([what, f"{r['rate']:,.0f}", r["sent"], r["recorded"], r["lost"],
                         f"{r['stop_s']:.2f}"])
        raw2 = bags.raw_writes(unpaced, repeats=1)
        ok = [r for r in results if r["lost"] == 0 and (r["target_rate"] == 0
                                                        or r["rate"] >= 0.95 * r["target_rate"])]
        sustained = max((r["rate"] for r in ok), default=0.0)
        rb = max(raw["rosbags Writer (zstd)"], raw2["rosbags Writer (zstd)"])
        ours = max(raw["BagWriter (zstd, as exo_record)"], raw2["BagWriter (zstd, as exo_record)"])
        s.text("`exo_record` (its own process, EventsExecutor, raw CDR callbacks) records one "
               "topic that `bench/publisher.py` (another process, `LOOP_QOS`) fills with the "
               "controller's internals message (22-entry JointState, the largest per-step "
               f"message) at a paced rate for {seconds:g} s, or {unpaced} messages unpaced. "
               "*recorded* = messages in the bag after a normal stop (SIGINT, the recorder "
               "drains what arrived); *stop s* = time the recorder took to drain and close.")
        s.text()
        s.table(["target msgs/s", "published msgs/s", "sent", "recorded", "lost", "stop s"], rows)
        s.text("Baselines, same serialized messages, no middleware (best of the runs before "
               "and after the recorder):")
        s.text()
        s.table(["writer", "msgs/s", "exo_record sustained / this"],
                [["rosbags `Writer` (MCAP, zstd chunks)", fmt(rb, 0), fmt(ratio(sustained, rb), 3)],
                 ["our `BagWriter` alone (zstd, what exo_record calls)", fmt(ours, 0),
                  fmt(ratio(sustained, ours), 3)]])
        limited = all(r["lost"] == 0 for r in results)
        s.target("recorder: msgs/s sustained without loss (vs rosbags raw write)",
                 f"{'≥ ' if limited else ''}{fmt(sustained, 0)} msgs/s = "
                 f"{fmt(ratio(sustained, rb), 3)}× rosbags' raw write"
                 + (" (nothing lost at any rate: the publishers were the limit)" if limited
                    else "") + "; the lockstep loop records ≈ 5 000 msgs/s per RTF unit", None)
        self.close(s)

    def bags(self) -> None:
        s = self.section("bags", "Bag writer and reader (exo_afoftsmc.bags on rosbags) vs plain rosbags")
        count = 20000 if self.quick else 50000
        repeats = 2 if self.quick else 3
        w = bags.raw_writes(count, repeats=repeats)
        r = bags.raw_reads(count, repeats=repeats)
        s.text(f"{count} serialized internals messages (22-entry JointState), no middleware, "
               f"best of {repeats}. Writers: rosbags' plain `Writer` and our `BagWriter` (built "
               "on it: a chunk flushed to the OS as soon as it is finished, a lock, argument "
               "checks), each with the same chunk compression.")
        s.text()
        rows = []
        for comp in ("zstd", "none"):
            plain = w[f"rosbags Writer ({comp})"]
            ours = w["BagWriter (zstd, as exo_record)" if comp == "zstd" else "BagWriter (none)"]
            rows.append([comp, fmt(plain, 0), fmt(ours, 0), fmt(ratio(ours, plain), 3)])
        s.table(["chunk compression", "rosbags Writer msgs/s", "BagWriter msgs/s",
                 "BagWriter / rosbags"], rows)
        s.text("Reading the zstd bag back (every message's bytes, no decoding):")
        s.text()
        base = r["rosbags Reader"]["s"]
        s.table(["reader", "s", "msgs/s", "time / rosbags Reader"],
                [[name, f"{v['s']:.3f}", fmt(v["msgs_per_s"], 0), fmt(ratio(v["s"], base), 2)]
                 for name, v in r.items()])
        zstd_ratio = ratio(w["BagWriter (zstd, as exo_record)"], w["rosbags Writer (zstd)"])
        s.target("BagWriter msgs/s vs rosbags Writer, both zstd", f"{fmt(zstd_ratio, 3)}×", None)
        self.close(s)

    def analyzer(self) -> None:
        s = self.section("analyzer", "Analyzer throughput")
        bag = self.bag_for_analyzer
        if bag is None:
            out = self.work / "analyzer_run"
            res = rosloop.experiment("afoftsmc", "nominal", 3.0 if self.quick else 10.0,
                                     self.domain, self.env_for, out)
            bag = Path(res["bag"])
        r = bags.analyzer(bag, repeats=2 if self.quick else 3)
        t = r["timings"]
        raw = t.get("raw read, reader.read_raw", {}).get("s")
        s.text(f"One recorded lockstep run bag ({r['messages']} messages, every topic of the "
               "loop), read whole (best of a few reads).")
        s.text()
        rows = []
        for name, v in t.items():
            if "error" in v:
                rows.append([name, "–", "–", v["error"]])
            else:
                rows.append([name, f"{v['s']:.3f}", fmt(v["msgs_per_s"], 0),
                             fmt(ratio(v["s"], raw), 2) if raw else "–"])
        s.table(["reader", "s", "msgs/s", "time / raw read (reader)"], rows)
        s.text()
        s.text("The batched JointState decoder (`exo_afoftsmc/bags/joint_states.py`: one pass "
               "over the CDR bytes of every message of a topic, columns as numpy views) against "
               "decoding each message with rosbags or rclpy, on the same bag's JointState topics:")
        s.text()
        drows, speedups = [], []
        for topic, d in r["decoder"].items():
            ours = d["s"]["batched decode_joint_states"]
            for name, sec in d["s"].items():
                drows.append([topic, d["messages"], name, f"{sec * 1e3:.1f}",
                              fmt(ratio(sec, ours), 1)])
                if name != "batched decode_joint_states":
                    speedups.append(ratio(sec, ours))
        s.table(["topic", "messages", "decoder", "ms", "time / batched"], drows)
        if speedups:
            s.target("batched JointState decoder vs per-message decoding",
                     f"{fmt(min(speedups), 1)}–{fmt(max(speedups), 1)}× faster", None)
        lr = t.get("analysis.run.load_run (decode + align per step)", {})
        if "msgs_per_s" in lr:
            s.target("analyzer msgs/s (vs raw read)", f"{fmt(lr['msgs_per_s'], 0)} msgs/s = "
                     f"{fmt(ratio(lr['s'], raw), 2)}× the raw read time", None)
        self.close(s)

    def foxglove(self) -> None:
        s = self.section("foxglove", "Live view: the lockstep loop with and without exo_foxglove")
        pairs, duration = (1, 3.0) if self.quick else (3, 10.0)
        res = foxglove_overhead.measure(self.domain, self.env_for, self.work, duration, pairs)
        s.text("AFOFTSMC, nominal, recorded; runs without and with `--foxglove` alternate, and "
               "with it a WebSocket client subscribed to every channel drains the frames.")
        s.text()
        s.table(["run", "µs/step (median)", "runs"],
                [["without exo_foxglove", fmt(res["median_without_us"]), pairs],
                 ["with exo_foxglove + client", fmt(res["median_with_us"]), pairs]])
        s.text()
        s.text("The lockstep loop is CPU-bound: on these 2 cores the bridge and its client are "
               "two more busy processes beside the four of the loop. In real time (1 kHz wall "
               "clock, CSMC, the plant's zero-order hold) what counts is whether a command "
               "still arrives within its period:")
        s.text()
        rt = res["realtime"]
        s.table(["run", "missed periods", "miss rate", "latency p50 µs", "p99 µs"],
                [["with exo_foxglove + client" if r["bridge"] else "without exo_foxglove",
                  f"{r['missed']} of {r['ran']}", f"{100 * r['missed'] / r['ran']:.3f} %",
                  r["latency_us_p50"], r["latency_us_p99"]] for r in rt])
        s.target("per-step time with / without the bridge", f"{fmt(res['ratio'], 3)}×", None)
        def rate(bridge):
            rows = [r for r in rt if r["bridge"] == bridge]
            return 100 * sum(r["missed"] for r in rows) / max(1, sum(r["ran"] for r in rows))
        s.target("real time: missed periods with / without the bridge",
                 f"{rate(True):.3f} % / {rate(False):.3f} %", None)
        self.close(s)

    def studies(self) -> None:
        s = self.section("studies", "Studies at scale: the Monte-Carlo study on the batched core")
        r = studies.measure(self.quick)
        st = r["study"]
        s.text(f"`exo_experiment --monte-carlo {st['draws']} --no-sweep` ({st['runs']} runs of "
               f"{st['steps']} steps, the three laws, every draw's perturbations) on "
               f"{st['workers']} local worker processes, each task's draws × laws in one "
               "batched loop (`closed_loop.run_batch`), against the same runs one scalar "
               "offline loop after the other in one process (`run_draw`, what the study ran "
               "before the batched core). The rows of the two agree "
               + ("to the last bit." if st["same_rows"] else "**not** (a bug)."))
        s.text()
        s.table(["how", "s", "run-steps/s", "time / serial"],
                [["study, batched, 2 workers", f"{st['study_s']:.2f}",
                  fmt(st["run_steps_per_s"], 0), fmt(ratio(st["study_s"], st["serial_s"]), 3)],
                 ["the same runs, scalar, back to back", f"{st['serial_s']:.2f}",
                  fmt(st["serial_run_steps_per_s"], 0), "1.000"]])
        s.text()
        s.text("One task (one process) of N/3 draws × the three laws, by batch size N: the "
               "whole task, and the batched loop alone (`run_batch`: sensor, three batch "
               "controllers, the compiled RK4 plant); the rest of the task builds each run's "
               "scenario from the YAML files (parameter tables, gait, plant) and its metrics.")
        s.text()
        s.table(["runs in the batch", "task s", "task run-steps/s", "loop s", "loop run-steps/s"],
                [[b["runs"], f"{b['s']:.2f}", fmt(b["run_steps_per_s"], 0), f"{b['loop_s']:.2f}",
                  fmt(b["loop_run_steps_per_s"], 0)] for b in r["batches"]])
        bc = r["both_cores"]
        s.text()
        s.text(f"Both cores at once: {bc['processes']} such tasks of {bc['runs_each']} runs in "
               f"{bc['processes']} processes (what the study's two workers do): loops "
               + ", ".join(f"{x:.2f}" for x in bc["loop_s"]) + " s, tasks "
               + ", ".join(f"{x:.2f}" for x in bc["task_s"]) + " s; in aggregate "
               f"{fmt(bc['loop_run_steps_per_s'], 0)} run-steps/s for the batched loop, "
               f"{fmt(bc['task_run_steps_per_s'], 0)} with the set-up.")
        rel = ratio(st["study_s"], st["serial_s"])
        s.target(f"{st['draws']}-draw study --no-sweep ≤ 0.1× its runs back to back",
                 f"{fmt(rel, 3)}×", rel <= 0.1)
        s.target("batched loop ≥ 300 k run-steps/s in aggregate",
                 f"{fmt(bc['loop_run_steps_per_s'], 0)} run-steps/s (the loop on both cores); "
                 f"the whole study {fmt(st['run_steps_per_s'], 0)}, set-up included",
                 bc["loop_run_steps_per_s"] >= 3e5)
        self.close(s)


def _median_floor(floors: list[dict]) -> dict:
    keys = ("per_step_us", "rtt_us_median", "rtt_us_p99")
    out = {k: float(np.median([f[k] for f in floors])) for k in keys}
    cpu = [f["cpu_us_per_delivery"] for f in floors if f.get("cpu_us_per_delivery")]
    if not cpu and floors and floors[0].get("role") == "both":
        cpu = [f["cpu_s_this_process"] / (2 * f["count"]) * 1e6 for f in floors]
    if cpu:
        out["cpu_us_per_delivery"] = float(np.median(cpu))
    return out


def _cpu_text(cpu: dict[str, float], steps: int) -> str:
    order = ("plant", "controller", "reference", "recorder", "composed (3 nodes)")
    parts = [f"{role} {cpu[role] / steps * 1e6:.0f}" for role in order if role in cpu]
    return ", ".join(parts)


def _lossless(r: dict) -> str:
    rec = r.get("recorded")
    if not rec:
        return "–"
    need = ("/joint_states", "/exo_controller/effort_command", "/exo_controller/internals")
    if "publish_internals=false" in r.get("what", ""):
        need = need[:2]
    # every step's message; the effort command also has the final zero torque, sent 3 times
    want = {t: r["steps"] + (FINAL_SENDS if t == "/exo_controller/effort_command" else 0) for t in need}
    ok = all(rec.get(t) == want[t] for t in need)
    return "yes" if ok else "**no**: " + ", ".join(f"{t} {rec.get(t)}" for t in need)


# ------------------------------------------------------------------ BENCHMARKS.md

_BLOCK = re.compile(r"<!-- section:(\w+) -->\n(.*?)<!-- /section:\1 -->\n", re.S)
_NOTES = re.compile(r"<!-- notes -->\n(.*?)<!-- /notes -->\n", re.S)
_TARGETS = re.compile(r"<!-- targets: (.*?) -->")


def write_markdown(path: Path, bench: Bench, elapsed: float) -> None:
    old = path.read_text() if path.exists() else ""
    kept = {m.group(1): m.group(2) for m in _BLOCK.finditer(old)}
    notes = _NOTES.search(old)
    blocks = dict(kept)
    for s in bench.sections:
        blocks[s.key] = (s.markdown() + f"\n<!-- targets: {json.dumps(s.targets)} -->\n")
    order = ["laws", "offline", "parity", "controller", "lockstep", "composed", "realtime",
             "robot", "bags", "recorder", "analyzer", "foxglove", "studies"]
    targets = []
    for key in order:
        if key in blocks:
            m = _TARGETS.search(blocks[key])
            if m:
                targets += [(key, *t) for t in json.loads(m.group(1))]
    lines = ["# Benchmarks", "",
             "Written by `bench/run.py` (`make bench`; `make bench BENCH_ARGS=--quick` for a "
             "smoke run, `--only SECTION ...` for a part). The machine is shared with other "
             "sessions, so every figure is set against a baseline measured in the same run, "
             "and each section says the load it saw. Nothing here is a CI assertion.", "",
             f"Last run: {datetime.now().isoformat(timespec='minutes')}, "
             f"{'quick' if bench.quick else 'full'}, sections "
             f"{', '.join(s.key for s in bench.sections)}, {elapsed / 60:.1f} min.", "",
             "| machine | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in machine().items()]
    lines += ["", "## Targets", "", "| section | target | measured | verdict |",
              "|---|---|---|---|"]
    lines += [f"| {k} | {w} | {m} | {verdict(ok) if ok is not None else 'reported'} |"
              for k, w, m, ok in targets]
    lines.append("")
    if notes:
        lines += ["<!-- notes -->", notes.group(1).rstrip("\n"), "<!-- /notes -->", ""]
    for key in order:
        if key in blocks:
            lines += [f"<!-- section:{key} -->", blocks[key].rstrip("\n"),
                      f"<!-- /section:{key} -->", ""]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/run.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, metavar="SECTION",
                    help=f"run these sections only ({', '.join(SECTIONS)})")
    ap.add_argument("--before", metavar="REV",
                    help="also measure the hot-path files as of REV (before/after)")
    ap.add_argument("--output", type=Path, default=REPO / "BENCHMARKS.md")
    ap.add_argument("--keep", type=Path, help="keep the runs' logs and bags here")
    ap.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: 201-230 by pid)")
    args = ap.parse_args(argv)
    want = list(args.only or SECTIONS)
    t0 = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="exo_bench_")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    try:
        with children():
            bench = Bench(args, work)
            print(f"bench: sections {', '.join(want)}; domain {bench.domain}; work dir {work}",
                  flush=True)
            steps = [("laws", None), ("offline", None), ("controller", bench.controller),
                     ("lockstep", bench.lockstep), ("composed", bench.composed),
                     ("realtime", bench.realtime), ("robot", bench.robot),
                     ("bags", bench.bags), ("recorder", bench.recorder), ("analyzer", bench.analyzer),
                     ("foxglove", bench.foxglove), ("studies", bench.studies)]
            if "laws" in want or "offline" in want:
                print("bench: core (laws/offline)", flush=True)
                bench.core(want)
            for key, fn in steps:
                if fn is not None and key in want:
                    print(f"bench: {key}  (load {os.getloadavg()[0]:.2f})", flush=True)
                    try:
                        fn()
                    except Exception as exc:  # noqa: BLE001 - report it, keep the others
                        bench.failed(key, exc)
            write_markdown(args.output, bench, time.monotonic() - t0)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    print(f"bench: wrote {args.output} in {(time.monotonic() - t0) / 60:.1f} min", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
