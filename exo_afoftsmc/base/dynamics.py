"""Two-link swing-leg dynamics (eq 3) and its discrete models (eq 7-10).

One implementation serves both the simulated plant ("truth", with its own parameters) and
the controller's nominal model. Joint order is (hip, knee); q1 is the thigh's angle from the
downward vertical (+ forward), q2 the knee flexion (+ = shank backward, 0 = straight).
"""
from __future__ import annotations

import math
import types
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from exo_afoftsmc.base import validation as v

GRAVITY = 9.81


@dataclass(frozen=True)
class LegParams:
    """Physical parameters of thigh (1) and shank+foot (2); SI units.

    ``damping`` and ``stiffness`` are passive joint terms B q̇ and K q that only a plant
    ("truth") should carry: the paper's nominal model has neither.
    """

    m1: float = 7.26
    l1: float = 0.444
    lc1: float = 0.192
    I1: float = 0.150
    m2: float = 4.43
    l2: float = 0.446
    lc2: float = 0.270
    I2: float = 0.153
    g: float = GRAVITY
    damping: tuple[float, float] = (0.0, 0.0)
    stiffness: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("m1", "l1", "lc1", "I1", "m2", "l2", "lc2", "I2"):
            v.positive(name, getattr(self, name))
        v.non_negative("g", self.g)
        for name in ("damping", "stiffness"):
            arr = v.per_joint(name, getattr(self, name))
            if np.any(arr < 0):
                raise v.ParameterError(name, "every entry >= 0", getattr(self, name))
            object.__setattr__(self, name, (float(arr[0]), float(arr[1])))

    @classmethod
    def anthropometric(cls, height: float = 1.814, mass: float = 72.6,
                       exo_thigh_mass: float = 0.0, exo_shank_mass: float = 0.0) -> "LegParams":
        """Winter's segment tables for a subject of ``height`` m and ``mass`` kg (math.md §1).

        Optional exoskeleton links are uniform rods along the thigh and shank, lumped into
        the segment's mass, COM and inertia.
        """
        v.positive("height", height)
        v.positive("mass", mass)
        v.non_negative("exo_thigh_mass", exo_thigh_mass)
        v.non_negative("exo_shank_mass", exo_shank_mass)
        l1, l2 = 0.245 * height, 0.246 * height
        m1, m2 = 0.100 * mass, 0.061 * mass
        lc1, lc2 = 0.433 * l1, 0.606 * l2
        seg1 = _with_rod(m1, lc1, m1 * (0.323 * l1) ** 2, exo_thigh_mass, l1)
        seg2 = _with_rod(m2, lc2, m2 * (0.416 * l2) ** 2, exo_shank_mass, l2)
        return cls(m1=seg1[0], l1=l1, lc1=seg1[1], I1=seg1[2],
                   m2=seg2[0], l2=l2, lc2=seg2[1], I2=seg2[2])

    def scaled(self, mass: float = 1.0, inertia: float = 1.0, com: float = 1.0) -> "LegParams":
        """A copy with masses, COM inertias and COM distances multiplied (model mismatch)."""
        v.positive("mass_scale", mass)
        v.positive("inertia_scale", inertia)
        v.positive("com_scale", com)
        return replace(self, m1=self.m1 * mass, m2=self.m2 * mass, I1=self.I1 * inertia,
                       I2=self.I2 * inertia, lc1=self.lc1 * com, lc2=self.lc2 * com)


def _with_rod(m: float, lc: float, inertia: float, rod_mass: float,
              length: float) -> tuple[float, float, float]:
    if rod_mass == 0.0:
        return m, lc, inertia
    total = m + rod_mass
    com = (m * lc + rod_mass * length / 2.0) / total
    i_total = (inertia + m * (lc - com) ** 2
               + rod_mass * length ** 2 / 12.0 + rod_mass * (length / 2.0 - com) ** 2)
    return total, com, i_total


