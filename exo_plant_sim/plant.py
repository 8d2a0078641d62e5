"""The simulated "true" plant: RK4 integration of eq (3)-(4) held over each period T."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from exo_afoftsmc import validation as v
from exo_afoftsmc.errors import InputError, SimulationError
from exo_plant_sim.disturbance import Disturbance, DisturbanceConfig
from exo_plant_sim.dynamics import LegDynamics, LegParams


@dataclass(frozen=True)
class PlantConfig:
    """Plant parameters. ``torque_limit`` saturates the commanded torque (N·m, per joint,
    inf = none); ``joint_lower``/``joint_upper`` are hard stops (rad): a joint that reaches one
    stops there (its velocity into the stop is zeroed)."""

    params: LegParams = field(default_factory=LegParams)
    dt: float = 0.001
    substeps: int = 10
    torque_limit: tuple[float, float] = (math.inf, math.inf)
    joint_lower: tuple[float, float] = (-0.70, -0.10)
    joint_upper: tuple[float, float] = (2.10, 2.40)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)

    def __post_init__(self) -> None:
        v.positive("dt", self.dt)
        v.positive_int("substeps", self.substeps)
        lim = np.asarray(self.torque_limit, dtype=float)
        if lim.shape != (2,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise v.ParameterError("torque_limit", "2 numbers > 0 (inf = no limit)",
                                   self.torque_limit)
        lo = v.per_joint("joint_lower", self.joint_lower)
        hi = v.per_joint("joint_upper", self.joint_upper)
        if np.any(lo >= hi):
            raise v.ParameterError("joint_lower", "joint_lower < joint_upper for each joint",
                                   (self.joint_lower, self.joint_upper))


class Plant:
    """``x = plant.step(u)``: saturate u, add τ_d(k), integrate one period, apply hard stops."""

    def __init__(self, config: PlantConfig = PlantConfig(),
                 x0: np.ndarray | None = None) -> None:
        self.config = config
        self.dyn = LegDynamics(config.params)
        self.disturbance = Disturbance(config.disturbance)
        self._limit = np.asarray(config.torque_limit, dtype=float)
        self._lo = np.asarray(config.joint_lower, dtype=float)
        self._hi = np.asarray(config.joint_upper, dtype=float)
        self.saturation_count = np.zeros(2, dtype=int)
        self.limit_count = np.zeros(2, dtype=int)
        self.reset(np.zeros(4) if x0 is None else x0)

    def reset(self, x0: np.ndarray) -> None:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise v.ParameterError("initial_state", "4 finite numbers [q1, q2, dq1, dq2]",
                                   x0.tolist())
        self.x = x0.copy()
        self.k = 0
        self.applied = np.zeros(2)
        self.last_disturbance = np.zeros(2)

    @property
    def t(self) -> float:
        return self.k * self.config.dt

    def saturate(self, u: np.ndarray) -> np.ndarray:
        clipped = np.clip(u, -self._limit, self._limit)
        self.saturation_count += clipped != u
        return clipped

    def step(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise InputError("plant", f"torque must be 2 finite numbers, got {u.tolist()}")
        self.applied = self.saturate(u)
        self.last_disturbance = self.disturbance.at(self.k, self.t)
        try:
            x = self.dyn.rk4_step(self.x, self.applied + self.last_disturbance,
                                  self.config.dt, self.config.substeps)
        except (ValueError, OverflowError, ZeroDivisionError) as exc:
            raise SimulationError(f"simulation diverged at step {self.k} ({exc}; state "
                                  f"{self.x.tolist()}, torque {self.applied.tolist()})") from None
        if not np.all(np.isfinite(x)):
            raise SimulationError(f"simulation diverged at step {self.k} (state {x.tolist()} "
                                  f"after torque {self.applied.tolist()})")
        self.x = self._hard_stops(x)
        self.k += 1
        return self.x

    def _hard_stops(self, x: np.ndarray) -> np.ndarray:
        q = x[:2]
        below, above = q < self._lo, q > self._hi
        if below.any() or above.any():
            hit = below | above
            self.limit_count += hit
            x[:2] = np.clip(q, self._lo, self._hi)
            outward = (below & (x[2:] < 0)) | (above & (x[2:] > 0))
            x[2:][outward] = 0.0
        return x
