"""The controller stepping B runs at once (``build_controller(overrides, batch=B)``): each run of
the batch gets what its own scalar controller gives, whatever its companions."""
import math
import zlib

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.signals import RefSample
from exo_afoftsmc.control.config import build_controller
from exo_afoftsmc.control.fractional import GLOperator
from exo_afoftsmc.control.safety import CAUSES, SafetyConfig, SafetyFilter

T = 0.001
STEPS = 300
B = 5

VARIANTS = {
    "paper": {},
    "predict": {"delay_compensation": "predict", "delay_steps": 1},
    "dob": {"disturbance_observer": "dob"},
    "predict+dob": {"delay_compensation": "predict", "delay_steps": 1, "disturbance_observer": "dob"},
    "torque_limit": {"torque_limit": [25.0, 15.0], "torque_rate_limit": [4000.0, 3000.0],
                     "safe_torque": "damping"},
    "lagrangian": {"model.discretization": "lagrangian"},
}
LAW_VARIANTS = {
    "afoftsmc": {"epsilon_scale": {"afoftsmc.epsilon_scale": 2.0},
                 "predict_fractional": {"afoftsmc.predict_fractional": True}},
    "csmc": {},
    "ftsmc": {"literal_eq51": {"ftsmc.literal_eq51": True}},
}
CASES = [(law, name, {"controller_type": law, **over})
         for law in LAW_VARIANTS
         for name, over in {**VARIANTS, **LAW_VARIANTS[law]}.items()]


def run_params(n: int, seed: int = 0) -> dict:
    """Per-run gait (offset, amplitude, frequency, phase), initial error and disturbance."""
    rng = np.random.default_rng(seed)
    return dict(offset=rng.uniform([0.1, 0.3], [0.4, 0.8], (n, 2)),
                amp=rng.uniform(0.1, 0.5, (n, 2)), omega=rng.uniform(3.0, 9.0, (n, 2)),
                phase=rng.uniform(0.0, 2 * math.pi, (n, 2)),
                x0_err=rng.uniform(-0.05, 0.05, (n, 4)), dist=rng.uniform(-3.0, 3.0, (n, 2)))


def reference(p: dict, t: float) -> RefSample:
    """x_d(k), x_d(k+1) of sinusoidal gaits, fields (n, 2) (the runs of ``p``)."""
    def at(tt):
        arg = p["omega"] * tt + p["phase"]
        return (p["offset"] + p["amp"] * np.sin(arg), p["amp"] * p["omega"] * np.cos(arg),
                -p["amp"] * p["omega"] ** 2 * np.sin(arg))
    q, dq, ddq = at(t)
    q_next, dq_next, _ = at(t + T)
    return RefSample(t, q, dq, ddq, q_next, dq_next)


def row(ref: RefSample, i: int) -> RefSample:
    return RefSample(ref.t, ref.q[i], ref.dq[i], ref.ddq[i], ref.q_next[i], ref.dq_next[i])


def scalar_runs(overrides: dict, p: dict, poison: dict | None = None):
    """Each run closed around its own scalar controller (the nominal model plus a constant
    disturbance as plant): the states it saw, and its torques and signals. ``poison``: run
    index -> steps whose measured hip angle is NaN."""
    n = len(p["amp"])
    poison = poison or {}
    ctls = [build_controller(overrides) for _ in range(n)]
    model = ctls[0].law.model
    x = np.concatenate((reference(p, 0.0).q, reference(p, 0.0).dq), axis=1) + p["x0_err"]
    xs, us, sigs = [], [], []
    for k in range(STEPS):
        ref = reference(p, k * T)
        meas = x.copy()
        for i, steps in poison.items():
            if k in steps:
                meas[i, 0] = np.nan
        u = np.array([c.step(meas[i], row(ref, i)) for i, c in enumerate(ctls)])
        xs.append(meas)
        us.append(u)
        sigs.append(np.array([c.signals for c in ctls]))
        x = np.array([model.predict(x[i], np.clip(u[i], -200, 200) + p["dist"][i])
                      for i in range(n)])
        x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    counts = {c: np.array([ctl.safety.counts[c] for ctl in ctls]) for c in CAUSES}
    return np.array(xs), np.array(us), np.array(sigs), counts


def batch_run(overrides: dict, p: dict, xs: np.ndarray, runs: list[int]):
    """The batch controller over the runs ``runs`` (indices into ``p`` and ``xs``), fed the
    states the scalar runs saw."""
    ctl = build_controller(overrides, batch=len(runs))
    sub = {k: val[runs] for k, val in p.items()}
    us, sigs = [], []
    for k in range(STEPS):
        us.append(ctl.step(xs[k][runs], reference(sub, k * T)).copy())
        sigs.append(ctl.signals.copy())
    return np.array(us), np.array(sigs), ctl