def _acceleration(a, b, d, g1, g2, bd1, bd2, k1, k2, q1, q2, dq1, dq2, tau1, tau2):
    """q̈ = M⁻¹ (τ − C q̇ − G − B q̇ − K q) of eq 3, for one leg of coefficients a, b, d, g1,
    g2 (:meth:`LegDynamics._set_coefficients`), damping bd and stiffness k.

    The formula is written once; :func:`_bound` gives it its ``sin``/``cos``: math's for
    floats, numpy's for (B,) arrays, and math's again inside the compiled batch kernel. The
    terms are those of :meth:`LegDynamics.mass_terms`, :meth:`~LegDynamics.coriolis_terms`
    and :meth:`~LegDynamics.gravity_terms`, in the same operations."""
    bc, h = b * cos(q2), b * sin(q2)                                  # noqa: F821 - bound
    m11, m12, m22 = a + d + 2.0 * bc, -(d + bc), d                    # M(q)
    c1, c2 = h * (dq2 * dq2 - 2.0 * dq1 * dq2), h * dq1 * dq1         # C(q, q̇) q̇
    s12 = g2 * sin(q1 - q2)                                           # noqa: F821 - bound
    gq1, gq2 = g1 * sin(q1) + s12, -s12                               # noqa: F821 - G(q)
    r1 = tau1 - c1 - gq1 - bd1 * dq1 - k1 * q1
    r2 = tau2 - c2 - gq2 - bd2 * dq2 - k2 * q2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def _rk4(a, b, d, g1, g2, bd1, bd2, k1, k2, q1, q2, w1, w2, t1, t2, h, substeps):
    """``substeps`` classic RK4 steps of length h of one leg with τ = (t1, t2) held; the state
    after them. ``acceleration`` is bound by :func:`_bound` (the formula of its flavour)."""
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(substeps):
        a1, b1 = acceleration(a, b, d, g1, g2, bd1, bd2, k1, k2,           # noqa: F821
                              q1, q2, w1, w2, t1, t2)
        k2q1, k2q2 = w1 + half * a1, w2 + half * b1
        a2, b2 = acceleration(a, b, d, g1, g2, bd1, bd2, k1, k2,           # noqa: F821
                              q1 + half * w1, q2 + half * w2, k2q1, k2q2, t1, t2)
        k3q1, k3q2 = w1 + half * a2, w2 + half * b2
        a3, b3 = acceleration(a, b, d, g1, g2, bd1, bd2, k1, k2,           # noqa: F821
                              q1 + half * k2q1, q2 + half * k2q2, k3q1, k3q2, t1, t2)
        k4q1, k4q2 = w1 + h * a3, w2 + h * b3
        a4, b4 = acceleration(a, b, d, g1, g2, bd1, bd2, k1, k2,           # noqa: F821
                              q1 + h * k3q1, q2 + h * k3q2, k4q1, k4q2, t1, t2)
        q1 = q1 + sixth * (w1 + 2.0 * k2q1 + 2.0 * k3q1 + k4q1)
        q2 = q2 + sixth * (w2 + 2.0 * k2q2 + 2.0 * k3q2 + k4q2)
        w1 = w1 + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        w2 = w2 + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    return q1, q2, w1, w2


def _bound(fn, **names):
    """``fn`` with the global ``names`` bound to these values (one source, several flavours)."""
    return types.FunctionType(fn.__code__, {**fn.__globals__, **names}, fn.__name__,
                              fn.__defaults__, fn.__closure__)


_ACC_FLOATS = _bound(_acceleration, sin=math.sin, cos=math.cos)
_RK4_FLOATS = _bound(_rk4, acceleration=_ACC_FLOATS)
_ACC_ARRAYS = _bound(_acceleration, sin=np.sin, cos=np.cos)
_RK4_ARRAYS = _bound(_rk4, acceleration=_ACC_ARRAYS)


def _compiled_rk4_rows():
    """The batch RK4 compiled by numba (the same :func:`_rk4` and :func:`_acceleration`, a
    loop over the runs around them), or None without numba. Compiled on first use and cached
    on disk, so a process pays the compilation once per install."""
    try:
        import numba
    except ImportError:
        return None
    acc = numba.njit(cache=True)(_bound(_acceleration, sin=math.sin, cos=math.cos))
    rk4 = numba.njit(cache=True)(_bound(_rk4, acceleration=acc))

    def rows(coef, x, tau, h, substeps):
        out = np.empty_like(x)
        for i in range(x.shape[0]):
            c = coef[i]
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = rk4(
                c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8],
                x[i, 0], x[i, 1], x[i, 2], x[i, 3], tau[i, 0], tau[i, 1], h[i], substeps)
        return out

    return numba.njit(cache=True)(rows)


_RK4_ROWS = None
_RK4_ROWS_LOADED = False


def compiled_rk4():
    """The compiled batch RK4 (loaded once per process; None without numba). A process that
    forks workers can load it first, so that they inherit it instead of each loading it."""
    global _RK4_ROWS, _RK4_ROWS_LOADED
    if not _RK4_ROWS_LOADED:
        _RK4_ROWS, _RK4_ROWS_LOADED = _compiled_rk4_rows(), True
    return _RK4_ROWS


