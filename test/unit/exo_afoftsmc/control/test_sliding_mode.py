"""The control laws: tracking, the discrete s-dynamics of eq (19) and Gao's law, the adaptive
gain P, the corrected vs printed eq (51), run-time reconfiguration and parameter rules.

Expected values are computed here from the paper's formulas (math.md §1-5), never taken from
the law under test."""
import math
import warnings

import numpy as np
import pytest

from exo_afoftsmc.studies.closed_loop import run
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.sliding_mode import (Afoftsmc, AfoftsmcConfig, Csmc, CsmcConfig, Ftsmc,
                                       FtsmcConfig, LawConfigs, make_law)
from exo_plant_sim.disturbance import DisturbanceConfig
from exo_afoftsmc.base.dynamics import DiscreteModel, DiscreteModelConfig, LegParams
from exo_plant_sim.plant import Plant, PlantConfig
from exo_reference.gait import GaitConfig, GaitReference
from leg_oracle import leg_terms

T = 0.001


@pytest.fixture(scope="module")
def gait():
    return GaitReference(GaitConfig())


@pytest.fixture(scope="module")
def model():
    return DiscreteModel(DiscreteModelConfig(dt=T, params=LegParams()))


def laws(model):
    return [Afoftsmc(AfoftsmcConfig(), model), Csmc(CsmcConfig(), model), Ftsmc(FtsmcConfig(), model)]


def sig(x, p):
    return np.sign(x) * np.abs(x) ** p


def euler_f(p: LegParams, x):
    """f(k) of the explicit-Euler nominal model (math.md §2)."""
    M, cq, Gv = leg_terms(p, x)
    return np.concatenate([x[:2] + T * x[2:], x[2:] - T * np.linalg.solve(M, cq + Gv)]), M


def gl_binomial_weights(order, n):
    """(−1)^j binom(order, j), by the product formula of the binomial coefficient."""
    out = []
    for j in range(n):
        c = 1.0
        for i in range(j):
            c *= (order - i) / (i + 1)
        out.append((-1) ** j * c)
    return np.array(out)


def gl_direct(order, history, memory):
    """T^(−λ) Σ_{j=0}^{min(k, L)} w_j g(k − j) for the last entry of ``history`` (eq 13)."""
    k = len(history) - 1
    w = gl_binomial_weights(order, min(k, memory) + 1)
    return T ** (-order) * sum(w[j] * history[k - j] for j in range(len(w)))


def reaching_eq19(cfg: AfoftsmcConfig, s):
    """P Q s − T P Φ sig^α(s) of eq (19), P = 1 − exp(−(s/ε)^(2m)), Q = 1 − σT, Φ = δ|s|."""
    P = -np.expm1(-(np.abs(s) / cfg.epsilon) ** (2 * cfg.m))
    Q = 1 - np.array(cfg.sigma) * T
    return P * Q * s - T * P * cfg.delta * np.abs(s) * sig(s, cfg.alpha)


def nominal_loop(law, gait, x0, steps):
    """Closed loop with the nominal Euler model itself as plant (no disturbance): states,
    reference states and commands, k = 0 … steps (the last state has no command)."""
    xs, xds, us = [np.array(x0, float)], [], []
    for k in range(steps):
        ref = gait.sample(k * T)
        u = law.step(xs[-1], ref)
        xds.append(ref.x_d)
        us.append(u)
        xs.append(law.model.predict(xs[-1], u))
    xds.append(gait.sample(steps * T).x_d)
    return np.array(xs), np.array(xds), np.array(us)


def rk4_run(law, gait, offset=0.0, steps=3000, disturbance="none"):
    x0 = gait.sample(0.0).x_d.copy()
    x0[:2] += offset
    plant = Plant(PlantConfig(params=LegParams(), disturbance=DisturbanceConfig(disturbance)), x0)
    return run(gait, law, plant, steps)


# ------------------------------------------------------------------ tracking

