"""Monte-Carlo robustness study of AFOFTSMC, CSMC and FTSMC on the offline loop (no ROS).

    exo_experiment --monte-carlo N --seed S [--workers W] [--output DIR] [--duration S]
                   [--gait FILE ...] [-p PART:NAME=VALUE ...] [--variants NAME ...]
                   [--no-sweep] [--no-figures]

Each of the N draws is one randomised scenario (:func:`draw_parameters`); every controller
of the study runs on the same draw, with the same sensor-noise sequence (common random
numbers), so a pairwise comparison sees the same plant, gait, disturbance and noise. The
controllers are the three paper laws, or with ``--variants`` any list of variants
``LAW[+OPTION...]`` (e.g. ``afoftsmc csmc afoftsmc+predict``): a law with the controller
overrides of its options, from the one table :data:`VARIANT_OPTIONS` (``+predict``: delay
compensation over the draw's sensor delay, …). A variant's name is its ``controller`` in every
table; the default study (no ``--variants``) is ``afoftsmc csmc ftsmc``, unchanged. A variant
that is its law in a draw (``+predict`` without delay) is run once and its row copied.

A draw depends only on (S, its index): numpy ``SeedSequence(S, spawn_key=(index,))`` for the
scenario and ``spawn_key=(index, 1)`` for the noise, so the results do not depend on the
worker count or on the order in which workers finish.

What a draw samples (every value is an ordinary parameter of the nodes' tables, applied as an
override on the ``nominal`` case, plus the measurement model of :mod:`exo_afoftsmc.control.sensor`):
see :data:`DISTRIBUTIONS`. ``-p PART:NAME=VALUE`` (PART = controller | plant | reference |
sensor) fixes a value for every draw, after the draw (e.g. ``-p sensor:delay=0`` removes the
delay, ``-p sensor:delay=2`` gives every draw two periods of it, ``-p
plant:torque_limit=[.inf,.inf]`` removes the actuator limit; the controllers' own
``torque_limit`` is .inf in the paper configs, so that leaves no limit at all).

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

Then (unless ``--no-sweep``) a one-at-a-time sensitivity sweep of the AFOFTSMC parameters
λ, c2, L, δ, ε, σ around the paper's values (:data:`SWEEP`) on the three standard cases, with
CSMC and FTSMC as the reference lines.

Under DIR: ``report.md``, ``draws.csv`` (every draw's parameters), ``runs.csv`` (every run),
``summary.csv`` (median and p95 per controller, joint and metric), ``win_rates.csv``,
``factors.csv``, ``sweep.csv``, ``variants.csv`` (one line per controller: its accounting,
medians and, when ``csmc`` is in the study, the ratios to CSMC's) and the figures
``fig_mc_boxplots.png``, ``fig_sweep.png``.

Exit status: 0 (diverged and saturated runs are results, not failures), 2 on bad arguments
or parameters, 130 on Ctrl-C. Pure numpy; nothing here imports rclpy.
"""
from __future__ import annotations

import argparse
import csv
import math
import multiprocessing
import os
import signal
import sys
import time
import warnings
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence, TextIO

import numpy as np

from exo_afoftsmc.studies.closed_loop import RunResult, run
from exo_afoftsmc.base.config_files import PAPER_CASES as CASES
from exo_afoftsmc.base.errors import ExoError, SimulationError
from exo_afoftsmc.control.metrics import joint_metrics
from exo_afoftsmc.studies.offline import parse_override
from exo_afoftsmc.studies.scenario import load_scenario
from exo_afoftsmc.control.sensor import Sensor, SensorConfig, encoder_resolution
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_reference.gait import DATA_DIR, GaitConfig, GaitReference

PROG = "exo_experiment --monte-carlo"
CONTROLLERS: tuple[str, ...] = tuple(CONTROLLER_TYPES)
JOINTS = ("hip", "knee")
#: Per joint, in runs.csv. ``rmse_late`` is the RMSE over the second half of the run (after the
#: transient of the initial offset); the others are exo_afoftsmc.control.metrics' (the paper's Table 1
#: and more), over the whole run.
METRICS = ("rmse", "rmse_late", "mae", "mte", "rms_torque", "peak_torque", "chattering")
#: The metrics the report gives distributions of.
REPORT_METRICS = ("rmse", "rmse_late", "mte", "rms_torque", "chattering")
METRIC_LABELS = {"rmse": "RMSE [rad]", "rmse_late": "RMSE 2nd half [rad]",
                 "mae": "MAE [rad]", "mte": "MTE [rad]",
                 "rms_torque": "RMS torque [N·m]", "peak_torque": "peak torque [N·m]",
                 "chattering": "chattering [N·m/s]"}
STATUSES = ("ok", "saturated", "diverged")
SENSOR_PARAMS = ("position_noise", "velocity_noise", "encoder_bits", "delay")
PARTS = ("controller", "plant", "reference", "sensor")

#: The user trial shipped with the package, drawn as a user gait file when no --gait is given.
MOT_TRIAL = DATA_DIR / "subject01_walk1_ik.mot"
#: Actuator limit of the plant in every draw [N·m]: the paper gives none; these are the
#: safety filter's default limits (exo_afoftsmc.control.safety.SafetyConfig). ``-p plant:torque_limit``.
TORQUE_LIMIT = (120.0, 80.0)
#: A run whose position error exceeds this [rad] (on either joint, at any step) diverged.
DIVERGENCE_ERROR = 1.0

