"""The simulated "true" plant: RK4 integration of eq (3)-(4) held over each period T."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.dynamics import LegDynamics, LegParams
from exo_afoftsmc.base.errors import InputError, SimulationError
from exo_plant_sim.disturbance import Disturbance, DisturbanceConfig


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
        check_limits(self.torque_limit, self.joint_lower, self.joint_upper)


def check_limits(torque_limit, joint_lower, joint_upper) -> None:
    """The actuator and joint-stop parameters every plant backend takes."""
    lim = np.asarray(torque_limit, dtype=float)
    if lim.shape != (2,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
        raise v.ParameterError("torque_limit", "2 numbers > 0 (inf = no limit)", torque_limit)
    lo = v.per_joint("joint_lower", joint_lower)
    hi = v.per_joint("joint_upper", joint_upper)
    if np.any(lo >= hi):
        raise v.ParameterError("joint_lower", "joint_lower < joint_upper for each joint",
                               (joint_lower, joint_upper))


class Limits:
    """Actuator saturation and hard joint stops, with their counters: the part of a plant that
    is the same whatever integrates the leg. Limits of one leg are (2,) (counters (2,)); of B
    legs (B, 2) (counters (B, 2)), each row applied to that leg's torque and state."""

    def __init__(self, torque_limit, joint_lower, joint_upper) -> None:
        self._limit = np.asarray(torque_limit, dtype=float)
        self._lo = np.asarray(joint_lower, dtype=float)
        self._hi = np.asarray(joint_upper, dtype=float)
        self.saturation_count = np.zeros(self._limit.shape, dtype=int)
        self.limit_count = np.zeros(self._limit.shape, dtype=int)

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """The torque the actuator applies; InputError for anything but 2 finite numbers."""
        return self.clip(check_torque(u))

    def clip(self, u: np.ndarray) -> np.ndarray:
        """``u`` (checked, finite) clipped to the torque limit, the clipped entries counted."""
        clipped = np.clip(u, -self._limit, self._limit)
        self.saturation_count += clipped != u
        return clipped

    def stop(self, x: np.ndarray) -> np.ndarray | None:
        """``x`` clipped at the stops (velocity into a stop zeroed), or None if inside them
        (for B legs: None if all are inside; a NaN state is inside, and not counted)."""
        q = x[..., :2]
        below, above = q < self._lo, q > self._hi
        if not (below.any() or above.any()):
            return None
        self.limit_count += below | above
        x = x.copy()
        x[..., :2] = np.clip(q, self._lo, self._hi)
        outward = (below & (x[..., 2:] < 0)) | (above & (x[..., 2:] > 0))
        x[..., 2:][outward] = 0.0
        return x


def check_torque(u) -> np.ndarray:
    """``u`` as 2 floats; InputError (naming the plant) unless they are 2 finite numbers."""
    u = np.asarray(u, dtype=float)
    if u.shape != (2,) or not np.all(np.isfinite(u)):
        raise InputError("plant", f"torque must be 2 finite numbers, got {u.tolist()}")
    return u


def integrate(dyn: LegDynamics, x: np.ndarray, applied: np.ndarray, tau: np.ndarray,
              config: PlantConfig, k: int) -> np.ndarray:
    """One period of RK4 from ``x`` with ``tau`` (the ``applied`` torque plus the disturbance)
    held; SimulationError naming step ``k``, the state and the torque if it leaves the floats."""
    try:
        x = dyn.rk4_step(x, tau, config.dt, config.substeps)
    except (ValueError, OverflowError, ZeroDivisionError) as exc:
        raise SimulationError(f"simulation diverged at step {k} ({exc}; state "
                              f"{x.tolist()}, torque {applied.tolist()})") from None
    if not np.all(np.isfinite(x)):
        raise SimulationError(f"simulation diverged at step {k} (state {x.tolist()} "
                              f"after torque {applied.tolist()})")
    return x


class PlantBase:
    """What every plant backend shares: step counter and time, the torque last applied and the
    disturbance last added, and the counters of its :class:`Limits`."""

    config: Any
    limits: Limits

    @property
    def t(self) -> float:
        return self.k * self.config.dt

    @property
    def saturation_count(self) -> np.ndarray:
        return self.limits.saturation_count

    @property
    def limit_count(self) -> np.ndarray:
        return self.limits.limit_count

    def _restart(self, x0: np.ndarray) -> np.ndarray:
        """Step 0 from ``x0``, refused by name unless it is 4 finite numbers; returns it."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise v.ParameterError("initial_state", "4 finite numbers [q1, q2, dq1, dq2]",
                                   x0.tolist())
        self.k = 0
        self.applied = np.zeros(2)
        self.last_disturbance = np.zeros(2)
        return x0


class Plant(PlantBase):
    """``x = plant.step(u)``: saturate u, add τ_d(k), integrate one period, apply hard stops."""

    def __init__(self, config: PlantConfig = PlantConfig(),
                 x0: np.ndarray | None = None) -> None:
        self.config = config
        self.dyn = LegDynamics(config.params)
        self.disturbance = Disturbance(config.disturbance)
        self.limits = Limits(config.torque_limit, config.joint_lower, config.joint_upper)
        self.reset(np.zeros(4) if x0 is None else x0)

    def reset(self, x0: np.ndarray) -> None:
        self.x = self._restart(x0).copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        self.applied = self.limits.saturate(u)
        self.last_disturbance = self.disturbance.at(self.k, self.t)
        x = integrate(self.dyn, self.x, self.applied, self.applied + self.last_disturbance,
                      self.config, self.k)
        stopped = self.limits.stop(x)
        self.x = x if stopped is None else stopped
        self.k += 1
        return self.x