@pytest.mark.parametrize("kind", ["afoftsmc", "csmc", "ftsmc"])
def test_each_law_tracks_the_builtin_gait_on_the_nominal_plant(gait, model, kind):
    """True plant = the nominal parameters integrated by RK4, no disturbance, x(0) on the gait.

    What is left is the Euler model's one-step error against the true flow: O(T²) in q (½T²|q̈|,
    |q̈| < 100 rad/s² on this gait) and in q̇ (½T²|dq̈/dt|), i.e. at most ~1e-3 rad/s in s per
    step. Gao's law (CSMC, FTSMC) contracts s by q_c T = 0.05 per step, so |s| ≲ 2e-2 rad/s and
    |e1| ≲ |s| / c ≈ 1e-3 rad at the peak (c ≥ 10); AFOFTSMC's reaching law is almost deadbeat
    (P ≈ 0) so its s stays at the one-step error. Hence RMSE < 1e-3 rad for all three.
    """
    law = make_law(kind, model)
    result = rk4_run(law, gait)
    rmse = np.sqrt(np.mean(result.e ** 2, axis=0))
    print(kind, "RMSE", rmse)
    assert np.all(rmse < 1e-3)
    assert np.all(np.isfinite(result.u))


def test_sliding_variable_enters_its_band_from_an_offset(gait, model):
    """From a 0.05 rad offset (s(0) = c e1(0) ≈ −0.75 … −0.5 rad/s): AFOFTSMC's almost-deadbeat
    law brings |s| to the model-error level within 3 steps; Gao's law shrinks s by (1 − q_c T)
    = 0.95 per step, so after 200 steps 0.95^200·0.75 ≈ 3e-5 plus the ~2e-2 model-error band."""
    fast = rk4_run(Afoftsmc(AfoftsmcConfig(), model), gait, offset=0.05, steps=400)
    s = np.abs(fast.signal("s"))
    assert np.all(s[0] > 0.4)
    assert np.all(s[3:] < 5e-3)
    for law in (Csmc(CsmcConfig(), model), Ftsmc(FtsmcConfig(), model)):
        r = rk4_run(law, gait, offset=0.05, steps=400)
        s = np.abs(r.signal("s"))
        assert np.all(s[0] > 0.4)
        assert np.all(s[200:] < 0.95 ** 200 * 0.8 + 2e-2)
        assert np.all(s[50] > 0.95 ** 50 * 0.4)


# ------------------------------------------------------------------ s-dynamics on the nominal model

def afoftsmc_surface_series(cfg, xs, xds):
    """Independent e1, s(k) (eq 15) and D^λ[sig^β(e1)](k) along a run."""
    e = xds - xs
    hist, D = [], []
    for k in range(len(xs)):
        hist.append(sig(e[k, :2], cfg.beta_q / cfg.beta_p))
        D.append(gl_direct(cfg.lam, hist, cfg.memory))
    D = np.array(D)
    s = np.array(cfg.c1) * e[:, :2] + e[:, 2:] + np.array(cfg.c2) * D
    return s, D


@pytest.mark.parametrize("epsilon,m", [(500.0, 2.0), (1.0, 1.0)])
def test_afoftsmc_predicted_fractional_term_gives_eq19_exactly(gait, model, epsilon, m):
    """With D^λ at k+1 in u_eq, the nominal model's s(k+1) is the reaching law (19) of s(k).
    ε = 500 is the paper's (P ≈ 0: deadbeat); ε = 1, m = 1 makes P of order 1 at the start."""
    cfg = AfoftsmcConfig(epsilon=epsilon, m=m, memory=40, predict_fractional=True)
    law = Afoftsmc(cfg, model)
    x0 = gait.sample(0.0).x_d + np.array([0.05, -0.04, 0.0, 0.0])
    xs, xds, _ = nominal_loop(law, gait, x0, 120)
    s, _ = afoftsmc_surface_series(cfg, xs, xds)
    expected = np.array([reaching_eq19(cfg, s[k]) for k in range(len(s) - 1)])
    np.testing.assert_allclose(s[1:], expected, rtol=0, atol=1e-10)
    if epsilon == 1.0:
        assert np.max(np.abs(expected)) > 0.1


def test_afoftsmc_paper_eq18_leaves_the_fractional_increment(gait, model):
    """With eq (18) as printed (D^λ at k in u_eq), s(k+1) = (19) + c2 (D(k+1) − D(k))."""
    cfg = AfoftsmcConfig(epsilon=1.0, m=1.0, memory=40)
    law = Afoftsmc(cfg, model)
    x0 = gait.sample(0.0).x_d + np.array([0.05, -0.04, 0.0, 0.0])
    xs, xds, _ = nominal_loop(law, gait, x0, 120)
    s, D = afoftsmc_surface_series(cfg, xs, xds)
    reach = np.array([reaching_eq19(cfg, s[k]) for k in range(len(s) - 1)])
    increment = np.array(cfg.c2) * (D[1:] - D[:-1])
    np.testing.assert_allclose(s[1:], reach + increment, rtol=0, atol=1e-10)
    assert np.max(np.abs(increment)) > 1e-4


