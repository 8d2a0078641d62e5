"""The references of B runs, precomputed: what a batched offline loop samples each step.

A :class:`GaitTable` evaluates each run's :class:`~exo_reference.gait.GaitReference` once, with
its vectorised :meth:`~exo_reference.gait.GaitReference.evaluate`, at that run's times and at
those times plus the gait's ``dt`` (the k+1 values), and hands out :class:`RefSample` s whose
fields are (B, 2) (``t`` (B,)): row b is what ``gaits[b].sample(times[b, k])`` returns (to
rounding: <= 1e-12). :class:`LoopReference` holds the tables of a closed loop (the reference at
t(k), and the one a law with a sensor delay d and lead time L answers, at t(max(k − d, 0)) + L,
as :func:`exo_afoftsmc.studies.closed_loop.run` samples them).

Pure numpy, no rclpy.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.signals import RefSample
from exo_reference.gait import GaitReference


class GaitTable:
    """``gaits`` (B GaitReference) sampled at ``times`` (B, N) [s], or (N,) for every run."""

    def __init__(self, gaits: Sequence[GaitReference], times: np.ndarray) -> None:
        self.gaits = tuple(gaits)
        if not self.gaits or not all(isinstance(g, GaitReference) for g in self.gaits):
            raise v.ParameterError("gaits", "a non-empty sequence of GaitReference", gaits)
        size = len(self.gaits)
        times = np.asarray(times, dtype=float)
        if times.ndim == 1:
            times = np.broadcast_to(times, (size, times.size))
        if times.ndim != 2 or times.shape[0] != size or not np.all(np.isfinite(times)):
            raise v.ParameterError("times", f"finite times (N,) or ({size}, N) [s]", times.shape)
        n = times.shape[1]
        self.times = np.ascontiguousarray(times.T)                        # (N, B)
        self._fields = np.empty((5, n, size, 2))       # q, dq, ddq, q_next, dq_next
        for b, gait in enumerate(self.gaits):
            q, dq, ddq = gait.evaluate(np.concatenate((times[b], times[b] + gait.config.dt)))
            self._fields[:, :, b] = (q[:n], dq[:n], ddq[:n], q[n:], dq[n:])
        self._fields.flags.writeable = False
        self._rows = np.arange(size)

    def __len__(self) -> int:
        return self.times.shape[0]

    def row(self, k: int) -> RefSample:
        """Every run's sample at its time ``times[:, k]``."""
        q, dq, ddq, q_next, dq_next = self._fields[:, k]
        return RefSample(self.times[k], q, dq, ddq, q_next, dq_next)

    def take(self, index: np.ndarray) -> RefSample:
        """Run b's sample at its time ``times[b, index[b]]``; ``index`` (B,) whole numbers."""
        q, dq, ddq, q_next, dq_next = self._fields[:, index, self._rows]
        return RefSample(self.times[index, self._rows], q, dq, ddq, q_next, dq_next)


class LoopReference:
    """The references of a batched closed loop of ``steps`` periods: per run its gait, its
    period ``dt`` (scalar or (B,)) and its sensor ``delays`` d (B,) whole periods; the law's
    ``lead`` time L [s] is common. :meth:`at` gives (ref, ahead) for step k: the reference at
    t(k) = k·T and the law's at t(max(k − d, 0)) + L (the same object as ref when no run has a
    delay and L = 0)."""

    def __init__(self, gaits: Sequence[GaitReference], steps: int, dt, delays=None,
                 lead: float = 0.0) -> None:
        size = len(gaits)
        v.positive_int("steps", steps)
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (size,))
        delays = np.zeros(size, dtype=int) if delays is None else np.asarray(delays)
        if delays.shape != (size,) or delays.dtype.kind not in "iu" or np.any(delays < 0):
            raise v.ParameterError("delays", f"({size},) whole numbers of periods >= 0", delays)
        self.lead = v.finite("lead", lead)
        self.delays = delays
        times = np.arange(steps)[None, :] * dt[:, None]
        self.now = GaitTable(gaits, times)
        self.ahead = GaitTable(gaits, times + self.lead) if self.lead else self.now
        self._shifted = bool(self.lead or delays.any())

    def at(self, k: int) -> tuple[RefSample, RefSample]:
        ref = self.now.row(k)
        if not self._shifted:
            return ref, ref
        return ref, self.ahead.take(np.maximum(k - self.delays, 0))