#: What each draw samples; the order of the calls in :func:`draw_parameters` is part of the
#: reproducibility contract (U = uniform, logU = log-uniform, B(p) = Bernoulli).
DISTRIBUTIONS: tuple[tuple[str, str, str], ...] = (
    ("plant", "mass_scale, inertia_scale, com_scale", "each U(0.8, 1.2): ±20 % mismatch of the "
     "plant's masses, COM inertias and COM distances against the controller's nominal model"),
    ("plant", "damping", "hip U(0, 2), knee U(0, 1) N·m·s/rad, unmodelled viscous damping "
     "(the `mismatch` case's 1.0 / 0.5 are the means)"),
    ("plant", "stiffness", "hip U(0, 10), knee U(0, 5) N·m/rad, unmodelled passive stiffness K q"),
    ("plant", "disturbance", "sin_t: A sin(ω t), hip A ~ U(2.5, 7.5), knee −U(2.5, 7.5) N·m, "
     "ω ~ logU(1, 1000) rad/s; ω = 1000 rad/s at T = 1 ms is exactly the paper's 5 sin k"),
    ("plant", "initial_offset", "each joint U(−0.05, 0.05) rad"),
    ("plant", "torque_limit", f"fixed {TORQUE_LIMIT[0]:g} / {TORQUE_LIMIT[1]:g} N·m "
     "(actuator saturation; not drawn)"),
    ("reference", "gait.source", "uniform over builtin and the user trial files "
     "(default: the shipped subject01_walk1_ik.mot, read as a user file)"),
    ("reference", "gait.cadence_scale", "U(0.7, 1.3)"),
    ("reference", "gait.rom_scale", "U(0.5, 1.0)"),
    ("reference", "gait.phase", "U(0, 1): gait phase at t = 0"),
    ("sensor", "position_noise", "σ_q ~ U(0, 2e-4) rad, Gaussian on the measured angles"),
    ("sensor", "velocity_noise", "σ_v ~ U(0, 0.02) rad/s, Gaussian on the measured velocities"),
    ("sensor", "encoder_bits", "uniform integer 13 … 17: angles quantised to 2π / 2^bits"),
    ("sensor", "delay", "B(0.5): one control period of measurement delay"),
)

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

#: A value in :data:`VARIANT_OPTIONS` that stands for the draw's sensor delay (whole periods);
#: an option holding it is off in a draw without delay (there is nothing to compensate).
FOLLOW_DELAY = "<the draw's sensor delay>"
#: A value that stands for the draw's plant ``torque_limit`` (the actuator's).
FOLLOW_LIMIT = "<the draw's plant torque_limit>"

#: The ``+OPTION`` vocabulary of ``--variants LAW[+OPTION...]``, the one place a variant's
#: parameters are defined: option -> (controller overrides, the laws it applies to (() =
#: every law), what it is). Options apply in the order given; two that set one parameter to
#: different values are refused, as is a ``-p controller:`` value for a parameter a variant sets.
VARIANT_OPTIONS: Mapping[str, tuple[Mapping[str, Any], tuple[str, ...], str]] = {
    "predict": ({"delay_compensation": "predict", "delay_steps": FOLLOW_DELAY}, (),
                "delay compensation (exo_afoftsmc/control/delay.py) over the study's delay: "
                "`delay_steps` = the draw's sensor delay; off in a draw without delay"),
    "predict1": ({"delay_compensation": "predict", "delay_steps": 1}, (),
                 "delay compensation over 1 period whatever the sensor delay"),
    "predict2": ({"delay_compensation": "predict", "delay_steps": 2}, (),
                 "delay compensation over 2 periods whatever the sensor delay"),
    "limit": ({"torque_limit": FOLLOW_LIMIT}, (),
              "the controller's own `torque_limit` (safety filter) at the draw's actuator limit, "
              "as the hardware configs have it: the law and its predictor know the torque the "
              "actuator applies"),
    "dob": ({"disturbance_observer": "dob"}, (),
            "disturbance observer (`disturbance_observer: dob`, default `dob_bandwidth`)"),
    "eps": ({"afoftsmc.epsilon_scale": 2.0}, ("afoftsmc",),
            "adaptive ε (`afoftsmc.epsilon_scale` 2, as bench/dob_robustness.py, default "
            "`afoftsmc.epsilon_window`; 0 = the paper's fixed ε)"),
}


class UsageError(ExoError):
    """A command-line argument of the study cannot be used."""


