"""The Monte-Carlo study's definition and its draws: what a draw samples, and how.

Each draw is one randomised scenario (:func:`draw_parameters`); every controller of the study
runs on the same draw, with the same sensor-noise sequence (common random numbers), so a
pairwise comparison sees the same plant, gait, disturbance and noise.

A draw depends only on (seed, its index): numpy ``SeedSequence(seed, spawn_key=(index,))``
for the scenario and ``spawn_key=(index, 1)`` for the noise (:func:`seed_sequence`), so the
results do not depend on the worker count or on the order in which workers finish.

What a draw samples (every value is an ordinary parameter of the nodes' tables, applied as an
override on the ``nominal`` case, plus the measurement model of :mod:`exo_afoftsmc.control.sensor`):
see :data:`DISTRIBUTIONS`. :attr:`Study.fixed` (``-p PART:NAME=VALUE``, PART one of
:data:`PARTS`) fixes a value for every draw, after the draw (e.g. ``sensor:delay=0`` removes
the delay, ``sensor:delay=2`` gives every draw two periods of it,
``plant:torque_limit=[.inf,.inf]`` removes the actuator limit; the controllers' own
``torque_limit`` is .inf in the paper configs, so that leaves no limit at all).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from exo_afoftsmc.base.errors import ExoError
from exo_afoftsmc.control.sensor import SensorConfig, encoder_resolution
from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_reference.gait import DATA_DIR

CONTROLLERS: tuple[str, ...] = tuple(CONTROLLER_TYPES)
JOINTS = ("hip", "knee")
#: The parameters of a draw's ``sensor`` part (:func:`sensor_config`).
SENSOR_PARAMS = ("position_noise", "velocity_noise", "encoder_bits", "delay")
#: The parts of a draw (:meth:`Study.draw`), each a table of overrides.
PARTS = ("controller", "plant", "reference", "sensor")

#: The user trial shipped with the package, drawn as a user gait file when no --gait is given.
MOT_TRIAL = DATA_DIR / "subject01_walk1_ik.mot"
#: Actuator limit of the plant in every draw [N·m]: the paper gives none; these are the
#: safety filter's default limits (exo_afoftsmc.control.safety.SafetyConfig). ``-p plant:torque_limit``.
TORQUE_LIMIT = (120.0, 80.0)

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


class UsageError(ExoError):
    """A command-line argument of the study cannot be used."""


def seed_sequence(seed: int, *key: int) -> np.random.SeedSequence:
    """The seed of a draw's random stream: ``(index,)`` its scenario, ``(index, 1)`` its noise."""
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def draw_parameters(seed: int, index: int,
                    gait_files: Sequence[str] = (str(MOT_TRIAL),)) -> dict[str, dict[str, Any]]:
    """The scenario of draw ``index`` for ``seed``: {"plant": …, "reference": …, "sensor": …}
    with flat parameter names (:data:`DISTRIBUTIONS`). Pure function of its arguments."""
    rng = np.random.default_rng(seed_sequence(seed, index))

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
