"""What one run of the Monte-Carlo study is: one controller on one scenario, its status and
metrics (:func:`run_one`), and every controller of the study on one draw (:func:`run_draw`,
the unit of work that :mod:`~exo_afoftsmc.studies.monte_carlo.execution` hands out).

The sensor delay is a *measurement* delay (the law at step k sees x(k − d), its command acts
at once). :func:`closed_loop.run` samples every law's reference at the measurement's time plus
the law's lead, t(k) − d·T + delay_steps·T, as the controller node samples it at the state's
stamp; a delay-compensated variant with delay_steps = d is then the hardware loop with a
d-period actuation delay, shifted by d steps (up to the start: the sensor repeats its first
reading, the robot applies zero torque until the first command arrives).

Each run ends in exactly one status: ``diverged`` (a non-finite state or torque, a joint at a
hard stop, a position error above :data:`DIVERGENCE_ERROR`, or a plant that raised
:class:`~exo_afoftsmc.base.errors.SimulationError`; any other exception stops the study), else
``saturated`` (the actuator or the controller's torque limit clipped the command at least once),
else ``ok``. Nothing is dropped: every run is in ``runs.csv`` and in every distribution, a
diverged run with its metrics where they are finite and +inf where they are not.
"""
from __future__ import annotations

import math
import time
import warnings
from typing import Any, Mapping, Sequence

import numpy as np

from exo_afoftsmc.base.errors import SimulationError
from exo_afoftsmc.control.metrics import joint_metrics
from exo_afoftsmc.control.sensor import Sensor
from exo_afoftsmc.studies.closed_loop import RunResult, run
from exo_afoftsmc.studies.monte_carlo.study import JOINTS, Study, seed_sequence, sensor_config
from exo_afoftsmc.studies.monte_carlo.variants import parse_variant
from exo_afoftsmc.studies.scenario import load_scenario

#: Per joint, in runs.csv. ``rmse_late`` is the RMSE over the second half of the run (after the
#: transient of the initial offset); the others are exo_afoftsmc.control.metrics' (the paper's Table 1
#: and more), over the whole run.
METRICS = ("rmse", "rmse_late", "mae", "mte", "rms_torque", "peak_torque", "chattering")
#: The status of a run, one of these (the module's docstring says which).
STATUSES = ("ok", "saturated", "diverged")
#: A run whose position error exceeds this [rad] (on either joint, at any step) diverged.
DIVERGENCE_ERROR = 1.0


def _inf_metrics() -> dict[str, float]:
    return {f"{m}_{j}": math.inf for m in METRICS for j in JOINTS}


def late_rmse(e: np.ndarray) -> np.ndarray:
    """RMSE per joint over the second half of the steps (k ≥ N // 2)."""
    late = np.asarray(e, dtype=float)[len(e) // 2:]
    return np.sqrt(np.mean(np.square(late), axis=0))


def _metric_columns(result: RunResult) -> dict[str, float]:
    ms = joint_metrics(result.t, result.e, result.u_applied, None)
    late = late_rmse(result.e)
    out = {}
    for m in METRICS:
        for j, joint in enumerate(JOINTS):
            value = float(late[j]) if m == "rmse_late" else float(getattr(ms[j], m))
            out[f"{m}_{joint}"] = value if math.isfinite(value) else math.inf
    return out


def _saturation_steps(law, plant) -> np.ndarray:
    """Steps at which a torque limit clipped the command, per joint: the plant's actuator and,
    when the controller has a safety filter with a torque limit, that filter's."""
    steps = np.array(plant.saturation_count, dtype=np.int64)
    safety = getattr(law, "safety", None)
    counts = getattr(safety, "counts", None)
    if isinstance(counts, Mapping) and "saturation" in counts:
        steps = steps + np.asarray(counts["saturation"], dtype=np.int64)
    return steps


def _guard_steps(law) -> int:
    """Interventions of the controller's safety filter other than saturation (0 if none)."""
    counts = getattr(getattr(law, "safety", None), "counts", None)
    if not isinstance(counts, Mapping):
        return 0
    return int(sum(np.sum(v) for k, v in counts.items() if k != "saturation"))


def run_one(controller: str, params: Mapping[str, Mapping[str, Any]], duration: float,
            noise_seed=None, case: str = "nominal", label: str | None = None) -> dict[str, Any]:
    """One controller on one scenario (``params`` = {"controller", "plant", "reference",
    "sensor"} overrides on ``case``): its status, why, and its metrics per joint. ``label``
    names the run's ``controller`` (a variant's name; default the law's)."""
    scenario = load_scenario(controller, case, duration=duration,
                             overrides={p: dict(params.get(p, {}))
                                        for p in ("controller", "plant", "reference")})
    gait, law, plant, steps = scenario.build()
    sensor_params = params.get("sensor", {})
    cfg = sensor_config(sensor_params)
    sensor = None if cfg.is_ideal else Sensor(cfg, seed=noise_seed)
    row: dict[str, Any] = {"controller": label or controller}
    t0 = time.perf_counter()
    reason = ""
    result = None
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            result = run(gait, law, plant, steps, sensor=sensor)
        except SimulationError as exc:
            # the plant left the floats (it turns its dynamics' math errors into this); any
            # other exception is a fault of the code or the set-up, never a diverged run
            reason = f"loop stopped: {type(exc).__name__}: {exc}".replace("\n", " ")[:200]
        if result is not None:
            row.update(_metric_columns(result))
            finite = bool(np.all(np.isfinite(result.x)) and np.all(np.isfinite(result.u_applied)))
            max_error = float(np.max(np.abs(result.e))) if finite else math.inf
            if not finite:
                reason = "non-finite state or torque"
            elif np.any(plant.limit_count > 0):
                hit = [JOINTS[j] for j in range(2) if plant.limit_count[j] > 0]
                reason = f"hard stop reached ({', '.join(hit)})"
            elif max_error > DIVERGENCE_ERROR:
                reason = f"position error {max_error:.3g} rad > {DIVERGENCE_ERROR:g} rad"
        else:
            row.update(_inf_metrics())
    sat = _saturation_steps(law, plant)
    row["status"] = "diverged" if reason else ("saturated" if sat.any() else "ok")
    row["reason"] = reason
    row["saturated_steps_hip"], row["saturated_steps_knee"] = int(sat[0]), int(sat[1])
    row["guard_steps"] = _guard_steps(law)
    row["wall"] = time.perf_counter() - t0
    return row


def run_draw(task: tuple[Study, int]) -> list[dict[str, Any]]:
    """Every controller of the study on draw ``index`` (the unit of work of a worker)."""
    study, index = task
    params = study.draw(index)
    rows = []
    done: dict[tuple[str, str], dict[str, Any]] = {}
    for name in study.controllers:
        variant = parse_variant(name)
        run_params = {**params, "controller": {**params.get("controller", {}),
                                               **variant.overrides(params)}}
        # a variant that is its law in this draw (e.g. +predict without delay) runs once
        key = (variant.law, repr(sorted(run_params["controller"].items())))
        if key in done:
            row = {**done[key], "controller": name}
        else:
            row = run_one(variant.law, run_params, study.duration,
                          noise_seed=seed_sequence(study.seed, index, 1), label=name)
            done[key] = row
        rows.append({"draw": index, **row})
    return rows


def run_draws(task: tuple[Study, Sequence[int]]) -> list[tuple[int, list[dict[str, Any]]]]:
    """Every controller of the study on each draw of ``task`` (the unit of work of a worker):
    (index, that draw's rows) per draw, in the task's order."""
    study, indices = task
    return [(index, run_draw((study, index))) for index in indices]