# --------------------------------------------------------------------------------------------
# Variants: LAW[+OPTION...]
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Variant:
    """A controller of the study: a paper law and the options of :data:`VARIANT_OPTIONS`."""

    name: str
    law: str
    options: tuple[str, ...] = ()

    @property
    def parameters(self) -> tuple[str, ...]:
        """The controller parameters the variant's options set."""
        return tuple(dict.fromkeys(k for o in self.options for k in VARIANT_OPTIONS[o][0]))

    def overrides(self, params: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
        """The controller overrides of the variant in a draw ``params`` (its ``sensor`` delay
        and ``plant`` torque limit resolve :data:`FOLLOW_DELAY` / :data:`FOLLOW_LIMIT`)."""
        delay = int(params.get("sensor", {}).get("delay", 0))
        limit = params.get("plant", {}).get("torque_limit", [math.inf, math.inf])
        out: dict[str, Any] = {}
        for option in self.options:
            values = dict(VARIANT_OPTIONS[option][0])
            if FOLLOW_DELAY in values.values() and delay == 0:
                continue
            for k, v in values.items():
                if v == FOLLOW_DELAY:
                    values[k] = delay
                elif v == FOLLOW_LIMIT:
                    values[k] = [float(x) for x in limit]
            out.update(values)
        return out


def _variant_problem(name: str) -> str | None:
    law, *options = name.split("+")
    if law not in CONTROLLER_TYPES:
        return f"{name}: no law {law!r} (one of {', '.join(CONTROLLER_TYPES)})"
    unknown = [o for o in options if o not in VARIANT_OPTIONS]
    if unknown:
        return (f"{name}: unknown option{'s' if len(unknown) > 1 else ''} "
                + ", ".join(f"+{o}" if o else "'+' with nothing after it" for o in unknown)
                + " (known: " + ", ".join(f"+{o}" for o in VARIANT_OPTIONS) + ")")
    if len(set(options)) < len(options):
        return f"{name}: an option given twice"
    for o in options:
        laws = VARIANT_OPTIONS[o][1]
        if laws and law not in laws:
            return f"{name}: +{o} applies to {', '.join(laws)} only"
    seen: dict[str, tuple[str, Any]] = {}
    for o in options:
        for k, v in VARIANT_OPTIONS[o][0].items():
            if k in seen and seen[k][1] != v:
                return f"{name}: +{seen[k][0]} and +{o} both set {k}"
            seen[k] = (o, v)
    return None


def parse_variant(name: str) -> Variant:
    """``LAW[+OPTION...]`` -> :class:`Variant`; UsageError naming what is wrong."""
    problem = _variant_problem(name)
    if problem:
        raise UsageError(f"--variants: {problem}")
    law, *options = name.split("+")
    return Variant(name, law, tuple(options))


def parse_variants(names: Sequence[str]) -> tuple[str, ...]:
    """Check every name (UsageError naming every one that is not a variant, and duplicates);
    returns them in the order given."""
    problems = [p for p in (_variant_problem(n) for n in names) if p]
    duplicates = sorted({n for n in names if list(names).count(n) > 1})
    if duplicates:
        problems.append("given twice: " + ", ".join(duplicates))
    if problems:
        raise UsageError(f"--variants: {len(problems)} name{'s' if len(problems) > 1 else ''} "
                         "refused: " + "; ".join(problems))
    if not names:
        raise UsageError("--variants needs at least one LAW[+OPTION...]")
    return tuple(names)


def variants_markdown(controllers: Sequence[str]) -> str:
    """What each controller of the study is: its law and the overrides of its options."""
    body = []
    for name in controllers:
        v = parse_variant(name)
        parts = []
        for o in v.options:
            parts += [f"`{k}: {val}`" for k, val in VARIANT_OPTIONS[o][0].items()]
        body.append([name, v.law, ", ".join(parts) or "– (the paper's parameters)"])
    return md_table(("controller", "law", "controller overrides"), body, left=3)


# --------------------------------------------------------------------------------------------
# Draws
# --------------------------------------------------------------------------------------------

def _seed_sequence(seed: int, *key: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def draw_parameters(seed: int, index: int,
                    gait_files: Sequence[str] = (str(MOT_TRIAL),)) -> dict[str, dict[str, Any]]:
    """The scenario of draw ``index`` for ``seed``: {"plant": …, "reference": …, "sensor": …}
    with flat parameter names (:data:`DISTRIBUTIONS`). Pure function of its arguments."""
    rng = np.random.default_rng(_seed_sequence(seed, index))

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    plant = {
        "mass_scale": u(0.8, 1.2), "inertia_scale": u(0.8, 1.2), "com_scale": u(0.8, 1.2),
        "damping": [u(0.0, 2.0), u(0.0, 1.0)],
        "stiffness": [u(0.0, 10.0), u(0.0, 5.0)],
        "disturbance": "sin_t",
        "disturbance_amplitude": [u(2.5, 7.5), -u(2.5, 7.5)],
        "disturbance_omega": float(10.0 ** u(0.0, 3.0)),
        "initial_offset": [u(-0.05, 0.05), u(-0.05, 0.05)],
        "torque_limit": list(TORQUE_LIMIT),
    }
    sources = ["builtin", *gait_files]
    reference = {
        "gait.source": sources[int(rng.integers(len(sources)))],
        "gait.cadence_scale": u(0.7, 1.3),
        "gait.rom_scale": u(0.5, 1.0),
        "gait.phase": u(0.0, 1.0),
    }
    sensor = {
        "position_noise": u(0.0, 2e-4),
        "velocity_noise": u(0.0, 0.02),
        "encoder_bits": int(rng.integers(13, 18)),
        "delay": int(rng.random() < 0.5),
    }
    return {"plant": plant, "reference": reference, "sensor": sensor}


def sensor_config(params: Mapping[str, Any]) -> SensorConfig:
    """The measurement model of a draw's ``sensor`` part (encoder_bits 0 = no quantisation)."""
    bits = int(params.get("encoder_bits", 0))
    return SensorConfig(position_noise=float(params.get("position_noise", 0.0)),
                        velocity_noise=float(params.get("velocity_noise", 0.0)),
                        resolution=encoder_resolution(bits) if bits else 0.0,
                        delay=int(params.get("delay", 0)))


# --------------------------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Study:
    """Everything a worker needs (picklable): seed, draws, duration, the fixed overrides and
    the controllers (variant names, :func:`parse_variant`)."""

    seed: int
    n: int
    duration: float = 3.0
    fixed: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    gait_files: tuple[str, ...] = (str(MOT_TRIAL),)
    controllers: tuple[str, ...] = CONTROLLERS

    def draw(self, index: int) -> dict[str, dict[str, Any]]:
        """Draw ``index`` with the fixed (-p) values applied over it."""
        params = draw_parameters(self.seed, index, self.gait_files)
        params["controller"] = {}
        for part, values in self.fixed.items():
            params.setdefault(part, {}).update(values)
        return params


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
                          noise_seed=_seed_sequence(study.seed, index, 1), label=name)
            done[key] = row
        rows.append({"draw": index, **row})
    return rows


@dataclass(frozen=True)
class SweepPoint:
    parameter: str          # SWEEP key, or "" for a baseline run
    value: float
    case: str
    controller: str = "afoftsmc"


def run_sweep_point(task: tuple[SweepPoint, float, Mapping[str, Any]]) -> dict[str, Any]:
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
    points = [SweepPoint("", math.nan, case, c) for case in cases for c in ("csmc", "ftsmc")]
    points += [SweepPoint(key, float(v), case) for key, (_, values, _, _) in SWEEP.items()
               for v in values for case in cases]
    return points


# --------------------------------------------------------------------------------------------
# Parallel execution with a progress bar
# --------------------------------------------------------------------------------------------

class Progress:
    """A one-line progress bar on a terminal (nothing otherwise)."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self._last = -1.0

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if done < self.total and now - self._last < 0.2:
            return
        self._last = now
        elapsed = now - self.t0
        frac = done / self.total if self.total else 1.0
        width = 30
        bar = "#" * int(round(width * frac)) + "-" * (width - int(round(width * frac)))
        eta = elapsed / done * (self.total - done) if done else math.nan
        eta_text = f", ETA {_duration(eta)}" if done and done < self.total else ""
        self.stream.write(f"\r  {self.label} [{bar}] {done}/{self.total}, "
                          f"{_duration(elapsed)}{eta_text}   ")
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def parallel_map(func: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
                 progress: Progress | None = None) -> list[Any]:
    """``[func(t) for t in tasks]``, on ``workers`` processes (in this one if 1), in task order."""
    results: list[Any] = [None] * len(tasks)
    if workers <= 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            results[i] = func(task)
            if progress:
                progress.update(i + 1)
        return results
    with multiprocessing.get_context().Pool(min(workers, len(tasks)), _quiet_worker) as pool:
        done = 0
        for i, value in pool.imap_unordered(_indexed, [(func, i, t) for i, t in enumerate(tasks)]):
            results[i] = value
            done += 1
            if progress:
                progress.update(done)
    return results


def _quiet_worker() -> None:
    """Workers leave Ctrl-C to the parent, which stops the pool (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _indexed(item: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    func, i, task = item
    return i, func(task)


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------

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


def draw_row(index: int, params: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """A draw as one flat CSV row (part.name columns, per-joint lists split _hip/_knee)."""
    row: dict[str, Any] = {"draw": index}
    for part in ("plant", "reference", "sensor", "controller"):
        for name, value in params.get(part, {}).items():
            if isinstance(value, (list, tuple)):
                for joint, x in zip(JOINTS, value):
                    row[f"{part}.{name}_{joint}"] = x
            elif name == "gait.source" and value != "builtin":
                row[f"{part}.{name}"] = Path(str(value)).name
            else:
                row[f"{part}.{name}"] = value
    return row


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


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------

def _num(x: float, digits: int = 4) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if not math.isfinite(x):
        return "∞" if x > 0 else ("−∞" if x < 0 else "nan")
    if x == 0:
        return "0"
    mag = abs(x)
    if 1e-3 <= mag < 1e5:
        decimals = max(0, digits - 1 - int(math.floor(math.log10(mag))))
        return f"{x:.{decimals}f}"
    return f"{x:.{digits - 1}e}"


def _count(x: float) -> str:
    """A step count or a median of counts (a half when the median falls between two)."""
    if not math.isfinite(x):
        return _num(x)
    return str(int(x)) if float(x).is_integer() else f"{x:.1f}"


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.0f} %"


def md_table(header: Sequence[str], body: Sequence[Sequence[str]], left: int = 2) -> str:
    """An aligned Markdown table, the first ``left`` columns left-aligned, the rest right."""
    rows = [list(header), *[list(r) for r in body]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(c.ljust(w) if i < left else c.rjust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths))) + " |"

    rule = "|" + "|".join(("-" * (w + 2)) if i < left else ("-" * (w + 1) + ":")
                          for i, w in enumerate(widths)) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in body)])


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, lineterminator="\n")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def accounting_table(rows: Sequence[Mapping[str, Any]], n: int,
                     controllers: Sequence[str] = CONTROLLERS) -> str:
    """Runs per status and controller (they add up to the draws), and how much saturation."""
    counts = status_counts(rows, controllers)
    body = []
    for c in controllers:
        sat = [column(rows, c, f"saturated_steps_{j}") for j in JOINTS]
        guard = column(rows, c, "guard_steps")
        body.append([c, *(str(counts[c][s]) for s in STATUSES), str(sum(counts[c].values())),
                     str(n), *(f"{_count(quantile(x, 0.5))} / {_count(float(np.max(x)) if x.size else math.nan)}"
                               for x in sat),
                     _count(quantile(guard, 0.5))])
    return md_table(("controller", *STATUSES, "total", "draws",
                     "saturated steps hip (median / max)", "knee (median / max)",
                     "safety-filter guard steps (median)"), body, left=1)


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


