"""Statistics of a Monte-Carlo study over its runs: quantiles where a diverged run counts as
+inf, runs per status, medians and p95, pairwise win rates, the split by sampled factor and
the one-line-per-controller glance. Every run counts; none is dropped."""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from exo_afoftsmc.studies.monte_carlo.draw_runs import METRICS, STATUSES
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, JOINTS


def quantile(values: Iterable[float], q: float) -> float:
    """The q-quantile (0 ≤ q ≤ 1) with numpy's default linear interpolation, where NaN counts
    as +inf (a diverged run) and a quantile that reaches an infinite value is +inf."""
    x = np.asarray(list(values), dtype=float)
    if x.size == 0:
        return math.nan
    x = np.sort(np.where(np.isnan(x), np.inf, x))
    pos = q * (x.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    w = pos - lo
    if w == 0.0 or x[lo] == x[hi]:
        return float(x[lo])
    if not (math.isfinite(x[lo]) and math.isfinite(x[hi])):
        return math.inf
    return float(x[lo] + w * (x[hi] - x[lo]))


def status_counts(rows: Sequence[Mapping[str, Any]],
                  controllers: Sequence[str] = CONTROLLERS) -> dict[str, dict[str, int]]:
    out = {c: {s: 0 for s in STATUSES} for c in controllers}
    for r in rows:
        out[r["controller"]][r["status"]] += 1
    return out


def column(rows: Sequence[Mapping[str, Any]], controller: str, key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows if r["controller"] == controller])


def summarize(rows: Sequence[Mapping[str, Any]], controllers: Sequence[str] = CONTROLLERS,
              metrics: Sequence[str] = METRICS) -> list[dict[str, Any]]:
    """Median and p95 of every metric per controller and joint, over every run (none dropped)."""
    out = []
    for c in controllers:
        for m in metrics:
            for joint in JOINTS:
                x = column(rows, c, f"{m}_{joint}")
                out.append({"controller": c, "joint": joint, "metric": m, "n": int(x.size),
                            "median": quantile(x, 0.5), "p95": quantile(x, 0.95)})
    return out


def _rank_key(value: float) -> float:
    return math.inf if math.isnan(value) else value


def win_rates(rows: Sequence[Mapping[str, Any]], metric: str = "rmse",
              controllers: Sequence[str] = CONTROLLERS) -> dict[tuple[str, str, str], float]:
    """{(joint, A, B): share of draws where A's ``metric`` is strictly lower than B's}.
    Ties (e.g. both diverged, +inf) count for neither, so W(A, B) + W(B, A) ≤ 1."""
    by_draw: dict[int, dict[str, Mapping[str, Any]]] = {}
    for r in rows:
        by_draw.setdefault(int(r["draw"]), {})[r["controller"]] = r
    draws = [d for d in by_draw.values() if all(c in d for c in controllers)]
    out = {}
    for joint in JOINTS:
        key = f"{metric}_{joint}"
        for a in controllers:
            for b in controllers:
                if a == b:
                    continue
                wins = sum(_rank_key(float(d[a][key])) < _rank_key(float(d[b][key])) for d in draws)
                out[(joint, a, b)] = wins / len(draws) if draws else math.nan
    return out


#: Factors for the "where" table: (label, draw column, bin edges, bin labels).
FACTORS: tuple[tuple[str, str, tuple[float, ...], tuple[str, ...]], ...] = (
    ("measurement delay", "sensor.delay", (0.5,), ("none", "1 step")),
    ("disturbance ω [rad/s]", "plant.disturbance_omega", (10.0, 100.0), ("< 10", "10–100", "≥ 100")),
    ("max abs initial offset [rad]", "max_offset", (0.025,), ("< 0.025", "≥ 0.025")),
    ("velocity noise σ_v [rad/s]", "sensor.velocity_noise", (0.01,), ("< 0.01", "≥ 0.01")),
    ("encoder bits", "sensor.encoder_bits", (14.5,), ("13–14", "15–17")),
    ("mass scale", "plant.mass_scale", (1.0,), ("< 1", "≥ 1")),
    ("hip stiffness [N·m/rad]", "plant.stiffness_hip", (5.0,), ("< 5", "≥ 5")),
    ("cadence scale", "reference.gait.cadence_scale", (1.0,), ("< 1", "≥ 1")),
    ("ROM scale", "reference.gait.rom_scale", (0.75,), ("< 0.75", "≥ 0.75")),
    ("gait source", "gait_file", (0.5,), ("builtin", "user .mot")),
)


