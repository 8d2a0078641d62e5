"""The offline closed loop: reference → law → plant, no middleware.

The loop is the step shape every block shares: ``ref = gait.sample(t)``,
``u = law.step(x, ref)``, ``x = plant.step(u)``. The ROS nodes run the same three calls.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exo_afoftsmc.control import metrics
from exo_afoftsmc.control.sliding_mode import ControlLaw
from exo_plant_sim.plant import Plant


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