def test_afoftsmc_surface_signal_is_eq15(gait, model):
    cfg = AfoftsmcConfig(memory=30)
    law = Afoftsmc(cfg, model)
    x0 = gait.sample(0.0).x_d + np.array([0.03, 0.02, 0.1, -0.1])
    recorded = []
    xs, xds = [x0], []
    for k in range(60):
        ref = gait.sample(k * T)
        u = law.step(xs[-1], ref)
        recorded.append(law.signals[law.signal_groups.index("s")].copy())
        xds.append(ref.x_d)
        xs.append(law.model.predict(xs[-1], u))
    s, _ = afoftsmc_surface_series(cfg, np.array(xs[:-1]), np.array(xds))
    np.testing.assert_allclose(recorded, s, rtol=1e-12, atol=1e-12)


def test_csmc_follows_gao_reaching_law_on_the_nominal_model(gait, model):
    """s(k+1) = (1 − q_c T) s(k) − ε_c T sgn(s(k)) (eq 49-50)."""
    cfg = CsmcConfig()
    xs, xds, _ = nominal_loop(Csmc(cfg, model), gait, gait.sample(0.0).x_d + [0.05, 0.05, 0, 0], 300)
    e = xds - xs
    s = np.array(cfg.c) * e[:, :2] + e[:, 2:]
    expected = (1 - cfg.q_c * T) * s[:-1] - np.array(cfg.eps_c) * T * np.sign(s[:-1])
    np.testing.assert_allclose(s[1:], expected, rtol=0, atol=1e-11)


def test_ftsmc_corrected_follows_gao_law_up_to_the_terminal_increment(gait, model):
    """Corrected (51): s_f(k+1) = (1 − q_c T) s_f − ε_c T sgn s_f + c2 (sig^α(e1(k+1)) −
    sig^α(e1(k))): the terminal term is cancelled at k, as (18) does for D^λ."""
    cfg = FtsmcConfig()
    xs, xds, _ = nominal_loop(Ftsmc(cfg, model), gait, gait.sample(0.0).x_d + [0.05, 0.05, 0, 0], 300)
    e = xds - xs
    term = np.array(cfg.c2) * sig(e[:, :2], cfg.alpha)
    s = np.array(cfg.c1) * e[:, :2] + e[:, 2:] + term
    expected = ((1 - cfg.q_c * T) * s[:-1] - np.array(cfg.eps_c) * T * np.sign(s[:-1])
                + term[1:] - term[:-1])
    np.testing.assert_allclose(s[1:], expected, rtol=0, atol=1e-11)


def test_ftsmc_literal_eq51_grows_where_corrected_tracks(gait, model):
    """math.md §5: printed (51) adds c2 sig^α(s) to s(k+1), which dominates (1 − q_c T)s near 0."""
    good = rk4_run(Ftsmc(FtsmcConfig(), model), gait)
    bad = rk4_run(Ftsmc(FtsmcConfig(literal_eq51=True), model), gait)
    good_rmse = np.sqrt(np.mean(good.e ** 2, axis=0))
    bad_rmse = np.sqrt(np.mean(bad.e ** 2, axis=0))
    print("FTSMC RMSE corrected", good_rmse, "printed (51)", bad_rmse)
    assert np.all(bad_rmse > 20 * good_rmse)
    s_bad = np.abs(bad.signal("s"))
    assert np.all(s_bad[-500:].mean(axis=0) > 100 * np.abs(good.signal("s"))[-500:].mean(axis=0))


# ------------------------------------------------------------------ structure of u

