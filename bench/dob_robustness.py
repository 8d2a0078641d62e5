"""Delay robustness of the three laws with delay compensation, the disturbance observer and the
adaptive ε (offline, no middleware):

    .venv/bin/python bench/dob_robustness.py [--duration 4] [--workers 2] [--json FILE]
                                             [--cases mismatch mismatch_offset] [--delays 0 1 2]

For each case, measurement delay d (``Sensor(SensorConfig(delay=d))``) and controller torque
limit (none, or [120, 80] N·m in the safety filter), every law runs

- ``plain``: the paper's law as configured in config/<law>.yaml;
- ``predict``: ``delay_compensation: predict`` with ``delay_steps`` = d (d = 0: no predictor,
  the same run as ``plain``);
- ``predict+dob``: the same plus ``disturbance_observer: dob`` (``dob_bandwidth`` default);
- AFOFTSMC only, ``predict+dob+eps``: plus ``afoftsmc.epsilon_scale`` (``--epsilon-scale``).

Figures over the last half of the run: late RMSE per joint [rad], RMS of the applied torque
[N·m], chattering = mean |Δu| / T [N·m/s]; for AFOFTSMC the percentiles of P.

The law's reference is sampled at the measurement's time t(k − d) plus the predictor's lead,
as the controller node does with the state's stamp (``closed_loop.run``).

Prints Markdown tables and, per setting, the variants whose late RMSE beats all three plain
paper laws on both joints (with their torque cost against the best plain law).

``--epsilon-sweep [SCALE ...]`` measures the adaptive ε alone instead: AFOFTSMC of
config/afoftsmc.yaml with ``afoftsmc.epsilon_scale`` = each SCALE on the standard cases
(``load_scenario(...).run()`` and ``.metrics()``, whole run) and with one period of measurement
delay (``closed_loop.run(..., sensor=Sensor(SensorConfig(delay=1)))``, without and with
prediction), with the range of P.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from exo_afoftsmc.studies import closed_loop  # noqa: E402
from exo_afoftsmc.base.errors import SimulationError  # noqa: E402
from exo_afoftsmc.studies.scenario import load_scenario  # noqa: E402
from exo_afoftsmc.control.sensor import Sensor, SensorConfig  # noqa: E402

LAWS = ("afoftsmc", "csmc", "ftsmc")
LIMITS = {"none": [math.inf, math.inf], "120/80": [120.0, 80.0]}


def variants(law: str, delay: int, epsilon_scale: float) -> dict[str, dict]:
    pred = {"delay_compensation": "predict", "delay_steps": delay} if delay else {}
    out = {"plain": {}, "predict": pred, "predict+dob": {**pred, "disturbance_observer": "dob"}}
    if law == "afoftsmc":
        out["predict+dob+eps"] = {**out["predict+dob"], "afoftsmc.epsilon_scale": epsilon_scale}
    return out


def one(job: tuple) -> dict:
    law, case, delay, limit, variant, overrides, duration = job
    row = dict(law=law, case=case, delay=delay, limit=limit, variant=variant)
    sc = load_scenario(law, case, duration=duration, overrides={"controller": {
        **overrides, "torque_limit": LIMITS[limit]}})
    gait, ctl, plant, steps = sc.build()
    try:
        with np.errstate(all="ignore"):
            r = closed_loop.run(gait, ctl, plant, steps,
                                sensor=Sensor(SensorConfig(delay=delay)) if delay else None)
    except (SimulationError, OverflowError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return {**row, "diverged": type(exc).__name__}
    half = steps // 2
    e, u = r.e[half:], r.u_applied[half:]
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(u))):
        return {**row, "diverged": "non-finite"}
    row.update(rmse=np.sqrt(np.mean(e ** 2, axis=0)).tolist(),
               rms_torque=np.sqrt(np.mean(u ** 2, axis=0)).tolist(),
               chattering=(np.mean(np.abs(np.diff(u, axis=0)), axis=0) / sc.dt).tolist(),
               saturated=ctl.safety.counts["saturation"].tolist())
    if law == "afoftsmc":
        p = r.signal("P")[half:]
        row["P"] = {q: np.percentile(p, q, axis=0).tolist() for q in (0, 5, 50, 95, 100)}
    return row


def jobs(cases, delays, duration, epsilon_scale):
    for case, delay, limit, law in itertools.product(cases, delays, LIMITS, LAWS):
        for name, over in variants(law, delay, epsilon_scale).items():
            if delay == 0 and name == "predict":
                continue                # = plain
            yield (law, case, delay, limit, name, over, duration)


def fmt(row: dict) -> str:
    if "diverged" in row:
        return f"| {row['law']} {row['variant']} | diverged ({row['diverged']}) | | |"
    r, tq, ch = row["rmse"], row["rms_torque"], row["chattering"]
    return (f"| {row['law']} {row['variant']} | {r[0] * 1e3:.2f} / {r[1] * 1e3:.2f} | "
            f"{tq[0]:.1f} / {tq[1]:.1f} | {ch[0]:.0f} / {ch[1]:.0f} |")


def beats(rows: list[dict]) -> list[str]:
    """Variants (not plain) whose late RMSE is below every plain law's on both joints; torque
    cost against the plain law with the lowest summed RMSE."""
    plain = [r for r in rows if r["variant"] == "plain" and "rmse" in r]   # a diverged one: beaten
    if not plain:
        return []
    best = np.min([r["rmse"] for r in plain], axis=0)
    ref_tq = min(plain, key=lambda r: sum(r["rmse"]))["rms_torque"]
    out = []
    for r in rows:
        if r["variant"] == "plain" or "rmse" not in r:
            continue
        if np.all(np.array(r["rmse"]) < best):
            cost = np.array(r["rms_torque"]) / np.array(ref_tq) - 1.0
            out.append(f"{r['law']} {r['variant']} (torque {cost[0] * 100:+.1f} % / "
                       f"{cost[1] * 100:+.1f} %)")
    return out


def report(rows: list[dict], cases, delays) -> str:
    lines = []
    key = lambda r: (r["case"], r["delay"], r["limit"])
    for case, delay, limit in itertools.product(cases, delays, LIMITS):
        sel = [r for r in rows if key(r) == (case, delay, limit)]
        if delay == 0:                  # predict = plain at d = 0
            sel = sel + [{**r, "variant": "predict"} for r in sel if r["variant"] == "plain"]
        order = {n: i for i, n in enumerate(("plain", "predict", "predict+dob", "predict+dob+eps"))}
        sel.sort(key=lambda r: (LAWS.index(r["law"]), order[r["variant"]]))
        lines.append(f"### {case}, delay {delay}, torque limit {limit}\n")
        lines.append("| law variant | late RMSE hip / knee [mrad] | RMS torque [N·m] | "
                     "chattering mean|Δu|/T [N·m/s] |")
        lines.append("|---|---|---|---|")
        lines += [fmt(r) for r in sel]
        eps = [r for r in sel if r["variant"] == "predict+dob+eps" and "P" in r]
        for r in eps:
            p = r["P"]
            lines.append(f"\nP (predict+dob+eps), hip / knee: min {p[0][0]:.2g} / {p[0][1]:.2g}, "
                         f"5 % {p[5][0]:.3f} / {p[5][1]:.3f}, median {p[50][0]:.3f} / "
                         f"{p[50][1]:.3f}, 95 % {p[95][0]:.3f} / {p[95][1]:.3f}, max "
                         f"{p[100][0]:.3f} / {p[100][1]:.3f}")
        won = beats(sel)
        lines.append("\nbeats all three plain laws on both joints: "
                     + (", ".join(won) if won else "none") + "\n")
    return "\n".join(lines)


def epsilon_one(job: tuple) -> dict:
    """AFOFTSMC as configured (config/afoftsmc.yaml) with ``afoftsmc.epsilon_scale`` = scale on
    ``case``: ``scenario.run()`` and its ``metrics()`` (whole run, Table 1) without delay; with
    ``delay`` = 1, ``closed_loop.run(..., sensor=Sensor(delay=1))``, without (``none``) or with
    (``predict``) delay compensation."""
    case, scale, delay, compensation = job
    over = {"afoftsmc.epsilon_scale": scale}
    if compensation == "predict":
        over.update(delay_compensation="predict", delay_steps=1)
    sc = load_scenario("afoftsmc", case, overrides={"controller": over})
    row = dict(case=case, epsilon_scale=scale, delay=delay, compensation=compensation)
    try:
        with np.errstate(all="ignore"):
            if delay == 0:
                r = sc.run()
            else:
                gait, ctl, plant, steps = sc.build()
                r = closed_loop.run(gait, ctl, plant, steps, sensor=Sensor(SensorConfig(delay=delay)))
    except (SimulationError, OverflowError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return {**row, "diverged": type(exc).__name__}
    m = r.metrics()
    p = r.signal("P")
    row.update(rmse=[j.rmse for j in m], mte=[j.mte for j in m], rms_torque=[j.rms_torque for j in m],
               chattering=[j.chattering for j in m],
               P={q: np.percentile(p, q, axis=0).tolist() for q in (0, 5, 50, 95, 100)})
    return row


def epsilon_report(rows: list[dict]) -> str:
    lines = ["| case | delay | compensation | epsilon_scale | RMSE hip / knee [mrad] | MTE [mrad] | "
             "RMS torque [N·m] | chattering Σ|Δu|/duration [N·m/s] | P min / median / 95 % / max (hip; knee) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| {r['case']} | {r['delay']} | {r['compensation']} | {r['epsilon_scale']:g} |"
        if "diverged" in r:
            lines.append(head + f" diverged ({r['diverged']}) | | | | |")
            continue
        p = r["P"]
        ps = "; ".join(f"{p[0][j]:.1e} / {p[50][j]:.3f} / {p[95][j]:.3f} / {p[100][j]:.3f}" for j in (0, 1))
        lines.append(head + f" {r['rmse'][0] * 1e3:.2f} / {r['rmse'][1] * 1e3:.2f} | "
                     f"{r['mte'][0] * 1e3:.1f} / {r['mte'][1] * 1e3:.1f} | "
                     f"{r['rms_torque'][0]:.1f} / {r['rms_torque'][1]:.1f} | "
                     f"{r['chattering'][0]:.0f} / {r['chattering'][1]:.0f} | {ps} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", nargs="+", default=["mismatch", "mismatch_offset"])
    ap.add_argument("--delays", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--epsilon-scale", type=float, default=2.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--epsilon-sweep", nargs="*", type=float, metavar="SCALE",
                    help="instead: AFOFTSMC with these epsilon_scale values (default 0 1 2 4) on "
                    "nominal, mismatch, mismatch_offset, paper config, without delay and with one "
                    "period of delay (without and with prediction), whole-run metrics")
    a = ap.parse_args(argv)
    if a.epsilon_sweep is not None:
        scales = a.epsilon_sweep or [0.0, 1.0, 2.0, 4.0]
        todo = [(case, scale, delay, comp) for case in ("nominal", "mismatch", "mismatch_offset")
                for delay, comp in ((0, "none"), (1, "none"), (1, "predict")) for scale in scales]
        with ProcessPoolExecutor(max_workers=a.workers) as pool:
            rows = list(pool.map(epsilon_one, todo))
        if a.json:
            a.json.write_text(json.dumps(rows, indent=1))
        print(epsilon_report(rows))
        return
    todo = list(jobs(a.cases, a.delays, a.duration, a.epsilon_scale))
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        rows = list(pool.map(one, todo))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    print(f"# {len(rows)} runs of {a.duration:g} s; figures over the last half; "
          f"epsilon_scale {a.epsilon_scale:g}\n")
    print(report(rows, a.cases, a.delays))


if __name__ == "__main__":
    main()