def _factor_value(draw: Mapping[str, Any], key: str) -> float:
    if key == "max_offset":
        return max(abs(float(draw.get("plant.initial_offset_hip", 0.0))),
                   abs(float(draw.get("plant.initial_offset_knee", 0.0))))
    if key == "gait_file":
        return float(draw.get("reference.gait.source", "builtin") != "builtin")
    return float(draw[key])


def factor_table(draws: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]],
                 controllers: Sequence[str] = CONTROLLERS) -> list[dict[str, Any]]:
    """Per factor bin and joint: number of draws; median RMSE, chattering and saturated steps
    per controller; the share of draws the first controller (AFOFTSMC) wins against each
    other one (lower RMSE). A factor with one value in every draw is left out."""
    out = []
    first = controllers[0]
    for label, key, edges, names in FACTORS:
        if not draws or (key not in draws[0] and key not in ("max_offset", "gait_file")):
            continue
        values = {int(d["draw"]): _factor_value(d, key) for d in draws}
        if len(set(values.values())) < 2:
            continue                       # fixed (-p) or constant: nothing to split
        bins = {i: int(np.searchsorted(edges, v, side="right")) for i, v in values.items()}
        for b, name in enumerate(names):
            members = {i for i, v in bins.items() if v == b}
            if not members:
                continue
            sub = [r for r in rows if int(r["draw"]) in members]
            wins = win_rates(sub, "rmse", controllers)
            for joint in JOINTS:
                entry: dict[str, Any] = {"factor": label, "bin": name, "joint": joint,
                                         "draws": len(members)}
                for c in controllers:
                    entry[f"median_rmse_{c}"] = quantile(column(sub, c, f"rmse_{joint}"), 0.5)
                for c in controllers[1:]:
                    entry[f"win_{first}_vs_{c}"] = wins[(joint, first, c)]
                for c in controllers:
                    entry[f"median_chattering_{c}"] = quantile(
                        column(sub, c, f"chattering_{joint}"), 0.5)
                    entry[f"median_saturated_steps_{c}"] = quantile(
                        column(sub, c, f"saturated_steps_{joint}"), 0.5)
                out.append(entry)
    return out


#: The reference controller of the ratios in :func:`glance_rows` (when it is in the study).
GLANCE_REFERENCE = "csmc"


def glance_rows(rows: Sequence[Mapping[str, Any]],
                controllers: Sequence[str] = CONTROLLERS) -> list[dict[str, Any]]:
    """One line per controller: runs per status, the median of late RMSE, RMS torque and
    chattering per joint, and the ratio of each median to :data:`GLANCE_REFERENCE`'s."""
    counts = status_counts(rows, controllers)
    medians = {(c, m, j): quantile(column(rows, c, f"{m}_{j}"), 0.5)
               for c in controllers for m in ("rmse_late", "rms_torque", "chattering")
               for j in JOINTS}
    ref = GLANCE_REFERENCE if GLANCE_REFERENCE in controllers else None
    out = []
    for c in controllers:
        line: dict[str, Any] = {"controller": c, **counts[c]}
        for m in ("rmse_late", "rms_torque", "chattering"):
            for j in JOINTS:
                line[f"median_{m}_{j}"] = medians[(c, m, j)]
            if ref is not None:
                for j in JOINTS:
                    base = medians[(ref, m, j)]
                    line[f"{m}_{j}_vs_{ref}"] = (medians[(c, m, j)] / base
                                                 if base and math.isfinite(base) else math.nan)
        out.append(line)
    return out
