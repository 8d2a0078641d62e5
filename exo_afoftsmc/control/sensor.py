"""A measurement model between the plant and the law: encoder noise, quantisation, delay.

Same step shape as the other blocks: ``y = sensor.step(x)`` takes the true state
x(k) = [q1, q2, q̇1, q̇2] and returns what the law sees at step k. In order:

1. noise: y = x + n, n ~ N(0, diag(σ_q², σ_q², σ_v², σ_v²)) drawn from the sensor's own
   numpy Generator (``position_noise`` σ_q [rad], ``velocity_noise`` σ_v [rad/s]);
2. quantisation of the *angles* to the encoder's resolution r [rad]: q ← r·round(q / r).
   The velocity is not quantised: it stands for a velocity estimate (filtered encoder
   derivative or a tachometer) whose error is the Gaussian σ_v, not a raw difference quotient
   of quantised angles (that would be r/T = 0.4 rad/s of noise for a 14-bit encoder at 1 kHz);
3. delay of ``delay`` whole control periods: y(k) = ỹ(k − d), and y(k) = ỹ(0) while k < d
   (the sensor starts with its first reading in every slot).

With all three off the sensor returns an unchanged copy of x, so a loop with
``Sensor(SensorConfig())`` is bit-identical to the loop without one.

Pure numpy, no rclpy.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from exo_afoftsmc.base import validation as v


@dataclass(frozen=True)
class SensorConfig:
    """Measurement model parameters (SI units; 0 = off)."""

    position_noise: float = 0.0
    velocity_noise: float = 0.0
    resolution: float = 0.0
    delay: int = 0

    def __post_init__(self) -> None:
        for name in ("position_noise", "velocity_noise", "resolution"):
            value = v.finite(name, getattr(self, name))
            if value < 0:
                raise v.ParameterError(name, ">= 0 (0 = off)", value)
            object.__setattr__(self, name, float(value))
        if isinstance(self.delay, bool) or not isinstance(self.delay, (int, np.integer)) \
                or self.delay < 0:
            raise v.ParameterError("delay", "a whole number of control periods >= 0", self.delay)
        object.__setattr__(self, "delay", int(self.delay))

    @property
    def is_ideal(self) -> bool:
        return not (self.position_noise or self.velocity_noise or self.resolution or self.delay)


def encoder_resolution(bits: int) -> float:
    """Angle step of an absolute encoder with ``bits`` bits per turn: 2π / 2^bits [rad]."""
    v.positive_int("bits", bits)
    return 2.0 * np.pi / float(2 ** int(bits))


class Sensor:
    """``y = sensor.step(x)``: see the module docstring. ``seed`` is anything
    ``numpy.random.default_rng`` takes (an int, a SeedSequence, a Generator)."""

    def __init__(self, config: SensorConfig = SensorConfig(), seed=None) -> None:
        self.config = config
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        """Restart the noise stream from the seed (a Generator seed continues its own
        stream) and empty the delay line."""
        self.rng = np.random.default_rng(self._seed)
        self._line: deque[np.ndarray] = deque(maxlen=self.config.delay + 1)
        self.k = 0

    def step(self, x: np.ndarray) -> np.ndarray:
        cfg = self.config
        y = np.array(x, dtype=float)
        if y.shape != (4,):
            raise v.ParameterError("x", "a state of 4 numbers [q1, q2, dq1, dq2]", y.tolist())
        if cfg.position_noise:
            y[:2] += self.rng.normal(0.0, cfg.position_noise, 2)
        if cfg.velocity_noise:
            y[2:] += self.rng.normal(0.0, cfg.velocity_noise, 2)
        if cfg.resolution:
            y[:2] = cfg.resolution * np.round(y[:2] / cfg.resolution)
        self.k += 1
        if not cfg.delay:
            return y
        if not self._line:
            self._line.extend(y.copy() for _ in range(cfg.delay))
        self._line.append(y)
        return self._line[0].copy()