def glance_table(lines: Sequence[Mapping[str, Any]]) -> str:
    """:func:`glance_rows` as Markdown (ratios as ×, when there is a reference)."""
    ratios = any(k.endswith(f"_vs_{GLANCE_REFERENCE}") for line in lines for k in line)
    header = ["controller", "ok", "saturated", "diverged"]
    labels = {"rmse_late": "late RMSE", "rms_torque": "RMS torque", "chattering": "chattering"}
    for m in ("rmse_late", "rms_torque", "chattering"):
        header += [f"{labels[m]} hip", "knee"]
        if ratios:
            header += [f"× {GLANCE_REFERENCE.upper()} hip", "knee"]
    body = []
    for line in lines:
        cells = [line["controller"], *(str(line[s]) for s in STATUSES)]
        for m in ("rmse_late", "rms_torque", "chattering"):
            cells += [_num(line[f"median_{m}_{j}"]) for j in JOINTS]
            if ratios:
                cells += [_ratio(line.get(f"{m}_{j}_vs_{GLANCE_REFERENCE}", math.nan))
                          for j in JOINTS]
        body.append(cells)
    return md_table(header, body, left=1)


def _ratio(x: float) -> str:
    if not math.isfinite(x):
        return "∞" if x == math.inf else "–"
    return f"{x:.2f}" if x < 10 else f"{x:.3g}"


