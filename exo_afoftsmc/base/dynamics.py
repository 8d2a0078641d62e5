"""Two-link swing-leg dynamics (eq 3) and its discrete models (eq 7-10).

One implementation serves both the simulated plant ("truth", with its own parameters) and
the controller's nominal model. Joint order is (hip, knee); q1 is the thigh's angle from the
downward vertical (+ forward), q2 the knee flexion (+ = shank backward, 0 = straight).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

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


class LegDynamics:
    """M(q) q̈ + C(q, q̇) q̇ + G(q) + B q̇ + K q = τ (eq 3, the model terms of math.md §1)."""

    def __init__(self, params: LegParams) -> None:
        p = params
        self.params = p
        self.a = p.I1 + p.m1 * p.lc1 ** 2 + p.m2 * p.l1 ** 2
        self.b = p.m2 * p.l1 * p.lc2
        self.d = p.I2 + p.m2 * p.lc2 ** 2
        self.g1 = p.g * (p.m1 * p.lc1 + p.m2 * p.l1)
        self.g2 = p.g * p.m2 * p.lc2
        self.damping = p.damping
        self.stiffness = p.stiffness

    def mass_terms(self, q2: float) -> tuple[float, float, float]:
        """(M11, M12, M22) of the symmetric inertia matrix M(q)."""
        bc = self.b * math.cos(q2)
        return self.a + self.d + 2.0 * bc, -(self.d + bc), self.d

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        m11, m12, m22 = self.mass_terms(float(q[1]))
        return np.array([[m11, m12], [m12, m22]])

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, q̇) in Christoffel form (Ṁ − 2C skew-symmetric)."""
        h = self.b * math.sin(float(q[1]))
        return h * np.array([[-dq[1], dq[1] - dq[0]], [dq[0], 0.0]])

    def coriolis_terms(self, q2: float, dq1: float, dq2: float) -> tuple[float, float]:
        """C(q, q̇) q̇ as two scalars."""
        h = self.b * math.sin(q2)
        return h * (dq2 * dq2 - 2.0 * dq1 * dq2), h * dq1 * dq1

    def gravity_terms(self, q1: float, q2: float) -> tuple[float, float]:
        """G(q) = ∂V/∂q."""
        s12 = self.g2 * math.sin(q1 - q2)
        return self.g1 * math.sin(q1) + s12, -s12

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.array(self.gravity_terms(float(q[0]), float(q[1])))

    def potential(self, q: np.ndarray) -> float:
        return -(self.g1 * math.cos(q[0]) + self.g2 * math.cos(q[0] - q[1]))

    def kinetic(self, q: np.ndarray, dq: np.ndarray) -> float:
        return 0.5 * float(dq @ self.mass_matrix(q) @ dq)

    def energy(self, x: np.ndarray) -> float:
        return self.kinetic(x[:2], x[2:]) + self.potential(x[:2])

    def acceleration(self, q1: float, q2: float, dq1: float, dq2: float,
                     tau1: float, tau2: float) -> tuple[float, float]:
        """q̈ = M⁻¹ (τ − C q̇ − G − B q̇ − K q), scalar arithmetic for the integrator.

        The RK4 plant evaluates this 4 × ``substeps`` times per period, so the terms of
        :meth:`mass_terms`, :meth:`coriolis_terms` and :meth:`gravity_terms` are written out
        here, in the same operations (results bit-identical to calling them).
        """
        b, d = self.b, self.d
        bc, h = b * math.cos(q2), b * math.sin(q2)
        m11, m12, m22 = self.a + d + 2.0 * bc, -(d + bc), d              # M(q)
        c1, c2 = h * (dq2 * dq2 - 2.0 * dq1 * dq2), h * dq1 * dq1        # C(q, q̇) q̇
        s12 = self.g2 * math.sin(q1 - q2)
        g1, g2 = self.g1 * math.sin(q1) + s12, -s12                       # G(q)
        (b1, b2), (k1, k2) = self.damping, self.stiffness
        r1 = tau1 - c1 - g1 - b1 * dq1 - k1 * q1
        r2 = tau2 - c2 - g2 - b2 * dq2 - k2 * q2
        det = m11 * m22 - m12 * m12
        return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def rk4_step(self, x: np.ndarray, tau: np.ndarray, dt: float, substeps: int) -> np.ndarray:
        """Integrate the continuous model over ``dt`` with τ held, RK4 with ``substeps``."""
        q1, q2, w1, w2 = np.asarray(x, dtype=float).tolist()
        t1, t2 = np.asarray(tau, dtype=float).tolist()
        h = dt / substeps
        half, sixth = 0.5 * h, h / 6.0
        acc = self.acceleration
        for _ in range(substeps):
            a1, b1 = acc(q1, q2, w1, w2, t1, t2)
            k2q1, k2q2 = w1 + half * a1, w2 + half * b1
            a2, b2 = acc(q1 + half * w1, q2 + half * w2, k2q1, k2q2, t1, t2)
            k3q1, k3q2 = w1 + half * a2, w2 + half * b2
            a3, b3 = acc(q1 + half * k2q1, q2 + half * k2q2, k3q1, k3q2, t1, t2)
            k4q1, k4q2 = w1 + h * a3, w2 + h * b3
            a4, b4 = acc(q1 + h * k3q1, q2 + h * k3q2, k4q1, k4q2, t1, t2)
            q1 += sixth * (w1 + 2.0 * k2q1 + 2.0 * k3q1 + k4q1)
            q2 += sixth * (w2 + 2.0 * k2q2 + 2.0 * k3q2 + k4q2)
            w1 += sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            w2 += sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        return np.array([q1, q2, w1, w2])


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
        return self._terms(x)

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x(k+1) of the nominal model without disturbance (eq 8 with d = 0); M_b⁻¹ u of the
        symmetric 2×2 M_b written out (a tenth of a LAPACK solve's time, per predicted period)."""
        f, mb = self.terms(x)
        (m11, m12), (_, m22) = mb.tolist()
        u1, u2 = float(u[0]), float(u[1])
        scale = self.dt / (m11 * m22 - m12 * m12)
        f[2] += scale * (m22 * u1 - m12 * u2)
        f[3] += scale * (m11 * u2 - m12 * u1)
        return f

    def _euler(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Explicit Euler: f = [q + T q̇; q̇ − T M⁻¹(C q̇ + G)], M_b = M(q)."""
        q1, q2, w1, w2 = np.asarray(x, dtype=float).tolist()
        T = self.dt
        dyn = self.dyn
        m11, m12, m22 = dyn.mass_terms(q2)
        c1, c2 = dyn.coriolis_terms(q2, w1, w2)
        g1, g2 = dyn.gravity_terms(q1, q2)
        r1, r2 = c1 + g1, c2 + g2
        det = m11 * m22 - m12 * m12
        f = np.array([q1 + T * w1, q2 + T * w2,
                      w1 - T * (m22 * r1 - m12 * r2) / det,
                      w2 - T * (m11 * r2 - m12 * r1) / det])
        return f, np.array([[m11, m12], [m12, m22]])

    def _lagrangian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Neuman–Tourassis discrete Lagrangian form (eq 5-7 as math.md §2 writes them)."""
        q1, q2, w1, w2 = np.asarray(x, dtype=float).tolist()
        T = self.dt
        dyn = self.dyn
        p1, p2 = q1 + T * w1, q2 + T * w2
        m11, m12, m22 = dyn.mass_terms(q2)
        n11, n12, n22 = dyn.mass_terms(p2)
        dq2 = p2 - q2
        if abs(dq2) > self._DIFF_EPS:
            d11, d12, d22 = ((n11 - m11) / dq2, (n12 - m12) / dq2, (n22 - m22) / dq2)
        else:
            sb = dyn.b * math.sin(q2)
            d11, d12, d22 = -2.0 * sb, sb, 0.0
        kappa2 = 0.5 * (d11 * w1 * w1 + 2.0 * d12 * w1 * w2 + d22 * w2 * w2)
        gd1 = self._discrete_gradient(lambda a: self._potential(a, q2), q1, p1,
                                      dyn.gravity_terms(q1, q2)[0])
        gd2 = self._discrete_gradient(lambda b: self._potential(p1, b), q2, p2,
                                      dyn.gravity_terms(p1, q2)[1])
        h1 = m11 * w1 + m12 * w2 - T * gd1
        h2 = m12 * w1 + m22 * w2 + T * kappa2 - T * gd2
        det = n11 * n22 - n12 * n12
        f = np.array([p1, p2, (n22 * h1 - n12 * h2) / det, (n11 * h2 - n12 * h1) / det])
        return f, np.array([[n11, n12], [n12, n22]])

    def _potential(self, q1: float, q2: float) -> float:
        return -(self.dyn.g1 * math.cos(q1) + self.dyn.g2 * math.cos(q1 - q2))

    def _discrete_gradient(self, fn, a: float, b: float, analytic: float) -> float:
        if abs(b - a) > self._DIFF_EPS:
            return (fn(b) - fn(a)) / (b - a)
        return analytic
