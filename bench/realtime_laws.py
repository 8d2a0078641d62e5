"""Every law in real time, without a torque limit: the evidence for docs/reproduction.md §6.

    python bench/realtime_laws.py [--repeats N] [--duration S] [--case CASE] [--out DIR]

Runs ``exo_experiment --time-mode realtime`` (four processes: recorder, reference, controller,
plant on a 1 kHz wall timer with the one-sample delay of hardware) for each law of the paper's
configs (no torque limit) with ``delay_compensation`` none, predict and adaptive, ``--repeats``
times each, interleaved, on the ``mismatch`` case. From each bag: the RMSE per joint over the
run, or "diverged" (the plant stopped on a diverging simulation), and the delay each command
actually had (the state whose effort first carries it, minus the state it answered), so that
the table says how late the loop was. Prints a markdown table and one JSON line.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PYTHON, bench_domain, loadavg, ros_env  # noqa: E402

LAWS = ("afoftsmc", "csmc", "ftsmc")
MODES = ("none", "predict", "adaptive")
_RMSE = re.compile(r"(\w+): \d+ steps, hip_flexion_r RMSE ([0-9.e-]+) .*knee_flexion_r RMSE ([0-9.e-]+)")


def applied_delays(bag: Path) -> np.ndarray:
    """Per state with a known command: the periods between the state a command answered and
    the period it first acted in (1 = the one-sample delay, the least there is)."""
    from exo_afoftsmc.bags.reader import read_messages

    answers: dict[tuple, int] = {}
    states: list[tuple[int, tuple]] = []
    for message, msg in read_messages(bag, ["/joint_states", "/exo_controller/effort_command"]):
        k = (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) // 1_000_000
        effort = tuple(msg.effort)
        if message.topic == "/joint_states":
            states.append((k, effort))
        elif effort != (0.0, 0.0):
            answers.setdefault(effort, k)
    return np.array([k - 1 - answers[u] for k, u in states if u in answers])


def run_one(law: str, mode: str, duration: float, case: str, out: Path, domain: int) -> dict:
    cmd = [PYTHON, "-m", "exo_afoftsmc.studies.experiment", "--controller", law, "--case", case,
           "--time-mode", "realtime", "--duration", str(duration), "--output", str(out),
           "--domain-id", str(domain), "--no-figures",
           "-p", f"controller:delay_compensation={mode}"]
    proc = subprocess.run(cmd, env=ros_env(domain), capture_output=True, text=True, timeout=600)
    text = proc.stdout + proc.stderr
    res = {"law": law, "mode": mode}
    m = _RMSE.search(text)
    if "simulation diverged" in text:
        res["diverged"] = True
    elif m:
        res["rmse"] = [float(m.group(2)), float(m.group(3))]
    else:
        res["error"] = text[-1500:]
    bag = out / f"{law}_{case}"
    if bag.exists() and "error" not in res:
        d = applied_delays(bag)
        if d.size:
            res["delay_1_fraction"] = float(np.mean(d == 1))
            res["delay_p99"] = float(np.percentile(d, 99))
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--case", default="mismatch")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    work = args.out or Path(tempfile.mkdtemp(prefix="exo_rt_laws_"))
    domain = bench_domain(11)
    before = loadavg()
    results = []
    for r in range(args.repeats):
        for law in LAWS:
            for mode in MODES:
                res = run_one(law, mode, args.duration, args.case, work / f"{law}_{mode}_{r}", domain)
                print(json.dumps(res), file=sys.stderr, flush=True)
                results.append(res)
    after = loadavg()
    print(f"| law | delay_compensation | runs that finished | RMSE hip, knee [rad] per run | "
          f"commands acting after 1 period (per run) |")
    print("|---|---|---|---|---|")
    for law in LAWS:
        for mode in MODES:
            rs = [r for r in results if r["law"] == law and r["mode"] == mode]
            done = [r for r in rs if "rmse" in r]
            cells = "; ".join(f"{r['rmse'][0]:.4f}, {r['rmse'][1]:.4f}" if "rmse" in r else
                              ("diverged" if r.get("diverged") else "error") for r in rs)
            fresh = ", ".join(f"{r['delay_1_fraction'] * 100:.0f} %" for r in rs if "delay_1_fraction" in r)
            print(f"| {law} | {mode} | {len(done)} of {len(rs)} | {cells} | {fresh} |")
    print(json.dumps({"results": results, "load_before": before, "load_after": after,
                      "duration": args.duration, "case": args.case}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