class _Floats:
    """One state as Python floats (math.sin): the nodes' fast path."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)

    @staticmethod
    def columns(x) -> list[float]:
        return np.asarray(x, dtype=float).tolist()

    @staticmethod
    def stack(*columns: float) -> np.ndarray:
        return np.array(columns)

    @staticmethod
    def matrix(m11: float, m12: float, m22: float) -> np.ndarray:
        return np.array([[m11, m12], [m12, m22]])

    @staticmethod
    def select(condition: bool, a: float, b: float) -> float:
        return a if condition else b


class _Arrays:
    """A batch of states along leading axes (numpy, elementwise: no reduction across runs)."""

    sin = np.sin
    cos = np.cos

    @staticmethod
    def columns(x) -> list[np.ndarray]:
        x = np.asarray(x, dtype=float)
        return [x[..., i] for i in range(x.shape[-1])]

    @staticmethod
    def stack(*columns: np.ndarray) -> np.ndarray:
        out = np.empty(np.broadcast_shapes(*(np.shape(c) for c in columns)) + (len(columns),))
        for i, column in enumerate(columns):
            out[..., i] = column
        return out

    @staticmethod
    def matrix(m11: np.ndarray, m12: np.ndarray, m22: np.ndarray) -> np.ndarray:
        out = np.empty(np.broadcast_shapes(np.shape(m11), np.shape(m12), np.shape(m22)) + (2, 2))
        out[..., 0, 0] = m11
        out[..., 0, 1] = m12
        out[..., 1, 0] = m12
        out[..., 1, 1] = m22
        return out

    select = staticmethod(np.where)


def _kind(x: np.ndarray):
    """:class:`_Floats` for one state (4,), :class:`_Arrays` for a batch (..., 4)."""
    return _Floats if (x.ndim if isinstance(x, np.ndarray) else np.ndim(x)) == 1 else _Arrays


class LegDynamics:
    """M(q) q̈ + C(q, q̇) q̇ + G(q) + B q̇ + K q = τ (eq 3, the model terms of math.md §1).

    Built from one :class:`LegParams` its coefficients are floats and its methods take one
    state; :meth:`batch` builds it from one LegParams per run, with coefficients of shape (B,),
    and :meth:`acceleration` / :meth:`rk4_step` then take (B,) operands / (B, 4) states: the
    same formulas, on numpy arrays.
    """

    def __init__(self, params: LegParams) -> None:
        self.params = params
        self._set_coefficients(params, _Floats)

    @classmethod
    def batch(cls, params: Sequence[LegParams]) -> "LegDynamics":
        """The legs of B runs, one :class:`LegParams` each, integrated together."""
        params = tuple(params)
        if not params or not all(isinstance(p, LegParams) for p in params):
            raise v.ParameterError("params", "a non-empty sequence of LegParams", params)
        leg = cls.__new__(cls)
        leg.params = params
        fields = {name: np.array([getattr(p, name) for p in params], dtype=float)
                  for name in ("m1", "l1", "lc1", "I1", "m2", "l2", "lc2", "I2", "g")}
        damping = np.array([p.damping for p in params], dtype=float)
        stiffness = np.array([p.stiffness for p in params], dtype=float)
        stacked = SimpleNamespace(**fields, damping=(damping[:, 0], damping[:, 1]),
                                  stiffness=(stiffness[:, 0], stiffness[:, 1]))
        leg._set_coefficients(stacked, _Arrays)
        return leg

    def _set_coefficients(self, p, kind) -> None:
        self.a = p.I1 + p.m1 * p.lc1 ** 2 + p.m2 * p.l1 ** 2
        self.b = p.m2 * p.l1 * p.lc2
        self.d = p.I2 + p.m2 * p.lc2 ** 2
        self.g1 = p.g * (p.m1 * p.lc1 + p.m2 * p.l1)
        self.g2 = p.g * p.m2 * p.lc2
        self.damping = p.damping
        self.stiffness = p.stiffness
        (bd1, bd2), (k1, k2) = p.damping, p.stiffness
        self._coef = (self.a, self.b, self.d, self.g1, self.g2, bd1, bd2, k1, k2)
        self._kind = kind
        self._sin, self._cos = kind.sin, kind.cos

    @property
    def size(self) -> int | None:
        """B for a batch of legs, None for one leg."""
        return None if self._kind is _Floats else len(self.params)

    def mass_terms(self, q2, cos=math.cos) -> tuple:
        """(M11, M12, M22) of the symmetric inertia matrix M(q) (``cos``: np.cos for arrays)."""
        bc = self.b * cos(q2)
        return self.a + self.d + 2.0 * bc, -(self.d + bc), self.d

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        m11, m12, m22 = self.mass_terms(float(q[1]))
        return np.array([[m11, m12], [m12, m22]])

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, q̇) in Christoffel form (Ṁ − 2C skew-symmetric)."""
        h = self.b * math.sin(float(q[1]))
        return h * np.array([[-dq[1], dq[1] - dq[0]], [dq[0], 0.0]])

    def coriolis_terms(self, q2, dq1, dq2, sin=math.sin) -> tuple:
        """C(q, q̇) q̇ as two scalars (or arrays, with ``sin`` = np.sin)."""
        h = self.b * sin(q2)
        return h * (dq2 * dq2 - 2.0 * dq1 * dq2), h * dq1 * dq1

    def gravity_terms(self, q1, q2, sin=math.sin) -> tuple:
        """G(q) = ∂V/∂q."""
        s12 = self.g2 * sin(q1 - q2)
        return self.g1 * sin(q1) + s12, -s12

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.array(self.gravity_terms(float(q[0]), float(q[1])))

    def potential(self, q: np.ndarray) -> float:
        return -(self.g1 * math.cos(q[0]) + self.g2 * math.cos(q[0] - q[1]))

    def kinetic(self, q: np.ndarray, dq: np.ndarray) -> float:
        return 0.5 * float(dq @ self.mass_matrix(q) @ dq)

    def energy(self, x: np.ndarray) -> float:
        return self.kinetic(x[:2], x[2:]) + self.potential(x[:2])

    def _coefficients(self) -> tuple:
        """The coefficients :func:`_acceleration` takes, in its order."""
        return self._coef

    def acceleration(self, q1, q2, dq1, dq2, tau1, tau2) -> tuple:
        """q̈ = M⁻¹ (τ − C q̇ − G − B q̇ − K q) (:func:`_acceleration`), floats for one leg, (B,)
        arrays for a batch."""
        acc = _ACC_FLOATS if self._kind is _Floats else _ACC_ARRAYS
        return acc(*self._coefficients(), q1, q2, dq1, dq2, tau1, tau2)

    def rk4_step(self, x: np.ndarray, tau: np.ndarray, dt, substeps: int) -> np.ndarray:
        """Integrate the continuous model over ``dt`` with τ held, RK4 with ``substeps``.

        One leg: ``x`` (4,), ``tau`` (2,), Python floats. A batch: ``x`` (B, 4), ``tau``
        (B, 2), ``dt`` a float or (B,): each row integrated exactly as the one-leg call
        would, by the numba-compiled kernel when numba is installed, else in numpy arrays."""
        if self._kind is _Floats:
            q1, q2, w1, w2 = np.asarray(x, dtype=float).tolist()
            t1, t2 = np.asarray(tau, dtype=float).tolist()
            return np.array(_RK4_FLOATS(*self._coefficients(), q1, q2, w1, w2, t1, t2,
                                        dt / substeps, substeps))
        x = np.array(x, dtype=float)
        tau = np.array(tau, dtype=float)
        h = np.broadcast_to(np.asarray(dt, dtype=float) / substeps, (x.shape[0],))
        kernel = compiled_rk4() if x.ndim == 2 else None
        if kernel is not None:
            # fresh C-contiguous writable float arrays: one signature, compiled once
            coef = np.array(np.broadcast_to(
                np.stack(np.broadcast_arrays(*self._coefficients()), axis=-1), (x.shape[0], 9)))
            return kernel(coef, x, tau, np.array(h), int(substeps))
        return _Arrays.stack(*_RK4_ARRAYS(*self._coefficients(), *_Arrays.columns(x),
                                          *_Arrays.columns(tau), h, substeps))