def summary_table(summary: Sequence[Mapping[str, Any]],
                  metrics: Sequence[str] = REPORT_METRICS) -> str:
    index = {(s["controller"], s["joint"], s["metric"]): s for s in summary}
    controllers = list(dict.fromkeys(s["controller"] for s in summary))
    header = ["controller", "joint"]
    for m in metrics:
        header += [f"{METRIC_LABELS[m]} median", "p95"]
    body = []
    for c in controllers:
        for j, joint in enumerate(JOINTS):
            cells = [c if j == 0 else "", joint]
            for m in metrics:
                s = index[(c, joint, m)]
                cells += [_num(s["median"]), _num(s["p95"])]
            body.append(cells)
    return md_table(header, body)


def win_table(wins: Mapping[tuple[str, str, str], float],
              controllers: Sequence[str] = CONTROLLERS) -> str:
    header = ["A (row) beats B (column)", "joint", *controllers]
    body = []
    for a in controllers:
        for j, joint in enumerate(JOINTS):
            body.append([a if j == 0 else "", joint,
                         *("–" if a == b else _pct(wins[(joint, a, b)]) for b in controllers)])
    return md_table(header, body)


def factors_markdown(table: Sequence[Mapping[str, Any]], joint: str,
                     controllers: Sequence[str] = CONTROLLERS) -> str:
    first = controllers[0]
    header = ["factor", "bin", "draws", *(f"median RMSE {c}" for c in controllers),
              *(f"{first} beats {c}" for c in controllers[1:]),
              *(f"median chattering {c}" for c in controllers[:2]),
              f"median saturated steps {first}"]
    body = []
    last = None
    for e in table:
        if e["joint"] != joint:
            continue
        cells = [e["factor"] if e["factor"] != last else "", e["bin"], str(e["draws"])]
        last = e["factor"]
        cells += [_num(e[f"median_rmse_{c}"]) for c in controllers]
        cells += [_pct(e[f"win_{first}_vs_{c}"]) for c in controllers[1:]]
        cells += [_num(e[f"median_chattering_{c}"]) for c in controllers[:2]]
        cells += [_count(e[f"median_saturated_steps_{first}"])]
        body.append(cells)
    return md_table(header, body)


def _value_text(key: str, value: float) -> str:
    _, _, paper, _ = SWEEP[key]
    text = str(int(value)) if key == "L" else _num(float(value), 3)
    if float(value) == float(paper):
        text += " (our default)" if key == "L" else " (paper)"
    return text


def sweep_markdown(rows: Sequence[Mapping[str, Any]], cases: Sequence[str] = CASES) -> str:
    """One table per swept parameter: AFOFTSMC RMSE hip/knee per case, the paper's value
    marked, then the baselines' RMSE on the same cases."""
    parts = []
    header = ["value", *(f"{case} {joint}" for case in cases for joint in JOINTS)]
    for key, (name, values, _, _) in SWEEP.items():
        body = []
        for v in values:
            cells = [_value_text(key, v)]
            for case in cases:
                r = _sweep_row(rows, key, v, case)
                cells += [_sweep_cell(r, joint) for joint in JOINTS]
            body.append(cells)
        for c in ("csmc", "ftsmc"):
            cells = [f"{c.upper()} (reference)"]
            for case in cases:
                r = next((x for x in rows if x["parameter"] == "baseline" and x["case"] == case
                          and x["controller"] == c), None)
                cells += [_sweep_cell(r, joint) for joint in JOINTS]
            body.append(cells)
        parts.append(f"**{SWEEP_SYMBOLS[key]}** (`{name}`), AFOFTSMC RMSE [rad]:\n\n"
                     + md_table(header, body, left=1))
    return "\n\n".join(parts)


def _sweep_row(rows, key, value, case):
    return next((x for x in rows if x["parameter"] == key and x["case"] == case
                 and float(x["value"]) == float(value)), None)


def _sweep_cell(row, joint: str) -> str:
    if row is None:
        return "–"
    text = _num(float(row[f"rmse_{joint}"]))
    if row["status"] == "diverged":
        text += " (div.)"
    elif row["status"] == "saturated":
        text += " (sat.)"
    return text


