"""B two-link plants stepped together: the :class:`~exo_plant_sim.plant.Plant` of each run,
along a leading batch axis (the offline Monte-Carlo loop).

Each run has its own :class:`~exo_plant_sim.plant.PlantConfig` (leg parameters, period,
torque limit, joint stops, disturbance; the RK4 sub-steps are common) and initial state. Every
operation is elementwise, so a run's trajectory is the one its scalar Plant computes and does
not depend on the other runs of the batch. A run that fails (a torque that is not 2 finite
numbers, or a state that leaves the floats) is frozen at that step: ``failed[b]`` is set,
``failure[b]`` holds the text of the error its scalar Plant raises there and
``failure_kind[b]`` its type (InputError or SimulationError); its later states, applied torques
and disturbances are NaN, and it is no longer integrated; the other runs carry on.

Pure numpy, no rclpy.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.dynamics import LegDynamics
from exo_afoftsmc.base.errors import InputError, SimulationError
from exo_plant_sim.disturbance import BatchDisturbance
from exo_plant_sim.plant import Limits, PlantBase, PlantConfig, check_torque, integrate


class BatchPlant(PlantBase):
    """``x = plant.step(u)`` with u (B, 2), x (B, 4): saturate, add τ_d(k), integrate one period,
    apply hard stops, per run (see the module docstring). The counters are (B, 2)."""

    def __init__(self, configs: Sequence[PlantConfig], x0: np.ndarray | None = None) -> None:
        self.configs = tuple(configs)
        if not self.configs or not all(isinstance(c, PlantConfig) for c in self.configs):
            raise v.ParameterError("configs", "a non-empty sequence of PlantConfig", configs)
        substeps = {c.substeps for c in self.configs}
        if len(substeps) != 1:
            raise v.ParameterError("substeps", "the same for every run of a batch",
                                   sorted(substeps))
        self.size = len(self.configs)
        self._substeps = substeps.pop()
        self._dt = np.array([c.dt for c in self.configs])
        self.disturbance = BatchDisturbance(c.disturbance for c in self.configs)
        self.limits = Limits(*(np.array([getattr(c, name) for c in self.configs], dtype=float)
                               for name in ("torque_limit", "joint_lower", "joint_upper")))
        self.reset(np.zeros((self.size, 4)) if x0 is None else x0)

    def reset(self, x0: np.ndarray) -> None:
        """Step 0 from ``x0`` (B, 4), each row 4 finite numbers; every run alive again."""
        x0 = np.array(x0, dtype=float)
        if x0.shape != (self.size, 4) or not np.all(np.isfinite(x0)):
            raise v.ParameterError("initial_state", f"({self.size}, 4) finite numbers, a "
                                   "[q1, q2, dq1, dq2] per run", x0.tolist())
        self.x = x0
        self.k = 0
        self.applied = np.zeros((self.size, 2))
        self.last_disturbance = np.zeros((self.size, 2))
        self.failed = np.zeros(self.size, dtype=bool)
        self.failed_step = np.full(self.size, -1)
        self.failure: list[str | None] = [None] * self.size
        self.failure_kind: list[str | None] = [None] * self.size
        self._set_alive()

    def _set_alive(self) -> None:
        alive = np.flatnonzero(~self.failed)
        self._alive = None if alive.size == self.size else alive
        self._dyn = LegDynamics.batch(self.configs[i].params for i in alive) if alive.size \
            else None

    @property
    def t(self) -> np.ndarray:
        """Each run's time k·T [s], (B,)."""
        return self.k * self._dt

    def step(self, u: np.ndarray) -> np.ndarray:
        u = np.array(u, dtype=float)
        if u.shape != (self.size, 2):
            raise v.ParameterError("u", f"({self.size}, 2) torques, one per run", u.shape)
        bad = ~np.all(np.isfinite(u), axis=1) & ~self.failed
        for i in np.flatnonzero(bad):
            try:
                check_torque(u[i])
            except InputError as exc:
                self._fail(i, exc)
        u[self.failed] = 0.0
        applied = self.limits.clip(u)
        disturbance = self.disturbance.at(self.k, self.t)
        alive = self._alive
        with np.errstate(all="ignore"):
            if alive is None:
                x = self._dyn.rk4_step(self.x, applied + disturbance, self._dt, self._substeps)
            else:
                x = np.full((self.size, 4), np.nan)
                if alive.size:
                    x[alive] = self._dyn.rk4_step(self.x[alive],
                                                  applied[alive] + disturbance[alive],
                                                  self._dt[alive], self._substeps)
        diverged = ~np.all(np.isfinite(x), axis=1) & ~self.failed
        for i in np.flatnonzero(diverged):
            self._step_as_scalar(i, x, applied[i], disturbance[i])
        x[self.failed] = np.nan
        stopped = self.limits.stop(x)
        self.x = x if stopped is None else stopped
        applied[self.failed] = np.nan
        disturbance[self.failed] = np.nan
        self.applied, self.last_disturbance = applied, disturbance
        if bad.any() or diverged.any():
            self._set_alive()
        self.k += 1
        return self.x

    def _step_as_scalar(self, i: int, x: np.ndarray, applied: np.ndarray,
                        disturbance: np.ndarray) -> None:
        """Run ``i``'s period again as its scalar Plant integrates it: into ``x[i]``, or the
        run fails with the scalar's SimulationError."""
        config = self.configs[i]
        try:
            x[i] = integrate(LegDynamics(config.params), self.x[i], applied,
                             applied + disturbance, config, self.k)
        except SimulationError as exc:
            self._fail(i, exc)

    def _fail(self, i: int, exc: Exception) -> None:
        self.failed[i] = True
        self.failed_step[i] = self.k
        self.failure[i] = str(exc)
        self.failure_kind[i] = type(exc).__name__
