"""The offline closed loop: reference → law → plant, no middleware.

The loop is the step shape every block shares: ``ref = gait.sample(t)``,
``u = law.step(x, ref)``, ``x = plant.step(u)``. The ROS nodes run the same three calls.
:func:`run_batch` runs the same loop for B scenarios at once along a leading batch axis (the
Monte-Carlo study): each run's result is the one :func:`run` gives it (to rounding, <= 1e-12),
whatever the other runs of the batch.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from exo_afoftsmc.control import metrics
from exo_afoftsmc.control.sensor import BatchSensor
from exo_afoftsmc.control.sliding_mode import ControlLaw
from exo_plant_sim.batch_plant import BatchPlant
from exo_plant_sim.plant import Plant
from exo_reference.gait_table import LoopReference


@dataclass
class RunResult:
    """Time series of one run of N steps, k = 0 … N−1 (state k and the command that answers it)."""

    law: str
    t: np.ndarray           # (N,)
    x: np.ndarray           # (N, 4) plant state at step k
    x_d: np.ndarray         # (N, 4) reference at step k
    u: np.ndarray           # (N, 2) commanded torque
    u_applied: np.ndarray   # (N, 2) torque after plant saturation
    signal_groups: tuple[str, ...]
    signals: np.ndarray     # (N, G, 2) law internals

    @property
    def e(self) -> np.ndarray:
        """Position error e1 = q_d − q, (N, 2)."""
        return self.x_d[:, :2] - self.x[:, :2]

    def signal(self, group: str) -> np.ndarray:
        return self.signals[:, self.signal_groups.index(group), :]

    def metrics(self) -> list[metrics.JointMetrics]:
        return metrics.joint_metrics(self.t, self.e, self.u_applied, self.signal("s"))


def run(gait, law: ControlLaw, plant: Plant, steps: int, sensor=None) -> RunResult:
    """Run ``steps`` control periods from the plant's current state.

    ``sensor`` (optional, e.g. :class:`exo_afoftsmc.control.sensor.Sensor`) sits between plant and
    law: the law answers ``y = sensor.step(x)`` instead of x. ``x`` in the result is always
    the true state. Without a sensor the loop is exactly the plain one.

    The law's reference is sampled at the time of the measurement it answers (t − d·T for a
    sensor delay of d periods; the sensor repeats its first reading before that), plus the
    law's ``lead_time`` (delay compensation), as the controller node samples it at the
    state's stamp. ``x_d`` in the result is the reference at t."""
    dt = plant.config.dt
    t = np.arange(steps) * dt
    xs = np.empty((steps, 4))
    xds = np.empty((steps, 4))
    us = np.empty((steps, 2))
    applied = np.empty((steps, 2))
    sigs = np.empty((steps,) + law.signals.shape)
    x = plant.x
    lead = getattr(law, "lead_time", 0.0)
    lag = 0 if sensor is None else sensor.config.delay
    for k in range(steps):
        ref = gait.sample(t[k])
        ahead = ref if not (lead or lag) else gait.sample(t[max(k - lag, 0)] + lead)
        u = law.step(x if sensor is None else sensor.step(x), ahead)
        xs[k] = x
        xds[k] = ref.x_d
        us[k] = u
        sigs[k] = law.signals
        x = plant.step(u)
        applied[k] = plant.applied
    return RunResult(law.name, t, xs, xds, us, applied, tuple(law.signal_groups), sigs)


@dataclass
class BatchGroup:
    """Runs ``index`` (into the batch) of one controller configuration: its batch controller
    (``build_controller(overrides, batch=len(index))``) and their references."""

    controller: ControlLaw
    index: np.ndarray
    reference: LoopReference


@dataclass
class BatchResult:
    """Time series of B runs of N steps, time first: x, x_d (N, B, 4), u, u_applied (N, B, 2);
    the plant's counters and failures, the controllers' safety counts per run."""

    t: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    plant: BatchPlant
    safety_counts: dict[str, np.ndarray]   # cause -> (B, 2), frozen at a run's failure

    @property
    def e(self) -> np.ndarray:
        """Position errors e1 = q_d − q, (N, B, 2)."""
        return self.x_d[..., :2] - self.x[..., :2]


def run_batch(groups: Sequence[BatchGroup], plant: BatchPlant, steps: int,
              sensor: BatchSensor | None = None) -> BatchResult:
    """:func:`run` for the B runs of ``plant``, split into ``groups`` by controller: every run
    in exactly one group, its references in that group's :class:`LoopReference` (sampled at
    the measurement's time plus the controller's lead, as :func:`run` samples them). A run the
    plant gives up on (``plant.failed``) keeps its safety counts of that step, as the scalar
    loop stops there."""
    size = plant.size
    dt = np.array([c.dt for c in plant.configs])
    t = np.arange(steps) * float(dt[0])
    xs = np.empty((steps, size, 4))
    xds = np.empty((steps, size, 4))
    us = np.empty((steps, size, 2))
    applied = np.empty((steps, size, 2))
    causes = tuple(groups[0].controller.safety.counts) if groups else ()
    counts = {c: np.zeros((size, 2), dtype=np.int64) for c in causes}
    frozen = np.zeros(size, dtype=bool)
    u = np.empty((size, 2))
    for k in range(steps):
        x = plant.x
        y = x if sensor is None else sensor.step(x)
        for g in groups:
            ref, ahead = g.reference.at(k)
            u[g.index] = g.controller.step(y[g.index], ahead)
            xds[k, g.index] = ref.x_d
        xs[k] = x
        us[k] = u
        plant.step(u)
        applied[k] = plant.applied
        new = plant.failed & ~frozen
        if new.any():
            _copy_counts(groups, counts, new)
            frozen |= new
    _copy_counts(groups, counts, ~frozen)
    return BatchResult(t, xs, xds, us, applied, plant, counts)


def _copy_counts(groups: Sequence[BatchGroup], counts: dict[str, np.ndarray],
                 runs: np.ndarray) -> None:
    """Each selected run's safety counts now, from its group's controller."""
    for g in groups:
        pick = runs[g.index]
        if pick.any():
            for cause, value in g.controller.safety.counts.items():
                counts[cause][g.index[pick]] = value[pick]
