"""Dynamics (eq 3) and discrete models (eq 7-10): structure, energy, gravity, consistency."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.dynamics import DiscreteModel, DiscreteModelConfig, LegDynamics, LegParams

# The written-out M, C q̇, G of math.md §1 that the control-law tests use too.
from leg_oracle import leg_terms

RNG = np.random.default_rng(7)


def random_states(n=50):
    q = RNG.uniform([-0.6, -0.05], [1.5, 2.2], size=(n, 2))
    dq = RNG.uniform(-6, 6, size=(n, 2))
    return q, dq


def test_anthropometric_defaults_follow_winter():
    p = LegParams.anthropometric(1.814, 72.6)
    assert p.m1 == pytest.approx(7.26)
    assert p.l1 == pytest.approx(0.4444, abs=1e-3)
    assert p.lc1 == pytest.approx(0.433 * 0.245 * 1.814)
    assert p.I1 == pytest.approx(7.26 * (0.323 * 0.245 * 1.814) ** 2)
    assert p.m2 == pytest.approx(0.061 * 72.6)
    assert p.lc2 == pytest.approx(0.606 * 0.246 * 1.814)
    assert p.I2 == pytest.approx(0.061 * 72.6 * (0.416 * 0.246 * 1.814) ** 2)
    default = LegParams()
    for name in ("m1", "l1", "lc1", "I1", "m2", "l2", "lc2", "I2"):
        assert getattr(default, name) == pytest.approx(getattr(p, name), rel=5e-3), name


def test_exoskeleton_rods_add_mass_and_inertia():
    human = LegParams.anthropometric()
    worn = LegParams.anthropometric(exo_thigh_mass=2.0, exo_shank_mass=1.5)
    assert worn.m1 == pytest.approx(human.m1 + 2.0)
    assert worn.m2 == pytest.approx(human.m2 + 1.5)
    rod_com = human.l1 / 2
    assert worn.lc1 == pytest.approx((human.m1 * human.lc1 + 2.0 * rod_com) / worn.m1)
    parallel = (human.I1 + human.m1 * (human.lc1 - worn.lc1) ** 2
                + 2.0 * human.l1 ** 2 / 12 + 2.0 * (rod_com - worn.lc1) ** 2)
    assert worn.I1 == pytest.approx(parallel)


def test_mass_matrix_symmetric_positive_definite():
    dyn = LegDynamics(LegParams())
    for q, _ in zip(*random_states()):
        M = dyn.mass_matrix(q)
        assert M[0, 1] == M[1, 0]
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_mdot_minus_2c_is_skew_symmetric():
    dyn = LegDynamics(LegParams())
    h = 1e-6
    for q, dq in zip(*random_states()):
        mdot = (dyn.mass_matrix(q + h * dq) - dyn.mass_matrix(q - h * dq)) / (2 * h)
        N = mdot - 2 * dyn.coriolis_matrix(q, dq)
        np.testing.assert_allclose(N, -N.T, atol=1e-6)


def test_coriolis_terms_match_matrix_and_lagrange_equations():
    dyn = LegDynamics(LegParams())
    for q, dq in zip(*random_states(10)):
        np.testing.assert_allclose(dyn.coriolis_terms(q[1], dq[0], dq[1]),
                                   dyn.coriolis_matrix(q, dq) @ dq, atol=1e-12)
        # C q̇ = Ṁ q̇ − ∂T/∂q (Lagrange), by finite differences of M
        h = 1e-6
        mdot = (dyn.mass_matrix(q + h * dq) - dyn.mass_matrix(q - h * dq)) / (2 * h)
        dT = np.array([(dyn.kinetic(q + h * e, dq) - dyn.kinetic(q - h * e, dq)) / (2 * h)
                       for e in np.eye(2)])
        np.testing.assert_allclose(dyn.coriolis_matrix(q, dq) @ dq, mdot @ dq - dT, atol=1e-5)


def test_gravity_is_gradient_of_potential_and_zero_hanging_straight():
    dyn = LegDynamics(LegParams())
    np.testing.assert_allclose(dyn.gravity(np.zeros(2)), 0.0, atol=1e-15)
    h = 1e-6
    for q, _ in zip(*random_states(10)):
        grad = [(dyn.potential(q + h * e) - dyn.potential(q - h * e)) / (2 * h) for e in np.eye(2)]
        np.testing.assert_allclose(dyn.gravity(q), grad, atol=1e-6)
    # thigh horizontal forward, knee straight: gravity pulls the hip back with the whole leg
    p = dyn.params
    expected = p.g * (p.m1 * p.lc1 + p.m2 * (p.l1 + p.lc2))
    assert dyn.gravity(np.array([math.pi / 2, 0.0]))[0] == pytest.approx(expected)


def test_rk4_conserves_energy_without_torque_or_damping():
    dyn = LegDynamics(LegParams())
    x = np.array([0.6, 0.8, 0.0, 0.0])
    e0 = dyn.energy(x)
    scale = abs(dyn.potential(np.zeros(2)))
    for _ in range(2000):
        x = dyn.rk4_step(x, np.zeros(2), 0.001, 10)
    assert abs(dyn.energy(x) - e0) < 1e-8 * scale
    assert np.ptp([x[0], 0.6]) > 0.0


def test_damping_dissipates_energy():
    params = LegParams(damping=(1.0, 0.5))
    dyn = LegDynamics(params)
    x = np.array([0.6, 0.8, 0.0, 0.0])
    e0 = dyn.energy(x)
    for _ in range(1000):
        x = dyn.rk4_step(x, np.zeros(2), 0.001, 10)
    assert dyn.energy(x) < e0 - 0.01


@pytest.mark.parametrize("method", ["euler", "lagrangian"])
def test_discrete_models_agree_with_continuous_dynamics(method):
    model = DiscreteModel(DiscreteModelConfig(dt=0.001, method=method))
    dyn = model.dyn
    for q, dq in zip(*random_states(10)):
        x = np.r_[q, dq]
        u = RNG.uniform(-20, 20, 2)
        truth = dyn.rk4_step(x, u, 0.001, 20)
        pred = model.predict(x, u)
        np.testing.assert_allclose(pred[:2], x[:2] + 0.001 * x[2:], atol=1e-15)
        np.testing.assert_allclose(pred[2:], truth[2:], atol=0.02)
        ddq = np.array(dyn.acceleration(*q, *dq, *u))
        np.testing.assert_allclose((pred[2:] - dq) / 0.001, ddq, rtol=0.05, atol=1.0)


def test_euler_model_is_the_explicit_euler_step_of_eq3():
    """x(k+1) = [q + T q̇; q̇ + T M⁻¹(u − C q̇ − G)] with M, C q̇, G written out from math.md §1
    (leg_oracle), not from the model under test."""
    model = DiscreteModel(DiscreteModelConfig(dt=0.001, method="euler"))
    for q, dq in zip(*random_states(10)):
        x = np.r_[q, dq]
        u = RNG.uniform(-30, 30, 2)
        M, cq, G = leg_terms(model.config.params, x)
        expected = np.r_[q + 0.001 * dq, dq + 0.001 * np.linalg.solve(M, u - cq - G)]
        np.testing.assert_allclose(model.predict(x, u), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("method", ["euler", "lagrangian"])
def test_the_torque_enters_through_T_times_the_inverse_mass_matrix(method):
    """x(k+1)(u) − x(k+1)(0) = [0; T M⁻¹ u] (eq 8-10), M from math.md §1 (leg_oracle) at q(k) for
    explicit Euler and at q(k+1) = q + T q̇ for the discrete Lagrangian form (eq 7)."""
    model = DiscreteModel(DiscreteModelConfig(dt=0.001, method=method))
    for q, dq in zip(*random_states(10)):
        x = np.r_[q, dq]
        u = RNG.uniform(-30, 30, 2)
        at = x if method == "euler" else np.r_[q + 0.001 * dq, dq]
        M, _, _ = leg_terms(model.config.params, at)
        np.testing.assert_allclose(model.predict(x, u) - model.predict(x, np.zeros(2)),
                                   np.r_[0.0, 0.0, 0.001 * np.linalg.solve(M, u)],
                                   rtol=1e-9, atol=1e-12)


def test_lagrangian_form_conserves_energy_better_than_nothing_and_is_stable():
    model = DiscreteModel(DiscreteModelConfig(method="lagrangian"))
    x = np.array([0.6, 0.8, 0.0, 0.0])
    e0 = model.dyn.energy(x)
    for _ in range(3000):
        x = model.predict(x, np.zeros(2))
    assert abs(model.dyn.energy(x) - e0) < 0.05 * abs(e0)


@pytest.mark.parametrize("field,value", [("m1", 0.0), ("lc2", -0.1), ("I1", float("nan"))])
def test_bad_leg_parameters_are_refused_by_name(field, value):
    with pytest.raises(ParameterError, match=field):
        LegParams(**{field: value})


def test_bad_discretization_refused():
    with pytest.raises(ParameterError, match="discretization"):
        DiscreteModelConfig(method="rk4")
    with pytest.raises(ParameterError, match="dt"):
        DiscreteModelConfig(dt=0.0)


def batch_states(n=400):
    """Random states, with rows whose velocities make the Lagrangian form's difference quotients
    fall back to derivatives (|T q̇| <= 1e-9) next to rows that take the quotients."""
    q, dq = random_states(n)
    x = np.column_stack((q, dq))
    x[::5, 3] = 0.0
    x[1::7, 2] = 1e-9
    x[2::9, 2:] = 0.0
    x[3::11, 3] = -2e-7
    return x


#: numpy's sin/cos give libm's bits here, so batch rows are bit-identical to one-state calls.
SAME_TRIG = all(np.sin(a) == math.sin(a) and np.cos(a) == math.cos(a)
                for a in np.linspace(-7.0, 7.0, 1001))


@pytest.mark.parametrize("method", ["euler", "lagrangian"])
def test_batch_terms_and_predict_are_the_one_state_calls_row_by_row(method):
    model = DiscreteModel(DiscreteModelConfig(dt=0.001, method=method))
    x = batch_states()
    u = RNG.uniform(-40, 40, (len(x), 2))
    f, mb = model.terms(x)
    pred = model.predict(x, u)
    assert f.shape == (len(x), 4) and mb.shape == (len(x), 2, 2) and pred.shape == (len(x), 4)
    one = [model.terms(row) for row in x]
    np.testing.assert_allclose(f, [t[0] for t in one], rtol=0, atol=1e-12)
    np.testing.assert_allclose(mb, [t[1] for t in one], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pred, [model.predict(a, b) for a, b in zip(x, u)], rtol=0,
                               atol=1e-12)
    if SAME_TRIG:
        assert np.array_equal(f, [t[0] for t in one])
        assert np.array_equal(mb, [t[1] for t in one])
        assert np.array_equal(pred, [model.predict(a, b) for a, b in zip(x, u)])


def test_each_lagrangian_row_takes_its_own_difference_quotient_branch():
    """Row 0 has q̇2 = 0 (the M difference quotient falls back to ∂M/∂q2 = [-2b sin q2, b sin q2,
    0]), row 1 a q̇2 that takes the quotient: in one batch each matches its one-state call, and
    the fallback rows match the quotient's limit (a tiny step above the threshold: a wrong
    fallback, e.g. ∂M/∂q2 = 0, would be off by ~3e-4)."""
    model = DiscreteModel(DiscreteModelConfig(dt=0.001, method="lagrangian"))
    x = np.array([[0.4, 0.9, 1.5, 0.0], [0.4, 0.9, 1.5, 2.0], [0.4, 0.9, 0.0, 0.0]])
    f, mb = model.terms(x)
    for i in range(3):
        np.testing.assert_allclose(f[i], model.terms(x[i])[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(mb[i], model.terms(x[i])[1], rtol=0, atol=1e-12)
    near = model.terms(np.array([[0.4, 0.9, 1.5, 2e-6], [0.4, 0.9, 2e-6, 2e-6]]))[0]
    np.testing.assert_allclose(f[0], near[0], atol=1e-5)    # the velocities differ by 2e-6
    np.testing.assert_allclose(f[2], near[1], atol=1e-5)
    assert np.all(np.isfinite(f))


@pytest.mark.parametrize("method", ["euler", "lagrangian"])
def test_a_batch_row_does_not_depend_on_its_companions(method):
    model = DiscreteModel(DiscreteModelConfig(dt=0.001, method=method))
    x = batch_states(64)
    u = RNG.uniform(-40, 40, (64, 2))
    full = model.predict(x, u)
    for lo, hi in ((0, 1), (5, 8), (13, 50), (63, 64)):
        assert np.array_equal(model.predict(x[lo:hi], u[lo:hi]), full[lo:hi])
    assert np.array_equal(model.predict(x[::-1], u[::-1])[::-1], full)


def test_the_three_flavours_of_the_rk4_formula_agree():
    """One RK4 formula (_rk4/_acceleration), three bindings: Python floats (the nodes), numpy
    arrays (the batch without numba) and the numba kernel (the batch): per row the same state,
    to 1e-12 (bit for bit where the platform's sin/cos agree)."""
    from exo_afoftsmc.base import dynamics

    rng = np.random.default_rng(3)
    params = [LegParams.anthropometric(h, m).scaled(s, 1.0, 1.0)
              for h, m, s in zip(rng.uniform(1.5, 2.0, 6), rng.uniform(50, 100, 6),
                                 rng.uniform(0.8, 1.2, 6))]
    params = [LegParams(**{**p.__dict__, "damping": (0.5 * i, 0.2), "stiffness": (1.0, 0.1 * i)})
              for i, p in enumerate(params)]
    x = np.column_stack([rng.uniform(-0.5, 1.5, 6), rng.uniform(0.0, 2.0, 6),
                         rng.uniform(-3, 3, 6), rng.uniform(-3, 3, 6)])
    tau = rng.uniform(-50, 50, (6, 2))
    leg = LegDynamics.batch(params)
    kernel = dynamics.compiled_rk4()
    assert kernel is not None, "numba is an install requirement"
    compiled = leg.rk4_step(x, tau, 0.001, 10)
    arrays = np.column_stack(dynamics._RK4_ARRAYS(*leg._coefficients(), *x.T, *tau.T,
                                                  np.full(6, 0.0001), 10))
    floats = np.array([LegDynamics(p).rk4_step(x[i], tau[i], 0.001, 10)
                       for i, p in enumerate(params)])
    assert np.max(np.abs(compiled - floats)) <= 1e-12
    assert np.max(np.abs(arrays - floats)) <= 1e-12
    assert not np.array_equal(floats, x)
