"""Grünwald–Letnikov fractional operator with finite memory (eq 11-14, math.md §3)."""
from __future__ import annotations

import math

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.control.batch import lead_shape


def gl_weights(order: float, count: int) -> np.ndarray:
    """w_j = (−1)^j binom(order, j) for j < count, by w_j = w_{j−1} (1 − (order + 1)/j) (eq 12)."""
    v.finite("lambda", order)
    v.positive_int("count", count)
    w = np.empty(count)
    w[0] = 1.0
    if count > 1:
        j = np.arange(1, count, dtype=float)
        w[1:] = np.cumprod(1.0 - (order + 1.0) / j)
    return w


def gl_weight_sum(order: float, memory: int) -> float:
    """Σ_{j=0}^{L} w_j in closed form, Γ(L + 1 − λ) / (Γ(1 − λ) Γ(L + 1)) (Lemma 1, eq 14)."""
    if float(order).is_integer() and order >= 0 and memory >= order:
        return 0.0 if order > 0 else 1.0
    lg = math.lgamma(memory + 1.0 - order) - math.lgamma(1.0 - order) - math.lgamma(memory + 1.0)
    sign = _gamma_sign(memory + 1.0 - order) * _gamma_sign(1.0 - order)
    return sign * math.exp(lg)


def _gamma_sign(x: float) -> float:
    if x > 0:
        return 1.0
    return -1.0 if math.floor(x) % 2 else 1.0


class GLOperator:
    """D^λ g(k) = T^(−λ) Σ_{j=0}^{min(k, L)} w_j g(k − j), history before k = 0 zero (eq 13).

    O(L) per step: the last L + 1 samples live in a doubled ring buffer, so the window is
    always one contiguous slice and the sum is one dot product with precomputed weights.

    With ``batch`` = B the operator serves B independent runs: g is (B, ``channels``), the
    buffer (B, channels, 2(L + 1)), and each run's sum is its own dot product (a stacked matmul,
    the same product as the unbatched operator's), so a run's D^λ does not depend on the others.
    """

    def __init__(self, order: float, dt: float, memory: int, channels: int = 2,
                 batch: int | None = None) -> None:
        self.order = v.finite("lambda", order)
        self.dt = v.positive("dt", dt)
        self.memory = v.positive_int("memory", memory)
        self.channels = v.positive_int("channels", channels)
        self.batch = batch
        n = self.memory + 1
        self._n = n
        self._w_rev = np.ascontiguousarray(gl_weights(self.order, n)[::-1])
        self._scale = self.dt ** (-self.order)
        self._buf = np.zeros(lead_shape(batch) + (channels, 2 * n))
        self._pos = 0
        self.k = 0

    @property
    def weights(self) -> np.ndarray:
        return self._w_rev[::-1].copy()

    def reset(self) -> None:
        self._buf.fill(0.0)
        self._pos = 0
        self.k = 0

    def push(self, g: np.ndarray) -> np.ndarray:
        """Store g(k) and return D^λ g(k)."""
        n, p = self._n, self._pos
        self._buf[..., p] = g
        self._buf[..., p + n] = g
        window = self._buf[..., p + 1:p + 1 + n]
        self._pos = (p + 1) % n
        self.k += 1
        return self._scale * (window @ self._w_rev)

    def peek(self, g: np.ndarray) -> np.ndarray:
        """D^λ at k + 1 if g(k + 1) = ``g``, without storing it."""
        n, p = self._n, self._pos
        window = self._buf[..., p + 1:p + n]
        return self._scale * (window @ self._w_rev[:-1] + g * self._w_rev[-1])
