"""Discrete sliding-mode control laws: AFOFTSMC (eq 15-21) and the baselines CSMC (eq 49-50)
and FTSMC (eq 51-52), in the corrected notation of math.md §4-5.

Every law has the same step shape, ``u = law.step(x, ref)``, with ``x = [q1, q2, q̇1, q̇2]``
and ``ref`` a reference sample carrying x_d(k) and x_d(k+1). After each step, ``law.signals``
holds its internals (one row per group in ``law.signal_groups``, one column per joint).

A law built with ``batch`` = B steps B runs at once with one configuration: x (B, 4), the
reference sample's fields (B, 2), u (B, 2), ``law.signals`` (B, groups, 2). Every operation
is elementwise or a per-run 2×2 product, so a run's torque does not depend on the others.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.dynamics import DiscreteModel
from exo_afoftsmc.base.signals import RefSample
from exo_afoftsmc.control.batch import lead_shape, matvec
from exo_afoftsmc.control.fractional import GLOperator

CONTROLLER_TYPES = ("afoftsmc", "csmc", "ftsmc")

#: Lower bound of the running RMS of s behind the adaptive ε (``epsilon_scale`` > 0), so that
#: ε(k) > 0 (s = 0 exactly, e.g. a start on the reference, gives P = 0: deadbeat).
EPSILON_FLOOR = 1e-12


def sig(x: np.ndarray, power: float) -> np.ndarray:
    """sig^p(x) = |x|^p sgn(x)."""
    return np.sign(x) * np.abs(x) ** power


@dataclass(frozen=True)
class AfoftsmcConfig:
    """AFOFTSMC gains; defaults are the paper's section 3.4, except ``memory`` (L, not given
    in the paper; see README "GL memory"). ``beta = beta_q / beta_p``.

    ``epsilon_scale`` (not in the paper; 0 = off, the paper's fixed ``epsilon``): when > 0,
    ε(k) = epsilon_scale · RMS(s) per joint, RMS(s) = sqrt(max(S(k), ε_floor²)) with S the
    exponential moving average of s², time constant ``epsilon_window`` [s]:
    S(k) = b S(k−1) + (1 − b) s(k)², b = exp(−T / epsilon_window), S(0) = s(0)², and
    ε_floor = :data:`EPSILON_FLOOR`. With the paper's ε = 500 and |s| ≪ 1, P ≈ 1e−12 (the law
    is deadbeat, P never adapts); with ε(k) ∝ RMS(s), P = 1 − exp(−(s/ε)^{2m}) moves in (0, 1)
    (P = 1 − e^{−1} where |s| = ε(k))."""

    c1: tuple[float, float] = (15.0, 10.0)
    c2: tuple[float, float] = (100.0, 100.0)
    lam: float = -1.7
    beta_q: int = 3
    beta_p: int = 5
    epsilon: float = 500.0
    m: float = 2.0
    delta: float = 160.0
    sigma: tuple[float, float] = (0.6, 0.6)
    alpha: float = 0.5
    memory: int = 100
    predict_fractional: bool = False
    epsilon_scale: float = 0.0
    epsilon_window: float = 0.05
    dt: float = 0.001

    def __post_init__(self) -> None:
        _store_positive_gains(self, "c1", "c2")
        v.finite("lambda", self.lam)
        v.odd_ratio("beta", self.beta_q, self.beta_p)
        v.positive("epsilon", self.epsilon)
        v.positive("m", self.m)
        v.positive("delta", self.delta)
        v.in_open_interval("alpha", self.alpha, 0.0, 1.0)
        v.positive_int("memory", self.memory)
        v.positive("dt", self.dt)
        object.__setattr__(self, "epsilon_scale", v.non_negative("epsilon_scale", self.epsilon_scale))
        object.__setattr__(self, "epsilon_window", v.positive("epsilon_window", self.epsilon_window))
        sigma = _store_joint_vector(self, "sigma", v.per_joint)
        q = 1.0 - sigma * self.dt
        if np.any(q <= 0.0) or np.any(q >= 1.0):
            raise v.ParameterError("sigma", "0 < 1 - sigma*dt < 1 for each joint", self.sigma)

    @property
    def beta(self) -> float:
        return self.beta_q / self.beta_p


@dataclass(frozen=True)
class CsmcConfig:
    """CSMC (eq 49-50). ``q_c`` is not given in the paper: 0 < 1 − q_c T < 1."""

    c: tuple[float, float] = (15.0, 10.0)
    eps_c: tuple[float, float] = (0.01, 0.01)
    q_c: float = 50.0
    dt: float = 0.001

    def __post_init__(self) -> None:
        _store_positive_gains(self, "c", "eps_c")
        v.positive("dt", self.dt)
        _check_gao_rate(self.q_c, self.dt)


@dataclass(frozen=True)
class FtsmcConfig:
    """FTSMC (eq 51-52). ``literal_eq51`` selects the printed (unstable) eq (51) instead of
    the corrected form of math.md §5."""

    c1: tuple[float, float] = (15.0, 10.0)
    c2: tuple[float, float] = (0.05, 0.05)
    alpha: float = 0.5
    eps_c: tuple[float, float] = (0.01, 0.01)
    q_c: float = 50.0
    literal_eq51: bool = False
    dt: float = 0.001

    def __post_init__(self) -> None:
        _store_positive_gains(self, "c1", "c2", "eps_c")
        v.in_open_interval("alpha", self.alpha, 0.0, 1.0)
        v.positive("dt", self.dt)
        _check_gao_rate(self.q_c, self.dt)
        if not isinstance(self.literal_eq51, bool):
            raise v.ParameterError("literal_eq51", "true or false", self.literal_eq51)


def _store_joint_vector(cfg: object, name: str, check) -> np.ndarray:
    arr = check(name, getattr(cfg, name))
    object.__setattr__(cfg, name, (float(arr[0]), float(arr[1])))
    return np.array(arr)


def _store_positive_gains(cfg: object, *names: str) -> None:
    """Each of ``names`` checked as 2 numbers > 0 (hip, knee) and stored as a float pair."""
    for name in names:
        _store_joint_vector(cfg, name, v.per_joint_positive)


def _check_gao_rate(q_c: float, dt: float) -> None:
    rate = v.finite("q_c", q_c) * dt
    if not 0.0 < 1.0 - rate < 1.0:
        raise v.ParameterError("q_c", "0 < 1 - q_c*dt < 1", q_c)


class ControlLaw(Protocol):
    name: str
    signal_groups: tuple[str, ...]
    signals: np.ndarray

    def step(self, x: np.ndarray, ref: RefSample) -> np.ndarray: ...

    def reset(self) -> None: ...

    def update_config(self, config) -> None: ...


class _DiscreteSmc:
    """Shared plumbing: errors, nominal model terms, the signal table."""

    name: ClassVar[str]
    signal_groups: ClassVar[tuple[str, ...]]

    def __init__(self, model: DiscreteModel, dt: float, batch: int | None = None) -> None:
        if abs(model.dt - dt) > 1e-12:
            raise v.ParameterError("dt", "the law's dt equals the nominal model's dt",
                                   (dt, model.dt))
        self.model = model
        self.dt = dt
        self.batch = batch
        self._lead = lead_shape(batch)
        self.signals = np.zeros(self._lead + (len(self.signal_groups), 2))

    def reset(self) -> None:
        self.signals.fill(0.0)

    def _record(self, *rows: np.ndarray) -> None:
        """Store this step's internals, one row per group, in ``signal_groups`` order."""
        if self.batch is None:
            self.signals[:] = rows
        else:
            self.signals[:] = np.stack(rows, axis=-2)

    def _errors(self, x: np.ndarray, ref: RefSample) -> tuple[np.ndarray, np.ndarray]:
        """(e1, e2): position and velocity errors x_d(k) − x(k)."""
        return ref.q - x[..., :2], ref.dq - x[..., 2:]

    def _model_step(self, x: np.ndarray, ref: RefSample
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d(k+1) − f_q, q̇_d(k+1) − f_q̇, M̂(q)/T) of the nominal model
        x(k+1) = f(x) + b u (eq 7-10): what the torque must add to reach the reference next
        step, and the matrix it goes through."""
        f, mb = self.model.terms(x)
        return ref.q_next - f[..., :2], ref.dq_next - f[..., 2:], mb / self.dt


class _GaoReaching(_DiscreteSmc):
    """The baselines: u = M̂/T (eq + reach), with Gao's reaching term −(1 − q T) s + ε T sgn(s)
    (eq 50 and 52). A baseline gives its surface s and the equivalent term in :meth:`_terms`."""

    signal_groups = ("e1", "e2", "s", "u_eq", "u_sw", "u")

    def __init__(self, config: CsmcConfig | FtsmcConfig, model: DiscreteModel,
                 batch: int | None = None) -> None:
        super().__init__(model, config.dt, batch)
        self.update_config(config)

    def update_config(self, config: CsmcConfig | FtsmcConfig) -> None:
        self.config = config
        self.eps = np.array(config.eps_c)
        self.decay = 1.0 - config.q_c * config.dt

    def _reach(self, s: np.ndarray) -> np.ndarray:
        return -self.decay * s + self.eps * self.dt * np.sign(s)

    def _terms(self, e1: np.ndarray, e2: np.ndarray, nq: np.ndarray, ndq: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, eq, reach) of this law, given the errors and x_d(k+1) − f(x(k)) (its position
        and velocity parts)."""
        raise NotImplementedError

    def step(self, x: np.ndarray, ref: RefSample) -> np.ndarray:
        e1, e2 = self._errors(x, ref)
        nq, ndq, inv_cb = self._model_step(x, ref)
        s, eq, reach = self._terms(e1, e2, nq, ndq)
        u_eq = matvec(inv_cb, eq)
        u_sw = matvec(inv_cb, reach)
        u = u_eq + u_sw
        self._record(e1, e2, s, u_eq, u_sw, u)
        return u


