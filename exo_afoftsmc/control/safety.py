"""Patient-safe shaping of the commanded torque, between the law and the motors.

Every command goes through the same chain, offline and in the node (same step shape:
``u_out = safety.step(x, u)``):

1. a non-finite torque from the law becomes the safe torque;
2. range-of-motion guard: when a joint, predicted ``guard_horizon`` ahead (q + q̇·h), is past a
   soft limit, the torque that pushes it further out is replaced by a spring-damper pulling back
   (``guard_stiffness``, ``guard_damping``);
3. velocity guard: above ``velocity_limit`` the torque that accelerates the joint further is
   replaced by damping (``velocity_damping``);
4. saturation at ``torque_limit``;
5. rate limit: |u(k) − u(k−1)| ≤ ``torque_rate_limit``·T.

Each event is counted per cause and joint. The safe torque (watchdogs, e-stop, bad input) is
zero or a pure damping term −D q̇, also saturated.

A filter built with ``batch`` = B serves B runs at once (one configuration): x (B, 4),
u (B, 2), counts (B, 2) per cause, every stage elementwise, so a run's torque does not depend
on the others.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.leg import SOFT_LOWER, SOFT_UPPER
from exo_afoftsmc.control.batch import lead_shape

SAFE_TORQUES = ("zero", "damping")
CAUSES = ("non_finite", "rom_guard", "velocity_guard", "saturation", "rate_limit")


def _vector(name: str, value, allow_inf: bool = False) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape == ():
        arr = np.full(2, float(arr))
    if arr.shape != (2,) or np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise ParameterError(name, "a list of 2 numbers" + (" (.inf allowed)" if allow_inf else ""), value)
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class SafetyConfig:
    """Limits per joint (hip, knee), SI units; ``inf`` disables a limit."""

    torque_limit: tuple[float, float] = (120.0, 80.0)
    torque_rate_limit: tuple[float, float] = (math.inf, math.inf)
    soft_lower: tuple[float, float] = SOFT_LOWER
    soft_upper: tuple[float, float] = SOFT_UPPER
    guard_horizon: float = 0.05
    guard_stiffness: tuple[float, float] = (200.0, 100.0)
    guard_damping: tuple[float, float] = (10.0, 5.0)
    velocity_limit: tuple[float, float] = (8.0, 12.0)
    velocity_damping: tuple[float, float] = (5.0, 3.0)
    safe_torque: str = "zero"
    safe_damping: tuple[float, float] = (2.0, 1.0)
    dt: float = 0.001

    def __post_init__(self) -> None:
        for name in ("torque_limit", "torque_rate_limit", "velocity_limit"):
            vec = _vector(name, getattr(self, name), allow_inf=True)
            if min(vec) <= 0:
                raise ParameterError(name, "every entry > 0 (.inf = no limit)", getattr(self, name))
            object.__setattr__(self, name, vec)
        for name in ("soft_lower", "soft_upper"):
            object.__setattr__(self, name, _vector(name, getattr(self, name), allow_inf=True))
        if any(lo >= hi for lo, hi in zip(self.soft_lower, self.soft_upper)):
            raise ParameterError("soft_lower", "soft_lower < soft_upper for each joint",
                                 (self.soft_lower, self.soft_upper))
        for name in ("guard_stiffness", "guard_damping", "velocity_damping", "safe_damping"):
            vec = _vector(name, getattr(self, name))
            if min(vec) < 0:
                raise ParameterError(name, "every entry >= 0", getattr(self, name))
            object.__setattr__(self, name, vec)
        v.non_negative("guard_horizon", self.guard_horizon)
        v.one_of("safe_torque", self.safe_torque, SAFE_TORQUES)
        v.positive("dt", self.dt)


class SafetyFilter:
    """``u_out = safety.step(x, u)``: the chain of the module docstring, with counters."""

    def __init__(self, config: SafetyConfig = SafetyConfig(), batch: int | None = None) -> None:
        self.batch = batch
        self._shape = lead_shape(batch) + (2,)
        self.counts = {c: np.zeros(self._shape, dtype=np.int64) for c in CAUSES}
        self.update_config(config)
        self.reset()

    def update_config(self, config: SafetyConfig) -> None:
        self.config = config
        c = config
        self._limit = np.array(c.torque_limit)
        self._max_step = np.array(c.torque_rate_limit) * c.dt
        self._lo, self._hi = np.array(c.soft_lower), np.array(c.soft_upper)
        self._kg, self._dg = np.array(c.guard_stiffness), np.array(c.guard_damping)
        self._vmax, self._dv = np.array(c.velocity_limit), np.array(c.velocity_damping)
        self._ds = np.array(c.safe_damping)
        self._bounds = tuple(zip(c.soft_lower, c.soft_upper, c.velocity_limit, c.torque_limit,
                                 self._max_step.tolist()))

    def reset(self) -> None:
        """Forget the previous command (the rate limit starts from zero torque)."""
        self.last = np.zeros(self._shape)

    def safe(self, x: np.ndarray) -> np.ndarray:
        """The safe torque: zero, or −D q̇ (saturated); never non-finite."""
        if self.config.safe_torque == "zero":
            return np.zeros(self._shape)
        dq = np.nan_to_num(np.asarray(x, dtype=float)[..., 2:], nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(-self._ds * dq, -self._limit, self._limit)

    def _inside(self, x: np.ndarray, u: np.ndarray) -> bool:
        """True when no stage of the chain would change u (finite, no guard near, within the
        torque and rate limits): then the chain's output is u itself. Plain floats: for two
        joints this costs a fraction of the array chain. Unbatched filters only."""
        h = self.config.guard_horizon
        q0, q1, dq0, dq1 = x.tolist()
        last = self.last.tolist()
        for (lo, hi, vmax, lim, step), q, dq, uj, prev in zip(self._bounds, (q0, q1), (dq0, dq1),
                                                              u.tolist(), last):
            pred = q + dq * h
            if not (math.isfinite(uj) and lo <= pred <= hi and -vmax <= dq <= vmax
                    and -lim <= uj <= lim and prev - step <= uj <= prev + step):
                return False
        return True

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        u = np.array(u, dtype=float)
        if self.batch is None and len(x) == 4 and self._inside(x, u):
            self.last = u
            return u
        return self._chain(x, u)

    def _chain(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The whole chain of the module docstring, in arrays (batched or not), with its
        counters."""
        bad = ~np.isfinite(u)
        if bad.any():
            self.counts["non_finite"] += bad
            u[bad] = self.safe(x)[bad]
        q, dq = x[..., :2], x[..., 2:]
        pred = q + dq * self.config.guard_horizon
        over, under = np.maximum(pred - self._hi, 0.0), np.maximum(self._lo - pred, 0.0)
        push_up = np.minimum(u, -self._kg * over - self._dg * np.maximum(dq, 0.0))
        push_dn = np.maximum(u, self._kg * under - self._dg * np.minimum(dq, 0.0))
        guard = np.where(over > 0, push_up, np.where(under > 0, push_dn, u))
        self.counts["rom_guard"] += guard != u
        u = guard
        fast_up, fast_dn = dq > self._vmax, dq < -self._vmax
        vel = np.where(fast_up, np.minimum(u, -self._dv * (dq - self._vmax)),
                       np.where(fast_dn, np.maximum(u, -self._dv * (dq + self._vmax)), u))
        self.counts["velocity_guard"] += vel != u
        sat = np.clip(vel, -self._limit, self._limit)
        self.counts["saturation"] += sat != vel
        out = np.clip(sat, self.last - self._max_step, self.last + self._max_step)
        self.counts["rate_limit"] += out != sat
        self.last = out
        return out

    def count_table(self) -> dict[str, list[int]]:
        return {k: v.tolist() for k, v in self.counts.items()}


