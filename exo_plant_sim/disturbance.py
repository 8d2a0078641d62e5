"""External torque disturbances τ_d added at the plant input (eq 4, eq 53)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exo_afoftsmc.base import validation as v

DISTURBANCE_KINDS = ("none", "sin_k", "sin_t", "constant")


@dataclass(frozen=True)
class DisturbanceConfig:
    """``sin_k``: amplitude·sin(k), k the integer step index, as the paper's eq (53) prints it
    (an aliased ≈159 Hz signal at T = 1 ms). ``sin_t``: amplitude·sin(ω t) with ω = ``omega``
    rad/s (t = kT). ``constant``: amplitude. Default: the paper's [5 sin k, −5 sin k] N·m.
    """

    kind: str = "sin_k"
    amplitude: tuple[float, float] = (5.0, -5.0)
    omega: float = 1.0

    def __post_init__(self) -> None:
        v.one_of("disturbance", self.kind, DISTURBANCE_KINDS)
        amp = v.per_joint("disturbance_amplitude", self.amplitude)
        object.__setattr__(self, "amplitude", (float(amp[0]), float(amp[1])))
        v.positive("disturbance_omega", self.omega)


class Disturbance:
    def __init__(self, config: DisturbanceConfig = DisturbanceConfig()) -> None:
        self.config = config
        self._amp = np.array(config.amplitude)

    def at(self, k: int, t: float) -> np.ndarray:
        kind = self.config.kind
        if kind == "none":
            return np.zeros(2)
        if kind == "sin_k":
            return self._amp * math.sin(k)
        if kind == "sin_t":
            return self._amp * math.sin(self.config.omega * t)
        return self._amp.copy()


class BatchDisturbance:
    """τ_d of B runs, one :class:`DisturbanceConfig` each: ``at(k, t)`` with t (B,) [s] gives
    (B, 2), row b what ``Disturbance(configs[b]).at(k, t[b])`` gives (elementwise)."""

    def __init__(self, configs) -> None:
        self.configs = tuple(configs)
        kinds = np.array([c.kind for c in self.configs])
        self._sin_k = kinds == "sin_k"
        self._sin_t = kinds == "sin_t"
        self._fixed = (kinds == "constant").astype(float)
        self._omega = np.array([c.omega for c in self.configs])
        self._amp = np.array([(0.0, 0.0) if c.kind == "none" else c.amplitude
                              for c in self.configs], dtype=float)
        self._any_t = bool(self._sin_t.any())

    def at(self, k: int, t: np.ndarray) -> np.ndarray:
        factor = np.where(self._sin_k, math.sin(k), self._fixed)
        if self._any_t:
            factor = np.where(self._sin_t, np.sin(self._omega * t), factor)
        return self._amp * factor[:, None]
