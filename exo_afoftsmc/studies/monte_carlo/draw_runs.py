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

from exo_afoftsmc.base.errors import ExoError, SimulationError
from exo_afoftsmc.control.metrics import joint_metrics
from exo_afoftsmc.control.sensor import Sensor
from exo_afoftsmc.control.config import build_controller
from exo_afoftsmc.control.sensor import BatchSensor
from exo_afoftsmc.studies.closed_loop import BatchGroup, run, run_batch
from exo_plant_sim.batch_plant import BatchPlant
from exo_plant_sim.plant import Plant
from exo_reference.gait import GaitReference
from exo_reference.gait_table import LoopReference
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


def _metric_columns(t: np.ndarray, e: np.ndarray, u_applied: np.ndarray) -> dict[str, float]:
    ms = joint_metrics(t, e, u_applied, None)
    late = late_rmse(e)
    out = {}
    for m in METRICS:
        for j, joint in enumerate(JOINTS):
            value = float(late[j]) if m == "rmse_late" else float(getattr(ms[j], m))
            out[f"{m}_{joint}"] = value if math.isfinite(value) else math.inf
    return out


def _loop_stopped(kind: str, text: str) -> str:
    return f"loop stopped: {kind}: {text}".replace("\n", " ")[:200]


def _run_row(label: str, t: np.ndarray, x: np.ndarray | None, e: np.ndarray | None,
             u_applied: np.ndarray | None, limit_count: np.ndarray, stopped: str,
             saturated: np.ndarray, guard: int, wall: float) -> dict[str, Any]:
    """One run's row: metrics and status from its time series (None, with the reason in
    ``stopped``, when the loop stopped), as the module docstring defines them."""
    row: dict[str, Any] = {"controller": label}
    reason = stopped
    if x is not None:
        row.update(_metric_columns(t, e, u_applied))
        finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(u_applied)))
        max_error = float(np.max(np.abs(e))) if finite else math.inf
        if not finite:
            reason = "non-finite state or torque"
        elif np.any(limit_count > 0):
            hit = [JOINTS[j] for j in range(2) if limit_count[j] > 0]
            reason = f"hard stop reached ({', '.join(hit)})"
        elif max_error > DIVERGENCE_ERROR:
            reason = f"position error {max_error:.3g} rad > {DIVERGENCE_ERROR:g} rad"
    else:
        row.update(_inf_metrics())
    row["status"] = "diverged" if reason else ("saturated" if saturated.any() else "ok")
    row["reason"] = reason
    row["saturated_steps_hip"], row["saturated_steps_knee"] = int(saturated[0]), int(saturated[1])
    row["guard_steps"] = guard
    row["wall"] = wall
    return row


def _guard_count(counts: Mapping[str, np.ndarray]) -> int:
    """Interventions of a safety filter other than saturation."""
    return int(sum(np.sum(v) for k, v in counts.items() if k != "saturation"))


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
    return _guard_count(counts) if isinstance(counts, Mapping) else 0


def _scenario(controller: str, params: Mapping[str, Mapping[str, Any]], duration: float,
              case: str):
    return load_scenario(controller, case, duration=duration,
                         overrides={p: dict(params.get(p, {}))
                                    for p in ("controller", "plant", "reference")})


def run_one(controller: str, params: Mapping[str, Mapping[str, Any]], duration: float,
            noise_seed=None, case: str = "nominal", label: str | None = None) -> dict[str, Any]:
    """One controller on one scenario (``params`` = {"controller", "plant", "reference",
    "sensor"} overrides on ``case``): its status, why, and its metrics per joint. ``label``
    names the run's ``controller`` (a variant's name; default the law's)."""
    gait, law, plant, steps = _scenario(controller, params, duration, case).build()
    cfg = sensor_config(params.get("sensor", {}))
    sensor = None if cfg.is_ideal else Sensor(cfg, seed=noise_seed)
    t0 = time.perf_counter()
    stopped = ""
    result = None
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            result = run(gait, law, plant, steps, sensor=sensor)
        except SimulationError as exc:
            # the plant left the floats (it turns its dynamics' math errors into this); any
            # other exception is a fault of the code or the set-up, never a diverged run
            stopped = _loop_stopped(type(exc).__name__, str(exc))
        series = (None, None, None, None) if result is None else \
            (result.t, result.x, result.e, result.u_applied)
        return _run_row(label or controller, *series, plant.limit_count, stopped,
                        _saturation_steps(law, plant), _guard_steps(law),
                        time.perf_counter() - t0)


def _draw_runs(study: Study, index: int) -> list[tuple[str, tuple, str, dict]]:
    """(controller name, run key, law, run params) of every controller on draw ``index``: a
    variant that is its law in this draw (e.g. +predict without delay) has that law's key."""
    params = study.draw(index)
    out = []
    for name in study.controllers:
        variant = parse_variant(name)
        run_params = {**params, "controller": {**params.get("controller", {}),
                                               **variant.overrides(params)}}
        key = (index, variant.law, repr(sorted(run_params["controller"].items())))
        out.append((name, key, variant.law, run_params))
    return out