DISCRETIZATIONS = ("euler", "lagrangian")


@dataclass(frozen=True)
class DiscreteModelConfig:
    """The controller's nominal discrete model: method and sampling period T."""

    dt: float = 0.001
    method: str = "euler"
    params: LegParams = field(default_factory=LegParams)

    def __post_init__(self) -> None:
        v.positive("dt", self.dt)
        v.one_of("discretization", self.method, DISCRETIZATIONS)


class DiscreteModel:
    """x(k+1) = f(k) + b(k) u(k) with b(k) = [0; T M_b⁻¹] (eq 8-10, corrected in math.md §2).

    :meth:`terms` returns f(k) and M_b, so that [C1 b(k)]⁻¹ = M_b / T for any C1 = [c I].
    """

    _DIFF_EPS = 1e-9

    def __init__(self, config: DiscreteModelConfig) -> None:
        self.config = config
        self.dt = config.dt
        self.dyn = LegDynamics(config.params)
        self._terms = self._euler if config.method == "euler" else self._lagrangian

    def terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f(k), M_b(k)) at x(k): f (4,) and M_b (2, 2) for one state x (4,); f (..., 4) and
        M_b (..., 2, 2) for a batch x (..., 4), each row as its one-state call."""
        kind = _kind(x)
        p1, p2, w1, w2, mb = self._terms(kind.columns(x), kind)
        return kind.stack(p1, p2, w1, w2), kind.matrix(*mb)

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x(k+1) of the nominal model without disturbance (eq 8 with d = 0); M_b⁻¹ u of the
        symmetric 2×2 M_b written out (a tenth of a LAPACK solve's time, per predicted period).
        One state x (4,), u (2,), or a batch x (..., 4), u (..., 2)."""
        kind = _kind(x)
        p1, p2, w1, w2, (m11, m12, m22) = self._terms(kind.columns(x), kind)
        u1, u2 = kind.columns(u)
        scale = self.dt / (m11 * m22 - m12 * m12)
        return kind.stack(p1, p2, w1 + scale * (m22 * u1 - m12 * u2),
                          w2 + scale * (m11 * u2 - m12 * u1))

    def _euler(self, x: list, kind) -> tuple:
        """Explicit Euler: f = [q + T q̇; q̇ − T M⁻¹(C q̇ + G)], M_b = M(q)."""
        q1, q2, w1, w2 = x
        T = self.dt
        dyn = self.dyn
        m11, m12, m22 = dyn.mass_terms(q2, kind.cos)
        c1, c2 = dyn.coriolis_terms(q2, w1, w2, kind.sin)
        g1, g2 = dyn.gravity_terms(q1, q2, kind.sin)
        r1, r2 = c1 + g1, c2 + g2
        det = m11 * m22 - m12 * m12
        return (q1 + T * w1, q2 + T * w2, w1 - T * (m22 * r1 - m12 * r2) / det,
                w2 - T * (m11 * r2 - m12 * r1) / det, (m11, m12, m22))

    def _lagrangian(self, x: list, kind) -> tuple:
        """Neuman–Tourassis discrete Lagrangian form (eq 5-7 as math.md §2 writes them).

        Each difference quotient falls back to its derivative where its step is below
        ``_DIFF_EPS``, per element for a batch (both branches evaluated, one selected)."""
        q1, q2, w1, w2 = x
        T = self.dt
        dyn = self.dyn
        p1, p2 = q1 + T * w1, q2 + T * w2
        m11, m12, m22 = dyn.mass_terms(q2, kind.cos)
        n11, n12, n22 = dyn.mass_terms(p2, kind.cos)
        dq2 = p2 - q2
        big = abs(dq2) > self._DIFF_EPS
        step = kind.select(big, dq2, 1.0)
        sb = dyn.b * kind.sin(q2)
        d11 = kind.select(big, (n11 - m11) / step, -2.0 * sb)
        d12 = kind.select(big, (n12 - m12) / step, sb)
        d22 = kind.select(big, (n22 - m22) / step, 0.0)
        kappa2 = 0.5 * (d11 * w1 * w1 + 2.0 * d12 * w1 * w2 + d22 * w2 * w2)
        v_mid = self._potential(p1, q2, kind)
        gd1 = self._discrete_gradient(kind, self._potential(q1, q2, kind), v_mid, q1, p1,
                                      dyn.gravity_terms(q1, q2, kind.sin)[0])
        gd2 = self._discrete_gradient(kind, v_mid, self._potential(p1, p2, kind), q2, p2,
                                      dyn.gravity_terms(p1, q2, kind.sin)[1])
        h1 = m11 * w1 + m12 * w2 - T * gd1
        h2 = m12 * w1 + m22 * w2 + T * kappa2 - T * gd2
        det = n11 * n22 - n12 * n12
        return (p1, p2, (n22 * h1 - n12 * h2) / det, (n11 * h2 - n12 * h1) / det,
                (n11, n12, n22))

    def _potential(self, q1, q2, kind):
        return -(self.dyn.g1 * kind.cos(q1) + self.dyn.g2 * kind.cos(q1 - q2))

    def _discrete_gradient(self, kind, va, vb, a, b, analytic):
        """(V(b) − V(a)) / (b − a), or ``analytic`` where |b − a| <= ``_DIFF_EPS``."""
        big = abs(b - a) > self._DIFF_EPS
        return kind.select(big, (vb - va) / kind.select(big, b - a, 1.0), analytic)
