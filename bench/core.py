"""Core figures (no middleware): control-law compute per step, the offline loop, its parts.

    python bench/core.py [--tree NAME=DIR ...] [--quick] [--only laws parts offline parity]

prints one JSON line. Each ``--tree`` is a checkout of the three packages (default: this
repository, as ``now``); all trees are loaded into this one process, one after the other under
the same package names (each tree's modules keep their own globals), so that every figure can
interleave the trees call by call or run by run and they share the machine's load — on a
shared machine, measuring one tree after the other compares two different loads.

Every figure is taken on the paper's scenario (``load_scenario(<law>, "nominal")``): the law
answers the states of a real closed-loop run, the plant integrates the torques of that run.
Per-call figures: wall time (``perf_counter_ns``), blocks of 500 calls round-robin over all
variants, median and p99; the 1 % tail includes the scheduler's preemptions. Loop rates: whole
runs alternated over the variants, best of a few.
"""
from __future__ import annotations

import argparse
import gc
import importlib
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("exo_afoftsmc", "exo_plant_sim", "exo_reference")
LAWS = (("csmc", None), ("ftsmc", None), ("afoftsmc", 100), ("afoftsmc", 1000),
        ("afoftsmc", 3000))
BLOCK = 500


def label(kind: str, memory: int | None) -> str:
    return kind if memory is None else f"{kind} L={memory}"


# ------------------------------------------------------------------ code trees

def load_tree(tree: Path) -> SimpleNamespace:
    """Import the packages from ``tree`` afresh; returns the modules the bench uses."""
    for name in [m for m in sys.modules if m.split(".")[0] in PACKAGES]:
        del sys.modules[name]
    sys.path.insert(0, str(tree))
    try:
        ns = SimpleNamespace(
            scenario=importlib.import_module("exo_afoftsmc.studies.scenario"),
            closed_loop=importlib.import_module("exo_afoftsmc.studies.closed_loop"),
            fractional=importlib.import_module("exo_afoftsmc.control.fractional"),
            trajectory=importlib.import_module("exo_reference.trajectory"),
        )
    finally:
        sys.path.remove(str(tree))
    where = Path(ns.scenario.__file__).resolve().parents[2]
    if where != tree.resolve():
        raise RuntimeError(f"imported {where}, not {tree}")
    return ns


class Variant:
    """One code tree: builds the paper's scenario with that tree's modules."""

    def __init__(self, name: str, tree: Path) -> None:
        self.name = name
        self.tree = tree
        self.m = load_tree(tree)

    def build(self, kind: str, memory: int | None = None, duration: float | None = None,
              case: str = "nominal", extra: dict | None = None):
        """(gait, law, controller, plant, steps): ``law`` the bare control law, ``controller``
        what the scenario builds (the law, or the law behind a safety filter where it has one)."""
        over = dict(extra or {})
        if memory:
            over["afoftsmc.memory"] = memory
        sc = self.m.scenario.load_scenario(kind, case, overrides={"controller": over},
                                           duration=duration)
        gait, ctl, plant, steps = sc.build()
        return gait, getattr(ctl, "law", ctl), ctl, plant, steps

    def run(self, gait, law, plant, steps):
        return self.m.closed_loop.run(gait, law, plant, steps)


# ------------------------------------------------------------------ timing

def _blocks(fns: dict, count: int) -> dict[object, np.ndarray]:
    """Per-call wall times [ns] of each fn(k), k < count, round-robin in blocks."""
    out = {key: np.empty(count, dtype=np.int64) for key in fns}
    clock = time.perf_counter_ns
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for lo in range(0, count, BLOCK):
            hi = min(count, lo + BLOCK)
            for key, fn in fns.items():
                arr = out[key]
                for k in range(lo, hi):
                    t0 = clock()
                    fn(k)
                    arr[k] = clock() - t0
    finally:
        if gc_was:
            gc.enable()
    return out


def _summary(ns: np.ndarray) -> dict[str, float]:
    us = ns / 1e3
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "mean": float(us.mean())}


def _block_ratio(a: np.ndarray, b: np.ndarray) -> float:
    """Median over blocks of median(a) / median(b) within the block (same load)."""
    r = [np.median(a[i:i + BLOCK]) / np.median(b[i:i + BLOCK]) for i in range(0, len(a), BLOCK)]
    return float(np.median(r))


def _best_rates(makers: dict, steps: dict, repeats: int) -> dict:
    """Steps/s per key: best of ``repeats`` whole runs, the keys alternated in each round."""
    best = {key: 0.0 for key in makers}
    for _ in range(repeats):
        for key, make in makers.items():
            fn = make()
            t0 = time.perf_counter()
            fn()
            best[key] = max(best[key], steps[key] / (time.perf_counter() - t0))
    return best


# ------------------------------------------------------------------ figures