def _agg_figure(rows: int, cols: int, size: tuple[float, float]) -> tuple[Any, np.ndarray]:
    """A figure on its own Agg canvas, with a rows x cols grid of axes: no pyplot, so the
    caller's matplotlib backend and figure list are left alone."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, squeeze=False)


def boxplot_figure(rows: Sequence[Mapping[str, Any]], path: Path,
                   controllers: Sequence[str] = CONTROLLERS) -> None:
    """Box plots (log axis) of RMSE, MTE, RMS torque and chattering per joint and controller;
    runs with a non-finite value are left out of the box and counted under it. More than three
    controllers (variants): one row per metric, hip and knee side by side, names on the
    bottom row."""

    many = len(controllers) > 3
    if many:
        fig, grid = _agg_figure(len(REPORT_METRICS), len(JOINTS),
                                (max(9.0, 0.55 * len(controllers) * len(JOINTS) + 1.5),
                                 2.1 * len(REPORT_METRICS) + 1.6))
        axes = [[grid[m][j] for m in range(len(REPORT_METRICS))] for j in range(len(JOINTS))]
    else:
        fig, grid = _agg_figure(len(JOINTS), len(REPORT_METRICS), (13, 5.2))
        axes = [list(r) for r in grid]
    for j, joint in enumerate(JOINTS):
        for m, metric in enumerate(REPORT_METRICS):
            ax = axes[j][m]
            data, labels = [], []
            for c in controllers:
                x = column(rows, c, f"{metric}_{joint}")
                finite = x[np.isfinite(x) & (x > 0)]
                data.append(finite if finite.size else np.array([np.nan]))
                lost = x.size - finite.size
                if many:
                    labels.append(c + (f" ({lost} ∞)" if lost else ""))
                else:
                    labels.append(c.upper() + (f"\n({lost} ∞)" if lost else ""))
            ax.boxplot(data, whis=(5, 95), showfliers=True, widths=0.6,
                       flierprops={"markersize": 2, "alpha": 0.5})
            if many:
                last = m == len(REPORT_METRICS) - 1
                ax.set_xticks(range(1, len(controllers) + 1),
                              labels if last else [""] * len(labels), fontsize=8,
                              rotation=55 if last else 0, ha="right", rotation_mode="anchor")
                ax.set_title(f"{METRIC_LABELS[metric]}, {joint}", fontsize=9)
            else:
                ax.set_xticks(range(1, len(controllers) + 1), labels, fontsize=8)
                if j == 0:
                    ax.set_title(METRIC_LABELS[metric], fontsize=9)
                if m == 0:
                    ax.set_ylabel(joint, fontsize=9)
            ax.set_yscale("log")
            ax.tick_params(axis="y", labelsize=8)
            ax.grid(True, axis="y", which="major", alpha=0.3)
    fig.suptitle(f"Monte Carlo, {len({r['draw'] for r in rows})} draws (whiskers p5–p95)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=72)


def sweep_figure(rows: Sequence[Mapping[str, Any]], path: Path,
                 cases: Sequence[str] = CASES) -> None:
    """AFOFTSMC RMSE against each swept parameter; the paper's value dashed, CSMC's RMSE on
    the same case and joint dotted."""

    colors = {case: f"C{i}" for i, case in enumerate(cases)}
    styles = {"hip": "-", "knee": "--"}
    fig, axes = _agg_figure(2, 3, (11, 6.2))
    for ax, (key, (name, values, paper, log)) in zip(axes.flat, SWEEP.items()):
        for case in cases:
            for joint in JOINTS:
                ys, xs, div = [], [], []
                for v in values:
                    r = _sweep_row(rows, key, v, case)
                    if r is None:
                        continue
                    y = float(r[f"rmse_{joint}"])
                    xs.append(float(v))
                    ys.append(y if math.isfinite(y) else np.nan)
                    if r["status"] == "diverged":
                        div.append((float(v), y))
                ax.plot(xs, ys, styles[joint], color=colors[case], marker="o", markersize=3,
                        label=f"{case} {joint}")
                for v, y in div:
                    if math.isfinite(y):
                        ax.plot([v], [y], "x", color="k", markersize=6)
            base = next((x for x in rows if x["parameter"] == "baseline" and x["case"] == case
                         and x["controller"] == "csmc"), None)
            if base is not None and math.isfinite(float(base["rmse_knee"])):
                ax.axhline(float(base["rmse_knee"]), color=colors[case], linestyle=":",
                           linewidth=1)
        ax.axvline(paper, color="0.4", linestyle="--", linewidth=1)
        if log:
            ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{SWEEP_SYMBOLS[key]} ({name})" + (" — dashed: our default" if key == "L"
                                                         else " — dashed: paper"), fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(True, which="major", alpha=0.3)
    axes[0][0].set_ylabel("AFOFTSMC RMSE [rad]", fontsize=9)
    axes[1][0].set_ylabel("AFOFTSMC RMSE [rad]", fontsize=9)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=6, fontsize=8, frameon=False)
    fig.suptitle("One-at-a-time sweep of AFOFTSMC (dotted: CSMC knee RMSE on the same case; "
                 "x: diverged)", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=72)


def distributions_markdown(study: Study) -> str:
    body = [(part, name, text) for part, name, text in DISTRIBUTIONS]
    text = md_table(("part", "parameters", "distribution"), body, left=3)
    if study.fixed:
        fixed = ", ".join(f"`{part}:{k}={v}`" for part, vals in study.fixed.items()
                          for k, v in vals.items())
        text += f"\n\nFixed for every draw (`-p`, applied after the draw): {fixed}."
    return text


@dataclass
class StudyResult:
    study: Study
    draws: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    sweep: list[dict[str, Any]]
    mc_wall: float
    sweep_wall: float
    workers: int

    @property
    def counts(self) -> dict[str, dict[str, int]]:
        return status_counts(self.rows, self.study.controllers)

    @property
    def summary(self) -> list[dict[str, Any]]:
        return summarize(self.rows, self.study.controllers)

    @property
    def wins(self) -> dict[tuple[str, str, str], float]:
        return win_rates(self.rows, "rmse", self.study.controllers)

    @property
    def factors(self) -> list[dict[str, Any]]:
        return factor_table(self.draws, self.rows, self.study.controllers)


def run_study(study: Study, workers: int, sweep: bool = True,
              progress_stream: TextIO | None = None,
              show_progress: bool | None = None) -> StudyResult:
    """Run every draw (and the sweep) on ``workers`` processes."""
    stream = progress_stream or sys.stderr
    tasks = [(study, i) for i in range(study.n)]
    t0 = time.perf_counter()
    per_draw = parallel_map(run_draw, tasks, workers,
                            Progress(len(tasks), "monte carlo draws", stream, show_progress))
    mc_wall = time.perf_counter() - t0
    rows = [r for group in per_draw for r in group]
    draws = [draw_row(i, study.draw(i)) for i in range(study.n)]
    sweep_rows: list[dict[str, Any]] = []
    sweep_wall = 0.0
    if sweep:
        points = sweep_points()
        ctrl = dict(study.fixed.get("controller", {}))
        t1 = time.perf_counter()
        sweep_rows = parallel_map(run_sweep_point, [(p, study.duration, ctrl) for p in points],
                                  workers, Progress(len(points), "sensitivity sweep", stream,
                                                    show_progress))
        sweep_wall = time.perf_counter() - t1
    return StudyResult(study, draws, rows, sweep_rows, mc_wall, sweep_wall, workers)


def _without_wall(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall"} for r in rows]


def write_outputs(result: StudyResult, out: Path, command: str, figures: bool = True) -> Path:
    """report.md, the CSVs and the figures under ``out``; returns the report's path."""
    out.mkdir(parents=True, exist_ok=True)
    study = result.study
    write_csv(out / "draws.csv", result.draws)
    write_csv(out / "runs.csv", _without_wall(result.rows))
    write_csv(out / "summary.csv", result.summary)
    write_csv(out / "win_rates.csv", [{"metric": "rmse", "joint": j, "a": a, "b": b, "share": w}
                                      for (j, a, b), w in result.wins.items()])
    factors = result.factors
    write_csv(out / "factors.csv", factors)
    glance = glance_rows(result.rows, study.controllers)
    write_csv(out / "variants.csv", glance)
    if result.sweep:
        write_csv(out / "sweep.csv", _without_wall(result.sweep))
    if figures:
        boxplot_figure(result.rows, out / "fig_mc_boxplots.png", study.controllers)
        if result.sweep:
            sweep_figure(result.sweep, out / "fig_sweep.png")
    n_runs = len(result.rows)
    walls = [float(r["wall"]) for r in result.rows]
    lines = [
        "# Monte-Carlo robustness study (offline loop)",
        "",
        f"Command: `{command}`",
        "",
        f"Seed {study.seed}, {study.n} draws × {len(study.controllers)} controllers = {n_runs} "
        f"runs of {study.duration:g} s ({int(round(study.duration / 0.001))} steps at T = 1 ms) "
        f"on {result.workers} worker process{'es' if result.workers != 1 else ''}: "
        f"{result.mc_wall:.1f} s wall (a run takes {np.mean(walls):.2f} s on average in its worker); "
        + (f"sweep {len(result.sweep)} runs, {result.sweep_wall:.1f} s wall. "
           if result.sweep else "no sweep. ")
        + f"Written {datetime.now().isoformat(timespec='seconds')}.",
        "",
        "## What each draw samples",
        "",
        distributions_markdown(study),
        "",
        *(["## Controllers (--variants)", "", variants_markdown(study.controllers), "",
           f"`{FOLLOW_DELAY}`: `delay_steps` = the draw's sensor delay, no compensation in a "
           "draw without delay. Every law answers the reference at the delayed measurement's "
           "time + its lead, as the controller node does (state stamp + lead).",
           ""] if tuple(study.controllers) != CONTROLLERS else []),
        ("Every draw runs all three controllers" if tuple(study.controllers) == CONTROLLERS
         else f"Every draw runs all {len(study.controllers)} controllers")
        + " on the same plant, gait, disturbance and "
        "sensor-noise sequence. Status: `diverged` = non-finite, a hard stop reached, |e| > "
        f"{DIVERGENCE_ERROR:g} rad or the loop stopped; else `saturated` = a torque limit "
        "clipped the command at least once; else `ok`. Every run counts in every statistic "
        "below (a non-finite metric as +∞).",
        "",
        "## Accounting",
        "",
        accounting_table(result.rows, study.n, study.controllers),
        "",
        "## At a glance (medians over all draws"
        + (f"; × {GLANCE_REFERENCE.upper()}: ratio of the medians)"
           if GLANCE_REFERENCE in study.controllers else ")"),
        "",
        glance_table(glance),
        "",
        "## Distributions over all draws (median, p95)",
        "",
        summary_table(result.summary),
        "",
        "## Pairwise win rate (share of draws where A has the lower RMSE than B)",
        "",
        win_table(result.wins, study.controllers),
        "",
        "## Where: by factor (draws split into bins of one sampled parameter)",
        "",
        *(f"**{joint}**\n\n" + factors_markdown(factors, joint, study.controllers) + "\n"
          for joint in JOINTS),
    ]
    if figures:
        lines += ["![box plots](fig_mc_boxplots.png)", ""]
    if result.sweep:
        lines += ["## Sensitivity of AFOFTSMC (one at a time, the three standard cases, "
                  f"{study.duration:g} s, no sensor model)", "",
                  sweep_markdown(result.sweep), ""]
        if figures:
            lines += ["![sweep](fig_sweep.png)", ""]
    diverged = [r for r in result.rows if r["status"] == "diverged"]
    if diverged:
        lines += ["## Diverged runs", "",
                  md_table(("draw", "controller", "reason"),
                           [(str(r["draw"]), r["controller"], r["reason"]) for r in diverged]),
                  ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Monte-Carlo robustness study of AFOFTSMC, CSMC and "
                "FTSMC on the offline loop (no ROS processes), plus a sensitivity sweep.",
                formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog="variant options (--variants LAW+OPTION+...):\n" + "\n".join(
                    f"  +{o:<9} {text.replace('`', '')}"
                    + (f" ({', '.join(laws)} only)" if laws else "")
                    for o, (_, laws, text) in VARIANT_OPTIONS.items()))
    p.add_argument("--monte-carlo", type=int, required=True, metavar="N", help="number of draws")
    p.add_argument("--seed", type=int, required=True, metavar="S", help="seed (>= 0)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="W",
                   help="worker processes (default: all cores)")
    p.add_argument("--output", type=Path, metavar="DIR",
                   help="output directory (default bags/monte_carlo_<timestamp>)")
    p.add_argument("--duration", type=float, default=3.0, metavar="S",
                   help="simulated seconds per run (default 3, the paper's)")
    p.add_argument("--gait", nargs="+", metavar="FILE",
                   help="user gait trials (.mot/.sto/.csv) drawn beside the builtin gait "
                        "(default: the shipped subject01_walk1_ik.mot)")
    p.add_argument("-p", "--param", action="append", default=[], metavar="PART:NAME=VALUE",
                   help="fix a value in every draw, PART = controller | plant | reference | sensor")
    p.add_argument("--variants", nargs="+", metavar="NAME",
                   help="the controllers to run: LAW[+OPTION...], LAW one of "
                        + ", ".join(CONTROLLER_TYPES) + ", OPTION one of "
                        + ", ".join(VARIANT_OPTIONS) + " (default: "
                        + " ".join(CONTROLLERS) + "), e.g. afoftsmc csmc afoftsmc+predict")
    p.add_argument("--no-sweep", action="store_true", help="skip the sensitivity sweep")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    return p