def printed_terms(kind, cfg, x, ref, frac):
    """u_eq and u_sw of eq (18) (AFOFTSMC, D^λ at k = ``frac``), (50) (CSMC) and the corrected
    (52) (FTSMC) written out with the Euler model of math.md §2: [C b]⁻¹ = M / T."""
    f, M = euler_f(LegParams(), x)
    e, nxt = ref.x_d - x, ref.x_d_next - f
    if kind == "afoftsmc":
        c1, c2 = np.array(cfg.c1), np.array(cfg.c2)
        s = c1 * e[:2] + e[2:] + c2 * frac
        return M / T @ (c1 * nxt[:2] + nxt[2:] + c2 * frac), -(M / T @ reaching_eq19(cfg, s))
    c1 = np.array(cfg.c if kind == "csmc" else cfg.c1)
    terminal = 0.0 if kind == "csmc" else np.array(cfg.c2) * sig(e[:2], cfg.alpha)
    s = c1 * e[:2] + e[2:] + terminal
    gao = -(1 - cfg.q_c * T) * s + np.array(cfg.eps_c) * T * np.sign(s)
    return M / T @ (c1 * nxt[:2] + nxt[2:] + terminal), M / T @ gao


@pytest.mark.parametrize("kind", ["afoftsmc", "csmc", "ftsmc"])
def test_u_eq_and_u_sw_are_the_printed_terms(gait, model, kind):
    """Along 80 steps from off-reference states, the recorded u_eq and u_sw are the equations'
    terms (computed here, the fractional history by the direct GL sum), and u is their sum.
    AFOFTSMC with ε = 1, m = 1, so that P (≈ 1e-12 with the paper's ε = 500) and u_sw are of
    order 1."""
    law = make_law(kind, model, LawConfigs(afoftsmc=AfoftsmcConfig(epsilon=1.0, m=1.0, memory=40)))
    cfg = law.config
    rows = {g: law.signal_groups.index(g) for g in ("u_eq", "u_sw", "u")}
    hist = []
    for k, x in enumerate(offset_states(gait, 80)):
        ref = gait.sample(k * T)
        frac = None
        if kind == "afoftsmc":
            hist.append(sig((ref.x_d - x)[:2], cfg.beta_q / cfg.beta_p))
            frac = gl_direct(cfg.lam, hist, cfg.memory)
        u = law.step(x, ref)
        u_eq, u_sw = printed_terms(kind, cfg, x, ref, frac)
        np.testing.assert_allclose(law.signals[rows["u_eq"]], u_eq, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(law.signals[rows["u_sw"]], u_sw, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(u, u_eq + u_sw, rtol=1e-9, atol=1e-7)
        np.testing.assert_array_equal(law.signals[rows["u"]], u)
    assert np.max(np.abs(u_sw)) > 1e-3          # the switching term is not trivially zero


def test_csmc_first_command_is_eq50_written_out(gait, model):
    """u = (M/T)[C (x_d(k+1) − f(k)) − (1 − q_c T) s + ε_c T sgn s], C = [c I] (eq 49-50)."""
    cfg = CsmcConfig()
    x = gait.sample(0.0).x_d + np.array([0.02, -0.03, 0.1, 0.2])
    ref = gait.sample(0.0)
    u = Csmc(cfg, model).step(x, ref)
    f, M = euler_f(LegParams(), x)
    c = np.array(cfg.c)
    e = ref.x_d - x
    s = c * e[:2] + e[2:]
    nxt = ref.x_d_next - f
    expected = M / T @ (c * nxt[:2] + nxt[2:] - (1 - cfg.q_c * T) * s
                        + np.array(cfg.eps_c) * T * np.sign(s))
    np.testing.assert_allclose(u, expected, rtol=1e-10)


# ------------------------------------------------------------------ adaptive gain P

def test_adaptive_gain_p_is_finite_and_bounded_for_extreme_s(model):
    cfg = AfoftsmcConfig()
    law = Afoftsmc(cfg, model)
    for s in (0.0, 1e-300, 1e-30, 1e-3, 1.0, cfg.epsilon, 1e3, 1e6, 1e30):
        _, p = law.reaching(np.array([s, -s]))
        assert np.all(np.isfinite(p)) and np.all(p >= 0.0) and np.all(p <= 1.0)
        x = (s / cfg.epsilon) ** (2 * cfg.m)
        if x < 30.0:
            assert np.all(p < 1.0)
        if 0.0 < x < 1e-8:
            np.testing.assert_allclose(p, x, rtol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        _, p = law.reaching(np.array([1e100, -1e100]))
    np.testing.assert_array_equal(p, [1.0, 1.0])
    _, p = law.reaching(np.array([cfg.epsilon, -cfg.epsilon]))
    np.testing.assert_allclose(p, 1 - math.exp(-1), rtol=1e-14)


# ------------------------------------------------------------------ reconfiguration

def offset_states(gait, n):
    rng = np.random.default_rng(3)
    return [gait.sample(k * T).x_d + rng.normal(0, 0.02, 4) for k in range(n)]


def test_update_config_changes_gains_from_the_next_step(gait, model):
    a = AfoftsmcConfig(memory=50)
    b = AfoftsmcConfig(c1=(20.0, 12.0), c2=(80.0, 90.0), delta=100.0, memory=50)
    xs = offset_states(gait, 4)
    law = Afoftsmc(a, model)
    ref_b = Afoftsmc(b, model)
    ref_a = Afoftsmc(a, model)
    for k in range(2):
        law.step(xs[k], gait.sample(k * T))
        ref_b.step(xs[k], gait.sample(k * T))
        ref_a.step(xs[k], gait.sample(k * T))
    law.update_config(b)
    for k in range(2, 4):
        u = law.step(xs[k], gait.sample(k * T))
        np.testing.assert_allclose(u, ref_b.step(xs[k], gait.sample(k * T)), rtol=1e-13)
        assert not np.allclose(u, ref_a.step(xs[k], gait.sample(k * T)))

    csmc = Csmc(CsmcConfig(), model)
    csmc.step(xs[0], gait.sample(0.0))
    csmc.update_config(CsmcConfig(c=(30.0, 5.0), q_c=100.0))
    np.testing.assert_allclose(csmc.step(xs[1], gait.sample(T)),
                               Csmc(CsmcConfig(c=(30.0, 5.0), q_c=100.0), model).step(xs[1], gait.sample(T)))


def test_new_memory_length_restarts_the_fractional_history(gait, model):
    xs = offset_states(gait, 6)
    law = Afoftsmc(AfoftsmcConfig(memory=50), model)
    for k in range(5):
        law.step(xs[k], gait.sample(k * T))
    law.update_config(AfoftsmcConfig(memory=70))
    u = law.step(xs[5], gait.sample(5 * T))
    fresh = Afoftsmc(AfoftsmcConfig(memory=70), model).step(xs[5], gait.sample(5 * T))
    np.testing.assert_allclose(u, fresh, rtol=1e-13)
    with_history = Afoftsmc(AfoftsmcConfig(memory=70), model)
    for k in range(6):
        v = with_history.step(xs[k], gait.sample(k * T))
    assert not np.allclose(v, fresh)


@pytest.mark.parametrize("kind", ["afoftsmc", "csmc", "ftsmc"])
def test_reset_restores_the_first_step_output(gait, model, kind):
    xs = offset_states(gait, 8)
    law = make_law(kind, model)
    first = law.step(xs[0], gait.sample(0.0)).copy()
    for k in range(1, 8):
        law.step(xs[k], gait.sample(k * T))
    law.reset()
    np.testing.assert_array_equal(law.step(xs[0], gait.sample(0.0)), first)


def test_make_law_builds_each_kind_and_refuses_others(model):
    configs = LawConfigs()
    assert [make_law(k, model, configs).name for k in ("afoftsmc", "csmc", "ftsmc")] == \
        ["afoftsmc", "csmc", "ftsmc"]
    with pytest.raises(ParameterError, match="controller_type"):
        make_law("pid", model)


# ------------------------------------------------------------------ parameter rules

INVALID = [
    (AfoftsmcConfig, {"beta_q": 2, "beta_p": 5}, "beta", "odd"),
    (AfoftsmcConfig, {"beta_q": 3, "beta_p": 3}, "beta", "p > q"),
    (AfoftsmcConfig, {"beta_q": 5, "beta_p": 3}, "beta", "p > q"),
    (AfoftsmcConfig, {"alpha": 0.0}, "alpha", "< 1"),
    (AfoftsmcConfig, {"alpha": -0.5}, "alpha", "< 1"),
    (AfoftsmcConfig, {"alpha": 1.0}, "alpha", "< 1"),
    (AfoftsmcConfig, {"sigma": (0.0, 0.6)}, "sigma", "1 - sigma*dt < 1"),
    (AfoftsmcConfig, {"sigma": (-1.0, 0.6)}, "sigma", "1 - sigma*dt < 1"),
    (AfoftsmcConfig, {"sigma": (0.6, 1000.0)}, "sigma", "0 < 1 - sigma*dt"),
    (AfoftsmcConfig, {"memory": 0}, "memory", ">= 1"),
    (AfoftsmcConfig, {"dt": 0.0}, "dt", "> 0"),
    (AfoftsmcConfig, {"dt": -0.001}, "dt", "> 0"),
    (AfoftsmcConfig, {"epsilon": 0.0}, "epsilon", "> 0"),
    (AfoftsmcConfig, {"epsilon": -500.0}, "epsilon", "> 0"),
    (AfoftsmcConfig, {"m": 0.0}, "m", "> 0"),
    (AfoftsmcConfig, {"delta": -1.0}, "delta", "> 0"),
    (AfoftsmcConfig, {"c1": (15.0, 10.0, 5.0)}, "c1", "2 numbers"),
    (AfoftsmcConfig, {"c2": (float("nan"), 100.0)}, "c2", "finite"),
    (AfoftsmcConfig, {"lam": float("nan")}, "lambda", "finite"),
    (CsmcConfig, {"q_c": 1000.0}, "q_c", "0 < 1 - q_c*dt"),
    (CsmcConfig, {"q_c": 5000.0}, "q_c", "0 < 1 - q_c*dt"),
    (CsmcConfig, {"q_c": 0.0}, "q_c", "1 - q_c*dt < 1"),
    (CsmcConfig, {"eps_c": (0.01, 0.01, 0.01)}, "eps_c", "2 numbers"),
    (CsmcConfig, {"c": (float("nan"), 10.0)}, "c", "finite"),
    (CsmcConfig, {"dt": 0.0}, "dt", "> 0"),
    (FtsmcConfig, {"alpha": 1.5}, "alpha", "< 1"),
    (FtsmcConfig, {"q_c": 1500.0}, "q_c", "0 < 1 - q_c*dt"),
    (FtsmcConfig, {"c2": (0.05, float("nan"))}, "c2", "finite"),
    (FtsmcConfig, {"eps_c": (0.0, 0.01)}, "eps_c", "> 0"),
]


@pytest.mark.parametrize("cls,kwargs,name,rule", INVALID,
                         ids=[f"{c.__name__}-{'-'.join(map(str, k.values()))}" for c, k, _, _ in INVALID])
def test_invalid_parameters_raise_naming_parameter_and_rule(cls, kwargs, name, rule):
    with pytest.raises(ParameterError) as info:
        cls(**kwargs)
    assert info.value.name == name
    assert rule in info.value.rule
    assert f"'{name}'" in str(info.value) and rule in str(info.value)


def test_law_and_model_must_share_dt():
    model = DiscreteModel(DiscreteModelConfig(dt=0.002))
    with pytest.raises(ParameterError, match="dt"):
        Afoftsmc(AfoftsmcConfig(), model)


# ------------------------------------------------------------------ adaptive ε (epsilon_scale)

def test_adaptive_epsilon_follows_the_running_rms_of_s(gait, model):
    """ε(k) = scale · sqrt(max(S(k), floor²)), S(0) = s(0)², S(k) = b S(k−1) + (1 − b) s(k)²,
    b = exp(−T/window): recomputed here from the recorded s, and P from it (eq 19)."""
    scale, window = 1.5, 0.02
    law = Afoftsmc(AfoftsmcConfig(epsilon_scale=scale, epsilon_window=window), model)
    xs = offset_states(gait, 60)
    s_rec, p_rec, eps_rec = [], [], []
    for k, x in enumerate(xs):
        law.step(x, gait.sample(k * T))
        s_rec.append(law.signals[law.signal_groups.index("s")].copy())
        p_rec.append(law.signals[law.signal_groups.index("P")].copy())
        eps_rec.append(law.epsilon_now.copy())
    b = math.exp(-T / window)
    S = None
    for s, p, eps in zip(s_rec, p_rec, eps_rec):
        S = s * s if S is None else b * S + (1 - b) * s * s
        expected_eps = scale * np.sqrt(np.maximum(S, 1e-24))
        np.testing.assert_allclose(eps, expected_eps, rtol=1e-12)
        np.testing.assert_allclose(p, 1 - np.exp(-(np.abs(s) / expected_eps) ** 4), rtol=1e-9,
                                   atol=1e-15)
    first = np.array(p_rec[0])                      # S(0) = s(0)²: |s|/ε = 1/scale
    np.testing.assert_allclose(first, 1 - math.exp(-(1 / scale) ** 4), rtol=1e-9)


def test_adaptive_epsilon_makes_p_move_on_a_run_and_the_default_keeps_it_near_zero(gait, model):
    """Mismatch plant (+20 % masses and inertias, damping) with the paper's sin k disturbance,
    from a 0.05 rad offset, 1 s. With the paper's ε = 500, P < 1e-6 throughout; with
    epsilon_scale = 1, P takes values across (0, 1)."""
    def run_p(cfg):
        x0 = gait.sample(0.0).x_d.copy()
        x0[:2] += 0.05
        true = LegParams.anthropometric(1.814, 72.6).scaled(mass=1.2, inertia=1.2)
        from dataclasses import replace
        plant = Plant(PlantConfig(params=replace(true, damping=(1.0, 0.5))), x0)
        result = run(gait, Afoftsmc(cfg, model), plant, 1000)
        return result.signal("P"), result
    p_default, _ = run_p(AfoftsmcConfig())
    assert np.max(p_default) < 1e-6
    p_adapt, result = run_p(AfoftsmcConfig(epsilon_scale=1.0))
    assert np.all((p_adapt >= 0.0) & (p_adapt <= 1.0))
    late = p_adapt[200:]
    print("P with epsilon_scale 1: percentiles 5/50/95",
          np.percentile(late, [5, 50, 95], axis=0).round(3).tolist())
    assert np.all(np.percentile(late, 5, axis=0) < 0.1)
    assert np.all(np.percentile(late, 95, axis=0) > 0.5)
    assert np.all(np.isfinite(result.u))


def test_zero_epsilon_scale_is_the_fixed_epsilon_whatever_the_window(gait, model):
    xs = offset_states(gait, 30)
    a = Afoftsmc(AfoftsmcConfig(), model)
    b = Afoftsmc(AfoftsmcConfig(epsilon_scale=0.0, epsilon_window=3.0), model)
    for k, x in enumerate(xs):
        np.testing.assert_array_equal(a.step(x, gait.sample(k * T)), b.step(x, gait.sample(k * T)))
        np.testing.assert_array_equal(a.signals, b.signals)
    np.testing.assert_array_equal(a.epsilon_now, [500.0, 500.0])


def test_adaptive_epsilon_reset_and_switch_at_run_time(gait, model):
    xs = offset_states(gait, 20)
    adaptive = AfoftsmcConfig(epsilon_scale=2.0)
    law = Afoftsmc(adaptive, model)
    first = [law.step(x, gait.sample(k * T)).copy() for k, x in enumerate(xs)]
    law.reset()
    again = [law.step(x, gait.sample(k * T)).copy() for k, x in enumerate(xs)]
    np.testing.assert_array_equal(first, again)
    # switched on at run time: from the next step on it is the law that had it all along
    # (the running RMS is kept also while epsilon_scale = 0)
    switched = Afoftsmc(AfoftsmcConfig(), model)
    for k, x in enumerate(xs[:10]):
        switched.step(x, gait.sample(k * T))
    switched.update_config(adaptive)
    law.reset()
    for k, x in enumerate(xs[:10]):
        law.step(x, gait.sample(k * T))
    for k, x in enumerate(xs[10:], start=10):
        np.testing.assert_array_equal(switched.step(x, gait.sample(k * T)),
                                      law.step(x, gait.sample(k * T)))


@pytest.mark.parametrize("kwargs,name,rule", [
    ({"epsilon_scale": -1.0}, "epsilon_scale", ">= 0"),
    ({"epsilon_scale": float("nan")}, "epsilon_scale", "finite"),
    ({"epsilon_scale": float("inf")}, "epsilon_scale", "finite"),
    ({"epsilon_window": 0.0}, "epsilon_window", "> 0"),
    ({"epsilon_window": -0.1}, "epsilon_window", "> 0"),
])
def test_invalid_adaptive_epsilon_parameters_are_refused_by_name(kwargs, name, rule):
    with pytest.raises(ParameterError) as info:
        AfoftsmcConfig(**kwargs)
    assert info.value.name == name and rule in info.value.rule
    from exo_afoftsmc.control.config import build_controller
    ros = {"epsilon_scale": "afoftsmc.epsilon_scale", "epsilon_window": "afoftsmc.epsilon_window"}
    if math.isfinite(next(iter(kwargs.values()))):
        with pytest.raises(ParameterError) as info:
            build_controller({ros[name]: next(iter(kwargs.values()))})
        assert info.value.name == ros[name]