class SafeController:
    """A law followed by its safety filter: ``u = ctl.step(x, ref)`` like any law, with the
    filtered torque as the extra signal group ``u_out``.

    With a ``predictor`` (:class:`exo_afoftsmc.control.delay.StatePredictor`) the law answers the
    predicted state x̂(k+d) and ``ref`` must be the reference at t + :attr:`lead_time`; the
    safety filter always acts on the measured x.

    With an ``observer`` (:class:`exo_afoftsmc.control.disturbance_observer.DisturbanceObserver`) the
    step is: τ̃_d = observer.update(x) on the measured x; the predictor (if any) predicts with
    the commands sent plus τ̃_d; u = safety(x, law(x̂, ref) − τ̃_d); the observer (and the
    predictor) are told the u actually sent. Its raw and filtered estimates are the extra
    signal groups ``d_hat`` and ``d_hat_f`` [N·m]. Without an observer the step and the signal
    groups are exactly those of the law + filter (+ predictor).

    Batched parts (``batch`` = B, as ``config.build_controller(overrides, batch=B)`` builds
    them) give a batched controller: x (B, 4), ``ref`` fields (B, 2), u (B, 2), and
    :attr:`signals` (B, groups, 2)."""

    def __init__(self, law, safety: SafetyFilter, predictor=None, observer=None) -> None:
        self.law = law
        self.safety = safety
        self.predictor = predictor
        self.observer = observer
        self.name = law.name
        extra = () if observer is None else tuple(observer.signal_groups)
        self.signal_groups = tuple(law.signal_groups) + ("u_out",) + extra
        self.signals = np.zeros(law.signals.shape[:-2] + (len(self.signal_groups), 2))

    def __getattr__(self, name: str):
        return getattr(self.law, name)

    @property
    def lead_time(self) -> float:
        """How far ahead of the state's time the reference is to be sampled [s]."""
        return 0.0 if self.predictor is None else self.predictor.lead_time

    def step(self, x: np.ndarray, ref) -> np.ndarray:
        obs, pred = self.observer, self.predictor
        tau = None if obs is None else obs.update(x).copy()
        x_law = x if pred is None else pred.predict(x, bias=tau)
        u_law = self.law.step(x_law, ref)
        u = self.safety.step(x, u_law if tau is None else u_law - tau)
        if obs is not None:
            obs.push(u)
        if pred is not None:
            pred.push(u)
        n = len(self.law.signal_groups)
        out = self.signals
        out[..., :n, :] = self.law.signals
        out[..., n, :] = u
        if obs is not None:
            out[..., n + 1, :] = obs.raw
            out[..., n + 2, :] = tau
        return u

    def reset(self) -> None:
        """Clear the law's memory (GL history), the rate limiter's last command, the
        predictor's queue of commands sent and the disturbance observer."""
        self.law.reset()
        self.safety.reset()
        if self.predictor is not None:
            self.predictor.reset()
        if self.observer is not None:
            self.observer.reset()

    def update_config(self, law_config, safety_config: SafetyConfig | None = None,
                      observer_config=None) -> None:
        self.law.update_config(law_config)
        if safety_config is not None:
            self.safety.update_config(safety_config)
        if observer_config is not None and self.observer is not None:
            self.observer.update_config(observer_config)