def parse_fixed(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """-p values: controller/plant/reference as in exo_offline, sensor:NAME=number."""
    fixed: dict[str, dict[str, Any]] = {}
    for text in items:
        part, sep, rest = text.partition(":")
        name = rest.partition("=")[0].removesuffix(":").strip()
        if part == "controller" and name == "controller_type":
            raise UsageError(f"-p {text!r}: the study runs every controller")
        if part == "sensor":
            raw = rest.partition("=")[2]
            if "=" not in rest or name not in SENSOR_PARAMS:
                raise UsageError(f"-p {text!r}: expected sensor:NAME=VALUE with NAME one of "
                                 + ", ".join(SENSOR_PARAMS))
            try:
                value = float(raw)
            except ValueError:
                raise UsageError(f"-p {text!r}: the value must be a number") from None
            if name in ("encoder_bits", "delay"):
                if not value.is_integer() or value < 0:
                    raise UsageError(f"-p {text!r}: {name} must be a whole number >= 0")
                value = int(value)
            fixed.setdefault("sensor", {})[name] = value
            continue
        if sep and part not in PARTS:
            raise UsageError(f"-p {text!r}: unknown part {part!r} (one of {', '.join(PARTS)})")
        part, name, value = parse_override(text)
        fixed.setdefault(part, {})[name] = value
    if "sensor" in fixed:
        try:
            sensor_config(fixed["sensor"])
        except ExoError as exc:
            raise UsageError(f"-p sensor: {exc}") from None
    return fixed


def _check(study: Study) -> None:
    """Fail before any work if a value, file or gait cannot be used (ParameterError etc.),
    or a variant sets a parameter that ``-p controller:`` fixes too."""
    fixed_controller = set(study.fixed.get("controller", {}))
    for name in study.controllers:
        variant = parse_variant(name)
        clash = sorted(fixed_controller & set(variant.parameters))
        if clash:
            raise UsageError(f"--variants {name} sets {', '.join(clash)}, which -p controller: "
                             "fixes too: drop one of them")
        params = study.draw(0)
        # a delay-following option is checked with a delay, even if draw 0 has none
        sensor = {**params["sensor"], "delay": max(1, int(params["sensor"].get("delay", 0)))}
        controller = {**params["controller"], **variant.overrides({**params, "sensor": sensor})}
        load_scenario(variant.law, "nominal", duration=study.duration,
                      overrides={"controller": controller, "plant": params.get("plant", {}),
                                 "reference": params.get("reference", {})})
    sensor_config(study.draw(0)["sensor"])
    fixed_source = study.fixed.get("reference", {}).get("gait.source")
    for source in [fixed_source] if fixed_source else study.gait_files:
        GaitReference(GaitConfig(source=str(source)))


def main(argv: Sequence[str] | None = None, out: TextIO | None = None,
         progress: bool | None = None) -> int:
    """Entry point (``exo_experiment --monte-carlo ...``); returns the exit status."""
    out = out or sys.stdout
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        if args.monte_carlo < 1:
            raise UsageError(f"--monte-carlo N needs N >= 1 draws (got {args.monte_carlo})")
        if args.seed < 0:
            raise UsageError(f"--seed must be >= 0 (got {args.seed})")
        if args.workers < 1:
            raise UsageError(f"--workers must be >= 1 (got {args.workers})")
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration must be a number of seconds > 0 (got {args.duration})")
        gait_files = tuple(str(Path(g).resolve()) for g in (args.gait or [str(MOT_TRIAL)]))
        for g in gait_files:
            if not Path(g).is_file():
                raise UsageError(f"--gait {g}: no such file")
        output = args.output or Path("bags") / datetime.now().strftime("monte_carlo_%Y%m%d-%H%M%S")
        if (output / "report.md").exists():
            raise UsageError(f"{output} holds a report already: choose another --output")
        controllers = CONTROLLERS if args.variants is None else parse_variants(args.variants)
        study = Study(seed=args.seed, n=args.monte_carlo, duration=args.duration,
                      fixed=parse_fixed(args.param), gait_files=gait_files,
                      controllers=controllers)
        _check(study)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except ExoError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    workers = min(args.workers, args.monte_carlo) if args.no_sweep else args.workers
    command = "exo_experiment " + " ".join(argv)
    print(f"{PROG}: {study.n} draws × {len(study.controllers)} controllers, seed {study.seed}, "
          f"{study.duration:g} s each, {workers} worker(s) -> {output}", file=out, flush=True)
    try:
        result = run_study(study, workers, sweep=not args.no_sweep, show_progress=progress)
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return 130
    report = write_outputs(result, output, command, figures=not args.no_figures)
    print(file=out)
    print(accounting_table(result.rows, study.n, study.controllers), file=out)
    print(file=out)
    print(summary_table(result.summary, ("rmse",)), file=out)
    print(file=out)
    print(f"{PROG}: draws {result.mc_wall:.1f} s wall"
          + (f", sweep {result.sweep_wall:.1f} s" if result.sweep else "")
          + f"; report {report}", file=out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