class Afoftsmc(_DiscreteSmc):
    """Adaptive fractional-order fast-terminal SMC."""

    name = "afoftsmc"
    signal_groups = ("e1", "e2", "s", "frac", "u_eq", "u_sw", "u", "P")

    def __init__(self, config: AfoftsmcConfig, model: DiscreteModel,
                 batch: int | None = None) -> None:
        super().__init__(model, config.dt, batch)
        self.gl = GLOperator(config.lam, config.dt, config.memory, batch=batch)
        self._ms: np.ndarray | None = None          # running mean of s² (epsilon_scale)
        self.update_config(config)

    def update_config(self, config: AfoftsmcConfig) -> None:
        """New gains from the next step on; a new λ or L restarts the fractional memory."""
        if (config.lam, config.memory, config.dt) != (self.gl.order, self.gl.memory, self.gl.dt):
            self.gl = GLOperator(config.lam, config.dt, config.memory, batch=self.batch)
        self.config = config
        self.c1 = np.array(config.c1)
        self.c2 = np.array(config.c2)
        self.q = 1.0 - np.array(config.sigma) * config.dt
        self._ms_keep = math.exp(-config.dt / config.epsilon_window)

    def reset(self) -> None:
        super().reset()
        self.gl.reset()
        self._ms = None

    @property
    def epsilon_now(self) -> np.ndarray:
        """ε used at the last step, per joint: the fixed ε, or epsilon_scale · RMS(s)."""
        cfg = self.config
        if cfg.epsilon_scale > 0.0:
            ms = np.zeros(self._lead + (2,)) if self._ms is None else self._ms
            return cfg.epsilon_scale * np.sqrt(np.maximum(ms, EPSILON_FLOOR ** 2))
        return np.full(self._lead + (2,), cfg.epsilon)

    def _track_rms(self, s: np.ndarray) -> None:
        """S(k) = b S(k−1) + (1 − b) s², S(0) = s(0)²: kept at every step (also with
        epsilon_scale = 0, where it is unused) so that epsilon_scale can be switched on at run
        time."""
        if self._ms is None:
            self._ms = s * s
        else:
            self._ms = self._ms_keep * self._ms + (1.0 - self._ms_keep) * (s * s)

    def surface(self, e1: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s(k) = c1 e1 + e2 + c2 D^λ[sig^β(e1)](k) (eq 15); returns (s, D^λ term). Stores e1(k)."""
        frac = self.gl.push(sig(e1, self.config.beta))
        return self.c1 * e1 + e2 + self.c2 * frac, frac

    def reaching(self, s: np.ndarray, epsilon: np.ndarray | float | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """P Q s − T P Φ sig^α(s) of the adaptive reaching law (eq 19); returns (it, P).
        ``epsilon`` (per joint) replaces the configured ε (the adaptive ε of epsilon_scale)."""
        cfg = self.config
        abs_s = np.abs(s)
        ratio = np.minimum(abs_s / (cfg.epsilon if epsilon is None else epsilon), 1e6)
        p = -np.expm1(-ratio ** (2.0 * cfg.m))
        phi = cfg.delta * abs_s
        sig_alpha = np.sign(s) * abs_s ** cfg.alpha                    # sig^α(s)
        return p * self.q * s - cfg.dt * p * phi * sig_alpha, p

    def step(self, x: np.ndarray, ref: RefSample) -> np.ndarray:
        e1, e2 = self._errors(x, ref)
        s, frac = self.surface(e1, e2)
        nq, ndq, inv_c1b = self._model_step(x, ref)
        frac_eq = frac
        if self.config.predict_fractional:
            frac_eq = self.gl.peek(sig(nq, self.config.beta))
        u_eq = matvec(inv_c1b, self.c1 * nq + ndq + self.c2 * frac_eq)
        self._track_rms(s)
        if self.config.epsilon_scale > 0.0:
            reach, p = self.reaching(s, self.epsilon_now)
        else:
            reach, p = self.reaching(s)
        u_sw = -matvec(inv_c1b, reach)
        u = u_eq + u_sw
        self._record(e1, e2, s, frac, u_eq, u_sw, u, p)
        return u


class Csmc(_GaoReaching):
    """Conventional discrete SMC with Gao's reaching law (eq 49-50)."""

    name = "csmc"

    def update_config(self, config: CsmcConfig) -> None:
        super().update_config(config)
        self.c = np.array(config.c)

    def _terms(self, e1: np.ndarray, e2: np.ndarray, nq: np.ndarray, ndq: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.c * e1 + e2
        return s, self.c * nq + ndq, self._reach(s)


class Ftsmc(_GaoReaching):
    """Discrete fast-terminal SMC (eq 51-52), corrected (default) or as printed."""

    name = "ftsmc"

    def update_config(self, config: FtsmcConfig) -> None:
        super().update_config(config)
        self.c1 = np.array(config.c1)
        self.c2 = np.array(config.c2)

    def _terms(self, e1: np.ndarray, e2: np.ndarray, nq: np.ndarray, ndq: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.config
        terminal = self.c2 * sig(e1, cfg.alpha)
        s = self.c1 * e1 + e2 + terminal
        reach = self._reach(s)
        if cfg.literal_eq51:
            return s, self.c1 * nq + ndq, reach - self.c2 * sig(s, cfg.alpha)
        return s, self.c1 * nq + ndq + terminal, reach


@dataclass(frozen=True)
class LawConfigs:
    """The three laws' configs, so a run can switch law by name."""

    afoftsmc: AfoftsmcConfig = field(default_factory=AfoftsmcConfig)
    csmc: CsmcConfig = field(default_factory=CsmcConfig)
    ftsmc: FtsmcConfig = field(default_factory=FtsmcConfig)


def make_law(kind: str, model: DiscreteModel, configs: LawConfigs = LawConfigs(),
             batch: int | None = None) -> ControlLaw:
    """The law named ``kind``; ``batch`` = B: one law stepping B runs (module docstring)."""
    v.one_of("controller_type", kind, CONTROLLER_TYPES)
    if kind == "afoftsmc":
        return Afoftsmc(configs.afoftsmc, model, batch)
    if kind == "csmc":
        return Csmc(configs.csmc, model, batch)
    return Ftsmc(configs.ftsmc, model, batch)