def law_compute(variants: list[Variant], count: int) -> dict:
    """u = law.step(x, ref) per call, every law of every variant, on one real run's inputs."""
    fns = {}
    for v in variants:
        for kind, memory in LAWS:
            gait, law, _, plant, n = v.build(kind, memory)
            res = v.run(gait, law, plant, n)
            refs = [gait.sample(t) for t in res.t]
            xs, m = res.x, len(res.t)
            law.reset()

            def step(k, law=law, refs=refs, xs=xs, m=m):
                if k % m == 0:
                    law.reset()
                law.step(xs[k % m], refs[k % m])
            fns[(v.name, label(kind, memory))] = step
    times = _blocks(fns, count)
    out: dict = {v.name: {} for v in variants}
    first = variants[0].name
    for (vname, law), ns in times.items():
        r = _summary(ns)
        r["ratio_to_csmc"] = _block_ratio(ns, times[(vname, "csmc")])
        if vname != first:
            r["ratio_to_" + first] = _block_ratio(ns, times[(first, law)])
        out[vname][law] = r
    return out


def parts(variants: list[Variant], count: int) -> dict:
    """The loop's parts, one call each: plant step, RK4 alone, the two reference samplers,
    the GL operator's push for three L, the safety filter (where the tree has one)."""
    fns = {}
    for v in variants:
        gait, law, ctl, plant, n = v.build("csmc")
        res = v.run(gait, law, plant, n)
        u, xs, ts, m = res.u, res.x, res.t, len(res.t)
        gait2, _, _, plant2, _ = v.build("csmc")
        x0 = plant2.x.copy()
        pts = v.m.trajectory.sample_points(gait2, 0.0, ts[-1] + 0.1, 0.001)
        sampler = v.m.trajectory.TrajectorySampler(*pts, 0.001)
        dyn, cfg = plant2.dyn, plant2.config
        g = np.array([0.01, -0.02])

        def plant_step(k, plant2=plant2, x0=x0, u=u, m=m):
            if k % m == 0:
                plant2.reset(x0)
            plant2.step(u[k % m])
        named = {
            "plant.step (RK4, 10 sub-steps)": plant_step,
            "rk4_step alone": lambda k, dyn=dyn, cfg=cfg, xs=xs, u=u, m=m:
                dyn.rk4_step(xs[k % m], u[k % m], cfg.dt, cfg.substeps),
            "gait.sample (offline reference)": lambda k, g2=gait2, ts=ts, m=m: g2.sample(ts[k % m]),
            "TrajectorySampler.sample (controller node)":
                lambda k, s=sampler, ts=ts, m=m: s.sample(ts[k % m]),
        }
        for L in (100, 1000, 3000):
            op = v.m.fractional.GLOperator(-1.7, 0.001, L)
            named[f"GLOperator.push, L={L}"] = lambda k, op=op: op.push(g)
        if ctl is not law and hasattr(ctl, "safety"):
            named["safety filter (SafetyFilter.step)"] = (
                lambda k, sf=ctl.safety, xs=xs, u=u, m=m: sf.step(xs[k % m], u[k % m]))
        for name, fn in named.items():
            fns[(v.name, name)] = fn
    times = _blocks(fns, count)
    out: dict = {v.name: {} for v in variants}
    first = variants[0].name
    for (vname, name), ns in times.items():
        r = _summary(ns)
        if vname != first and (first, name) in times:
            r["ratio_to_" + first] = _block_ratio(ns, times[(first, name)])
        out[vname][name] = r
    return out


