"""The decided course of a therapy session: ramped scalar channels (pure numpy, no ROS).

Each of the session's factors (cadence, ROM, step height) and its blend weight is a
:class:`Channel`, a scalar of time made of quintic smoothstep ramps s(u) = 10u^3 - 15u^4 + 6u^5
(zero first and second derivative at both ends) and holds. The gait phase is the integral of the
cadence channel (:class:`CadenceChannel`), analytic since the integral of the smoothstep is. A
:class:`Timeline` holds the four channels and the mode transitions decided so far.
"""
from __future__ import annotations

import bisect
import math
from typing import Mapping

import numpy as np

_BISECTIONS = 200


def smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """s, ds/du, d2s/du2 and the integral of s from 0 to u, for u in [0, 1]."""
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    s1 = u2 * (30.0 + u * (-60.0 + 30.0 * u))
    s2 = u * (60.0 + u * (-180.0 + 120.0 * u))
    integral = u2 * u2 * (2.5 + u * (-3.0 + u))
    return s, s1, s2, integral


class Channel:
    """A scalar of time: piece k ramps from a_k to b_k over [t0_k, t0_k + d_k] (d_k = 0: a step,
    a_k = b_k) and holds b_k until the next piece. ``extra`` is per-piece data (the phase at t0
    for the cadence, the hold pose for the weight)."""

    def __init__(self, value: float, extra: object = None) -> None:
        self.t0: list[float] = [0.0]
        self.a: list[float] = [value]
        self.b: list[float] = [value]
        self.d: list[float] = [0.0]
        self.extra: list[object] = [extra]
        self._arrays: tuple[np.ndarray, ...] | None = None

    def arrays(self) -> tuple[np.ndarray, ...]:
        """t0, a, b, d and extra as arrays (kept until the channel changes)."""
        if self._arrays is None:
            extra = (np.array([np.asarray(e, dtype=float) for e in self.extra])
                     if self.extra[0] is not None else np.zeros(len(self.extra)))
            self._arrays = (np.array(self.t0), np.array(self.a), np.array(self.b),
                            np.array(self.d), extra)
        return self._arrays

    @property
    def target(self) -> float:
        return self.b[-1]

    @property
    def busy_until(self) -> float:
        return self.t0[-1] + self.d[-1]

    def index(self, t: float) -> int:
        return max(bisect.bisect_right(self.t0, t) - 1, 0)

    def add(self, t0: float, a: float, b: float, d: float, extra: object = None) -> None:
        self.truncate_after(t0)
        if self.t0[-1] == t0:
            for column in (self.t0, self.a, self.b, self.d, self.extra):
                column.pop()
        if d == 0.0:
            a = b
        self._arrays = None
        self.t0.append(t0)
        self.a.append(a)
        self.b.append(b)
        self.d.append(d)
        self.extra.append(extra)

    def truncate_after(self, t: float) -> None:
        self._arrays = None
        while len(self.t0) > 1 and self.t0[-1] > t:
            for column in (self.t0, self.a, self.b, self.d, self.extra):
                column.pop()

    def value(self, t: float) -> float:
        k = self.index(t)
        if self.d[k] == 0.0:
            return self.b[k]
        u = min(max((t - self.t0[k]) / self.d[k], 0.0), 1.0)
        return self.a[k] + (self.b[k] - self.a[k]) * float(smoothstep(np.array(u))[0])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per time: value, first and second derivative, the piece index, tau = t - t0 and
        u in [0, 1]."""
        t0, a, b, d, _ = self.arrays()
        k = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, None)
        a, b, d = a[k], b[k], d[k]
        tau = t - t0[k]
        ramp = d > 0.0
        safe_d = np.where(ramp, d, 1.0)
        u = np.where(ramp, np.clip(tau / safe_d, 0.0, 1.0), 1.0)
        s, s1, s2, _ = smoothstep(u)
        span = np.where(ramp, b - a, 0.0)
        return (a + (b - a) * np.where(ramp, s, 1.0), span * s1 / safe_d,
                span * s2 / (safe_d * safe_d), k, tau, u)


class CadenceChannel(Channel):
    """The cadence factor c, whose per-piece ``extra`` is the phase at the piece's start; the
    phase phi(t) = phi(t0) + integral of c / ``period`` (the period of the data) [cycles]."""

    def __init__(self, value: float, start_phase: float, period: float) -> None:
        super().__init__(value, start_phase)
        self.period = period

    def phases(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """phi, dphi/dt, d2phi/dt2 at the times t."""
        c, c1, _, k, tau, u = self.evaluate(t)
        _, a, b, d, phi0 = self.arrays()
        a, b, d, phi0 = a[k], b[k], d[k], phi0[k]
        integral = smoothstep(u)[3]
        travelled = np.where(d > 0.0, a * tau + (b - a) * (d * integral + np.maximum(tau - d, 0.0)),
                             b * tau)
        return phi0 + travelled / self.period, c / self.period, c1 / self.period

    def phase(self, t: float) -> float:
        """phi at the time t."""
        return float(self.phases(np.array([t]))[0][0])

    def time_of_phase(self, target: float, t_from: float) -> float:
        """The first time >= t_from at which the phase reaches ``target`` (the phase only grows
        between starts)."""
        k = self.index(t_from)
        while True:
            start = max(t_from, self.t0[k])
            end = self.t0[k + 1] if k + 1 < len(self.t0) else math.inf
            ramp_end = self.t0[k] + self.d[k]
            phase_end = self.phase(min(end, ramp_end)) if math.isfinite(min(end, ramp_end)) else math.inf
            if self.d[k] > 0.0 and start < ramp_end and target <= phase_end:
                lo, hi = start, min(end, ramp_end)
                for _ in range(_BISECTIONS):
                    mid = 0.5 * (lo + hi)
                    if mid in (lo, hi):
                        break
                    if self.phase(mid) < target:
                        lo = mid
                    else:
                        hi = mid
                return hi
            base = max(start, ramp_end) if self.d[k] > 0.0 else start
            phase_base = self.phase(base)
            rate = self.b[k] / self.period
            when = base + max(target - phase_base, 0.0) / rate
            if when <= end:
                return when
            k += 1


class Timeline:
    """The session decided so far: the four channels and the mode transitions. ``initial``
    holds the factors' initial values (cadence, rom, step_height), ``start_phase`` the phase
    walking starts at, ``standing`` the hold pose (hip, knee) [rad], ``period`` the data's."""

    def __init__(self, initial: Mapping[str, float], start_phase: float,
                 standing: tuple[float, float], period: float) -> None:
        self.cadence = CadenceChannel(initial["cadence"], start_phase, period)
        self.rom = Channel(initial["rom"])
        self.step_height = Channel(initial["step_height"])
        self.weight = Channel(0.0, np.array(standing))
        self.events: list[tuple[float, str, str, bool]] = [(0.0, "standing", "session start", False)]
        self.halted = False

    def factor(self, name: str) -> Channel:
        return getattr(self, name)

    def mode_at(self, t: float) -> str:
        mode = self.events[0][1]
        for when, what, _, _ in self.events:
            if when > t:
                break
            mode = what
        return mode

    def next_event(self, t: float) -> tuple[float, str, str, bool] | None:
        later = [e for e in self.events if e[0] > t]
        return min(later, key=lambda e: e[0]) if later else None

    def standing_at(self) -> float:
        """When the last scheduled transition into standing happens."""
        return max(e[0] for e in self.events if e[1] == "standing")

    def add_event(self, t: float, mode: str, reason: str, forced: bool = False) -> None:
        self.events.append((t, mode, reason, forced))
        self.events.sort(key=lambda e: e[0])