@pytest.mark.parametrize("law,variant,overrides", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_batch_controller_matches_the_scalar_controllers(law, variant, overrides):
    p = run_params(B, seed=zlib.crc32(variant.encode()))
    xs, us, sigs, counts = scalar_runs(overrides, p)
    bu, bsig, ctl = batch_run(overrides, p, xs, list(range(B)))
    assert bu.shape == (STEPS, B, 2) and bsig.shape == sigs.shape == (STEPS, B, len(ctl.signal_groups), 2)
    assert np.all(np.isfinite(us))
    np.testing.assert_allclose(bu, us, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bsig, sigs, rtol=0, atol=1e-12)
    for cause in CAUSES:
        np.testing.assert_array_equal(ctl.safety.counts[cause], counts[cause], cause)


def test_the_variants_exercise_the_safety_chain():
    """The torque_limit variant saturates and rate-limits (so the batch chain is compared where
    it acts), the paper's stays inside (the scalar fast path)."""
    p = run_params(B, seed=zlib.crc32(b"torque_limit"))
    _, _, _, counts = scalar_runs({"controller_type": "afoftsmc", **VARIANTS["torque_limit"]}, p)
    assert counts["saturation"].sum() > 0 and counts["rate_limit"].sum() > 0


@pytest.mark.parametrize("law", list(LAW_VARIANTS))
def test_a_runs_result_does_not_depend_on_its_batch(law):
    overrides = {"controller_type": law, "delay_compensation": "predict",
                 "disturbance_observer": "dob", "afoftsmc.epsilon_scale": 2.0}
    p = run_params(7, seed=3)
    xs, _, _, _ = scalar_runs(overrides, p)
    alone_u, alone_sig, _ = batch_run(overrides, p, xs, [2])
    for runs in ([2, 0, 1], [5, 6, 2, 4], [2, 2], [0, 1, 3, 4, 5, 6, 2]):
        u, sig, _ = batch_run(overrides, p, xs, runs)
        for pos in [i for i, r in enumerate(runs) if r == 2]:
            np.testing.assert_array_equal(u[:, pos], alone_u[:, 0])
            np.testing.assert_array_equal(sig[:, pos], alone_sig[:, 0])


@pytest.mark.parametrize("overrides", [
    {"controller_type": "afoftsmc", "safe_torque": "damping"},
    {"controller_type": "csmc", "delay_compensation": "predict", "disturbance_observer": "dob"},
    {"controller_type": "ftsmc", "afoftsmc.epsilon_scale": 2.0},
], ids=["afoftsmc", "csmc-predict-dob", "ftsmc"])
def test_a_non_finite_state_in_one_run_gives_it_the_safe_torque_only(overrides):
    p = run_params(4, seed=7)
    poison = {1: {40, 41, 42}}
    xs, us, sigs, counts = scalar_runs(overrides, p, poison)
    clean_xs, _, _, _ = scalar_runs(overrides, p)
    bu, bsig, ctl = batch_run(overrides, p, xs, [0, 1, 2, 3])
    np.testing.assert_allclose(bu, us, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bsig, sigs, rtol=0, atol=1e-12)
    safe = SafetyFilter(SafetyConfig(safe_torque=overrides.get("safe_torque", "zero")))
    for k in (40, 41, 42):
        np.testing.assert_array_equal(bu[k, 1], safe.safe(xs[k, 1]))
    assert np.all(np.isfinite(bu))
    assert ctl.safety.counts["non_finite"][1].sum() >= 3
    assert ctl.safety.counts["non_finite"][[0, 2, 3]].sum() == 0
    others = [0, 2, 3]
    clean_bu, clean_bsig, _ = batch_run(overrides, p, clean_xs, [0, 1, 2, 3])
    np.testing.assert_array_equal(bu[:, others], clean_bu[:, others])
    np.testing.assert_array_equal(bsig[:, others], clean_bsig[:, others])
    assert not np.array_equal(bu[:, 1], clean_bu[:, 1])


def test_batched_gl_operator_is_each_runs_own_operator():
    rng = np.random.default_rng(4)
    n, steps = 6, 250
    g = rng.standard_normal((steps, n, 2))
    batch = GLOperator(-1.7, T, 40, batch=n)
    single = [GLOperator(-1.7, T, 40) for _ in range(n)]
    for k in range(steps):
        nxt = g[(k + 1) % steps]
        peek = batch.peek(nxt)
        np.testing.assert_array_equal(peek, [op.peek(nxt[i]) for i, op in enumerate(single)])
        out = batch.push(g[k])
        assert out.shape == (n, 2)
        np.testing.assert_array_equal(out, [op.push(g[k, i]) for i, op in enumerate(single)])


def test_batched_safety_filter_counts_per_run():
    """States and torques that reach every stage of the chain, run by run."""
    rng = np.random.default_rng(5)
    cfg = SafetyConfig(torque_limit=(30.0, 20.0), torque_rate_limit=(5000.0, 4000.0),
                       safe_torque="damping")
    n = 8
    batch = SafetyFilter(cfg, batch=n)
    single = [SafetyFilter(cfg) for _ in range(n)]
    for _ in range(200):
        x = np.concatenate((rng.uniform(-1.0, 2.6, (n, 2)), rng.uniform(-15.0, 15.0, (n, 2))), axis=1)
        u = rng.uniform(-50.0, 50.0, (n, 2))
        u[rng.random((n, 2)) < 0.05] = np.nan
        x[rng.random(n) < 0.05, 3] = np.inf
        inside = rng.random(n) < 0.3                   # some runs well within every limit
        x[inside] = [0.3, 0.5, 0.1, -0.1]
        u[inside] = np.array([f.last for f in single])[inside] + 1.0
        out = batch.step(x, u)
        np.testing.assert_array_equal(out, [f.step(x[i], u[i]) for i, f in enumerate(single)])
    for cause in CAUSES:
        per_run = np.array([f.counts[cause] for f in single])
        assert per_run.sum() > 0, cause
        np.testing.assert_array_equal(batch.counts[cause], per_run, cause)
    assert batch.counts["saturation"].shape == (n, 2)


def test_batch_size_is_checked():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ParameterError, match="batch"):
            build_controller(batch=bad)