def offline(variants: list[Variant], quick: bool) -> dict:
    """Steps/s of the offline loop per law; its law-only and plant-only parts; the loop with
    the scenario's controller (safety filter); growth with duration and with L."""
    reps = 2 if quick else 3
    makers, steps = {}, {}

    def add(key, make, n):
        makers[key], steps[key] = make, n

    for v in variants:
        for kind, memory in LAWS:
            name = label(kind, memory)
            n = v.build(kind, memory)[4]

            def loop(v=v, kind=kind, memory=memory):
                gait, law, _, plant, n = v.build(kind, memory)
                return lambda: v.run(gait, law, plant, n)
            add((v.name, "loop", name), loop, n)

            gait, law, ctl, plant, n = v.build(kind, memory)
            res = v.run(gait, law, plant, n)

            def law_only(v=v, kind=kind, memory=memory, xs=res.x, ts=res.t):
                g, lw, _, _, _ = v.build(kind, memory)

                def go():
                    for k in range(len(ts)):
                        lw.step(xs[k], g.sample(ts[k]))
                return go
            add((v.name, "law_only", name), law_only, n)

            if ctl is not law:
                def with_ctl(v=v, kind=kind, memory=memory):
                    g, _, c, p, m = v.build(kind, memory)
                    return lambda: v.run(g, c, p, m)
                add((v.name, "with_controller", name), with_ctl, n)

            if kind == "csmc":
                def plant_only(v=v, us=res.u):
                    p = v.build("csmc")[3]

                    def go():
                        for k in range(len(us)):
                            p.step(us[k])
                    return go
                add((v.name, "plant_only", "plant"), plant_only, n)
    rates = _best_rates(makers, steps, reps)

    makers, steps = {}, {}
    durations = (1.0, 3.0, 10.0) if quick else (1.0, 3.0, 10.0, 30.0)
    memories = (100, 300, 1000, 3000) if quick else (100, 300, 1000, 3000, 10000)
    v = variants[0]
    for kind, memory in (("csmc", None), ("afoftsmc", 1000)):
        for d in durations:
            def make(kind=kind, memory=memory, d=d):
                gait, law, _, plant, n = v.build(kind, memory, duration=d)
                return lambda: v.run(gait, law, plant, n)
            add((v.name, "duration", f"{label(kind, memory)}|{d:g}"), make, int(round(d / 1e-3)))
    for memory in memories:
        def make(memory=memory):
            gait, law, _, plant, n = v.build("afoftsmc", memory)
            return lambda: v.run(gait, law, plant, n)
        add((v.name, "memory", str(memory)), make, 3000)
    rates.update(_best_rates(makers, steps, 1 if quick else 3))

    out: dict = {w.name: {"loop": {}, "law_only": {}, "plant_only": {}, "with_controller": {},
                          "duration": {}, "memory": {}} for w in variants}
    for (vname, group, key), rate in rates.items():
        if group == "duration":
            name, d = key.split("|")
            out[vname]["duration"].setdefault(name, {})[d] = rate
        else:
            out[vname][group][key] = rate
    return out


PARITY_CASES = (
    ("csmc", "mismatch_offset", {}), ("ftsmc", "mismatch_offset", {}),
    ("ftsmc", "mismatch_offset", {"ftsmc.literal_eq51": True}),
    ("afoftsmc", "mismatch_offset", {}), ("afoftsmc", "nominal", {"afoftsmc.memory": 3000}),
    ("afoftsmc", "mismatch", {"afoftsmc.predict_fractional": True}),
    ("afoftsmc", "mismatch_offset", {"model.discretization": "lagrangian"}),
)


def parity_arrays(v: Variant, duration: float) -> dict[str, np.ndarray]:
    """What the hot-path edits must keep: each law's offline run (x, u, internals) on several
    cases and options, and the controller's trajectory sampler at three point spacings."""
    arrays = {}
    for kind, case, over in PARITY_CASES:
        name = f"{kind} {case}" + "".join(f", {k}={v_}" for k, v_ in over.items())
        gait, law, _, plant, steps = v.build(kind, None, duration, case, over)
        res = v.run(gait, law, plant, steps)
        arrays[name + ": x"], arrays[name + ": u"], arrays[name + ": signals"] = (
            res.x, res.u, res.signals)
    gait = v.build("csmc")[0]
    ts = np.arange(int(round(duration / 0.001))) * 0.001
    for spacing in (0.001, 0.0005, 0.004):
        pts = v.m.trajectory.sample_points(gait, 0.0, duration + 0.01, spacing)
        sampler = v.m.trajectory.TrajectorySampler(*pts, 0.001)
        rows = [sampler.sample(t) for t in ts]
        arrays[f"TrajectorySampler.sample, points {spacing * 1e3:g} ms apart"] = np.array(
            [np.concatenate((r.q, r.dq, r.ddq, r.q_next, r.dq_next)) for r in rows])
    return arrays


def parity(variants: list[Variant], duration: float) -> dict:
    base = parity_arrays(variants[0], duration)
    out = {}
    for v in variants[1:]:
        other = parity_arrays(v, duration)
        out[v.name] = {}
        for key, a in base.items():
            b = other[key]
            same = a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
            out[v.name][key] = 0.0 if same else (
                float(np.nanmax(np.abs(a - b))) if a.shape == b.shape else float("inf"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                    help="a code tree to measure (repeatable; default now=<this repository>)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="+", choices=("laws", "parts", "offline", "parity"),
                    default=["laws", "parts", "offline", "parity"])
    args = ap.parse_args(argv)
    trees = [t.split("=", 1) for t in args.tree] or [["now", str(REPO)]]
    variants = [Variant(name, Path(path)) for name, path in trees]
    count = (2000 if args.quick else 12000)
    result: dict = {"trees": {v.name: str(v.tree) for v in variants}}
    if "laws" in args.only:
        result["laws"] = law_compute(variants, count)
    if "parts" in args.only:
        result["parts"] = parts(variants, count)
    if "offline" in args.only:
        result["offline"] = offline(variants, args.quick)
    if "parity" in args.only and len(variants) > 1:
        result["parity"] = parity(variants, 1.0)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
