"""The one-at-a-time sensitivity sweep of the AFOFTSMC parameters λ, c2, L, δ, ε, σ around the
paper's values (:data:`SWEEP`) on the three standard cases, with CSMC and FTSMC as the
reference lines; no sensor model, no draw."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from exo_afoftsmc.base.config_files import PAPER_CASES as CASES
from exo_afoftsmc.studies.monte_carlo.draw_runs import run_one

#: One-at-a-time sweep of AFOFTSMC around the paper's values (L: our default, not the paper's).
SWEEP: dict[str, tuple[str, tuple[float, ...], float, bool]] = {
    # key: (ROS parameter, values, paper value, log axis)
    "lambda": ("afoftsmc.lambda", (-2.0, -1.9, -1.8, -1.7, -1.6, -1.5, -1.3, -1.0, -0.7, -0.5,
                                   -0.3, -0.1), -1.7, False),
    "c2": ("afoftsmc.c2", (1.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0), 100.0, True),
    "L": ("afoftsmc.memory", (1, 10, 30, 50, 100, 150, 200, 300, 500, 1000, 2000, 3000), 100, True),
    "delta": ("afoftsmc.delta", (1.0, 10.0, 50.0, 160.0, 500.0, 2000.0, 10000.0), 160.0, True),
    "epsilon": ("afoftsmc.epsilon", (1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 500.0, 5000.0), 500.0, True),
    "sigma": ("afoftsmc.sigma", (0.006, 0.06, 0.6, 6.0, 60.0, 600.0), 0.6, True),
}
SWEEP_SYMBOLS = {"lambda": "λ", "c2": "c2", "L": "L", "delta": "δ", "epsilon": "ε", "sigma": "σ"}
PER_JOINT_SWEEP = ("afoftsmc.c2", "afoftsmc.sigma")


@dataclass(frozen=True)
class SweepPoint:
    """One run of the sweep: AFOFTSMC with one parameter changed, or a baseline controller."""

    parameter: str          # SWEEP key, or "" for a baseline run
    value: float
    case: str
    controller: str = "afoftsmc"


def run_sweep_point(task: tuple[SweepPoint, float, Mapping[str, Any]]) -> dict[str, Any]:
    """One sweep run (``task`` = (point, duration, the study's fixed controller overrides)):
    its row, with the swept parameter, value and case."""
    point, duration, controller_overrides = task
    overrides = dict(controller_overrides)
    if point.parameter:
        name = SWEEP[point.parameter][0]
        value = point.value
        if name in PER_JOINT_SWEEP:
            value = [float(value), float(value)]
        elif name == "afoftsmc.memory":
            value = int(value)
        overrides[name] = value
    row = run_one(point.controller, {"controller": overrides}, duration, case=point.case)
    return {"parameter": point.parameter or "baseline", "value": point.value,
            "case": point.case, **row}


def sweep_points(cases: Sequence[str] = CASES) -> list[SweepPoint]:
    """Every run of the sweep: the baselines (CSMC, FTSMC), then each value of each parameter,
    on every case."""
    points = [SweepPoint("", math.nan, case, c) for case in cases for c in ("csmc", "ftsmc")]
    points += [SweepPoint(key, float(v), case) for key, (_, values, _, _) in SWEEP.items()
               for v in values for case in cases]
    return points


def sweep_row(rows: Sequence[Mapping[str, Any]], key: str, value: float,
              case: str) -> Mapping[str, Any] | None:
    """The sweep's AFOFTSMC run with parameter ``key`` at ``value`` on ``case`` (None if absent)."""
    return next((x for x in rows if x["parameter"] == key and x["case"] == case
                 and float(x["value"]) == float(value)), None)


def baseline_row(rows: Sequence[Mapping[str, Any]], case: str,
                 controller: str) -> Mapping[str, Any] | None:
    """The sweep's reference run of ``controller`` on ``case`` (None if absent)."""
    return next((x for x in rows if x["parameter"] == "baseline" and x["case"] == case
                 and x["controller"] == controller), None)
