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


class BatchSensor:
    """The :class:`Sensor` of B runs, one :class:`SensorConfig` and seed each: ``y =
    sensor.step(x)`` with x, y (B, 4), row b what ``Sensor(configs[b], seeds[b])`` returns.

    Each run's noise is drawn from its own Generator ``block`` steps at a time (the same stream
    as the scalar's per-step draws; a Generator given as seed is therefore drawn ahead); the
    delay line holds the last max(delay) + 1 readings of every run, and a run with delay d
    reads ỹ(max(k − d, 0)), the scalar's start-up included.
    """

    def __init__(self, configs, seeds=None, block: int = 512) -> None:
        self.configs = tuple(configs)
        if not self.configs or not all(isinstance(c, SensorConfig) for c in self.configs):
            raise v.ParameterError("configs", "a non-empty sequence of SensorConfig", configs)
        self.size = len(self.configs)
        self._seeds = [None] * self.size if seeds is None else list(seeds)
        if len(self._seeds) != self.size:
            raise v.ParameterError("seeds", f"one seed per run ({self.size})", len(self._seeds))
        self._block = v.positive_int("block", block)
        sigma = np.array([(c.position_noise, c.position_noise, c.velocity_noise,
                           c.velocity_noise) for c in self.configs])
        self._sigma = sigma
        self._noisy = sigma > 0.0
        res = np.array([c.resolution for c in self.configs])
        self._quantised = (res > 0.0)[:, None]
        self._res = np.where(res > 0.0, res, 1.0)[:, None]
        self._delay = np.array([c.delay for c in self.configs])
        self._slots = int(self._delay.max()) + 1
        self._rows = np.arange(self.size)
        self.reset()

    def reset(self) -> None:
        """Restart every noise stream from its seed and empty the delay lines."""
        self.rngs = [np.random.default_rng(seed) for seed in self._seeds]
        self._noise = np.zeros((0, self.size, 4))
        self._line = np.empty((self._slots, self.size, 4))
        self.k = 0

    def _draw(self) -> None:
        """The next ``block`` steps of every run's noise, in its scalar's order of draws
        (position pair, then velocity pair, each only if its σ is not 0)."""
        noise = np.zeros((self._block, self.size, 4))
        for b, rng in enumerate(self.rngs):
            columns = np.flatnonzero(self._noisy[b])
            if columns.size:
                z = rng.standard_normal((self._block, columns.size))
                noise[:, b, columns] = 0.0 + self._sigma[b, columns] * z
        self._noise = noise

    def step(self, x: np.ndarray) -> np.ndarray:
        y = np.array(x, dtype=float)
        if y.shape != (self.size, 4):
            raise v.ParameterError("x", f"({self.size}, 4) states, one per run", y.shape)
        k = self.k
        row = k % self._block
        if self._noisy.any():
            if row == 0:
                self._draw()
            y = np.where(self._noisy, y + self._noise[row], y)
        q = y[:, :2]
        y[:, :2] = np.where(self._quantised, self._res * np.round(q / self._res), q)
        self.k += 1
        if self._slots == 1:
            return y
        self._line[k % self._slots] = y
        return self._line[np.maximum(k - self._delay, 0) % self._slots, self._rows]