def run_draw(task: tuple[Study, int]) -> list[dict[str, Any]]:
    """Every controller of the study on draw ``index``, one scalar loop each (the reference
    implementation of :func:`run_draws`)."""
    study, index = task
    rows = []
    done: dict[tuple, dict[str, Any]] = {}
    for name, key, law, run_params in _draw_runs(study, index):
        if key not in done:
            done[key] = run_one(law, run_params, study.duration,
                                noise_seed=seed_sequence(study.seed, index, 1), label=name)
        rows.append({"draw": index, **done[key], "controller": name})
    return rows


def run_draws(task: tuple[Study, Sequence[int]]) -> list[tuple[int, list[dict[str, Any]]]]:
    """Every controller of the study on each draw of ``task`` (the unit of work of a worker),
    all in one batched loop (:func:`~exo_afoftsmc.studies.closed_loop.run_batch`): (index,
    that draw's rows) per draw, in the task's order. A run the batch cannot hold (the OpenSim
    plant, a session reference) runs in the scalar loop; the rows are those of
    :func:`run_draw` either way."""
    study, indices = task
    plan = {index: _draw_runs(study, index) for index in indices}
    unique: dict[tuple, tuple[str, str, dict, int]] = {}
    for index, runs in plan.items():
        for name, key, law, run_params in runs:
            unique.setdefault(key, (name, law, run_params, index))
    rows = _batched_rows(study, unique)
    return [(index, [{"draw": index, **rows[key], "controller": name}
                     for name, key, _, _ in runs]) for index, runs in plan.items()]


def _batched_rows(study: Study, runs: Mapping[tuple, tuple[str, str, dict, int]]
                  ) -> dict[tuple, dict[str, Any]]:
    """The row of every run (key -> row), the batchable ones in one batch."""
    rows: dict[tuple, dict[str, Any]] = {}
    batch = []      # (key, label, gait, plant, controller overrides, sensor config, seed)
    worlds: dict[str, tuple] = {}      # the controllers of a draw share its gait and plant
    for key, (label, law, run_params, index) in runs.items():
        scenario = _scenario(law, run_params, study.duration, "nominal")
        world = repr([sorted(scenario.core(part).items()) for part in ("plant", "reference")])
        if world not in worlds:
            worlds[world] = scenario.build_world()
        gait, plant, steps = worlds[world]
        if type(plant) is not Plant or type(gait) is not GaitReference:
            rows[key] = run_one(law, run_params, study.duration,
                                noise_seed=seed_sequence(study.seed, index, 1), label=label)
            continue
        batch.append((key, label, gait, plant, scenario.core("controller"),
                      sensor_config(run_params.get("sensor", {})),
                      seed_sequence(study.seed, index, 1), steps))
    if not batch:
        return rows
    t0 = time.perf_counter()
    by_controller: dict[str, list[int]] = {}
    for i, item in enumerate(batch):
        by_controller.setdefault(repr(sorted(item[4].items())), []).append(i)
    configs = [item[5] for item in batch]
    sensor = None if all(c.is_ideal for c in configs) else \
        BatchSensor(configs, [item[6] for item in batch])
    steps = batch[0][7]
    plant = BatchPlant([item[3].config for item in batch], np.stack([item[3].x for item in batch]))
    groups = []
    for members in by_controller.values():
        controller = build_controller(batch[members[0]][4], batch=len(members))
        reference = LoopReference([batch[i][2] for i in members], steps, plant.configs[0].dt,
                                  np.array([configs[i].delay for i in members]),
                                  getattr(controller, "lead_time", 0.0))
        groups.append(BatchGroup(controller, np.array(members), reference))
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_batch(groups, plant, steps, sensor)
        wall = (time.perf_counter() - t0) / len(batch)
        errors = result.e
        for b, (key, label, *_rest) in enumerate(batch):
            counts = {cause: value[b] for cause, value in result.safety_counts.items()}
            saturated = plant.saturation_count[b] + counts.get("saturation", 0)
            if plant.failed[b]:
                if plant.failure_kind[b] != "SimulationError":   # as run_one: not a result
                    raise ExoError(f"run {label} of draw {key[0]}: {plant.failure[b]}")
                stopped = _loop_stopped(plant.failure_kind[b], plant.failure[b])
                series = (None, None, None, None)
            else:
                stopped = ""
                series = (result.t, result.x[:, b], errors[:, b], result.u_applied[:, b])
            rows[key] = _run_row(label, *series, plant.limit_count[b], stopped,
                                 np.asarray(saturated, dtype=np.int64), _guard_count(counts),
                                 wall)
    return rows
