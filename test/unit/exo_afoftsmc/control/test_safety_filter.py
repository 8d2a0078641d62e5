"""The safety chain between the law and the motors (exo_afoftsmc/control/safety.py)."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.safety import SafetyConfig, SafetyFilter

INF = math.inf
STILL = np.array([0.2, 0.5, 0.0, 0.0])


def only(**kw):
    """A filter with every limit off except the ones given."""
    base = dict(torque_limit=(INF, INF), torque_rate_limit=(INF, INF),
                soft_lower=(-INF, -INF), soft_upper=(INF, INF), velocity_limit=(INF, INF))
    base.update(kw)
    return SafetyFilter(SafetyConfig(**base))


def test_all_limits_off_is_identity():
    f = only()
    u = np.array([1234.5, -987.6])
    np.testing.assert_array_equal(f.step(STILL, u), u)
    assert all(v.sum() == 0 for v in f.counts.values())


def test_saturation_clips_and_counts_per_joint():
    f = only(torque_limit=(100.0, 50.0))
    np.testing.assert_array_equal(f.step(STILL, np.array([150.0, -20.0])), [100.0, -20.0])
    np.testing.assert_array_equal(f.step(STILL, np.array([-150.0, -70.0])), [-100.0, -50.0])
    assert f.counts["saturation"].tolist() == [2, 1]


def test_rate_limit_bounds_the_change_per_step():
    f = only(torque_rate_limit=(1000.0, 2000.0))  # 1 and 2 N·m per 1 ms step
    outs = [f.step(STILL, np.array([10.0, -10.0])) for _ in range(4)]
    np.testing.assert_allclose(outs, [[1, -2], [2, -4], [3, -6], [4, -8]])
    assert f.counts["rate_limit"].tolist() == [4, 4]
    f.reset()
    np.testing.assert_allclose(f.step(STILL, np.array([0.5, 0.5])), [0.5, 0.5])


def test_non_finite_torque_becomes_the_safe_torque():
    f = only(safe_torque="damping", safe_damping=(2.0, 1.0))
    x = np.array([0.0, 0.0, 3.0, -4.0])
    out = f.step(x, np.array([np.nan, np.inf]))
    np.testing.assert_allclose(out, [-6.0, 4.0])
    assert f.counts["non_finite"].tolist() == [1, 1]
    assert np.all(np.isfinite(only().step(x, np.array([-np.inf, np.nan]))))


def test_rom_guard_removes_outward_torque_and_pulls_back():
    f = only(soft_upper=(1.0, 2.0), soft_lower=(-1.0, 0.0), guard_horizon=0.0,
             guard_stiffness=(100.0, 100.0), guard_damping=(0.0, 0.0))
    x = np.array([1.1, -0.05, 0.0, 0.0])          # hip 0.1 past upper, knee 0.05 past lower
    out = f.step(x, np.array([50.0, -50.0]))      # both push further out
    np.testing.assert_allclose(out, [-10.0, 5.0])  # spring back: −K·0.1, +K·0.05
    inward = f.step(x, np.array([-30.0, 30.0]))    # already pushing back: untouched
    np.testing.assert_allclose(inward, [-30.0, 30.0])
    assert f.counts["rom_guard"].tolist() == [1, 1]


def test_rom_guard_looks_ahead_by_the_horizon():
    f = only(soft_upper=(1.0, 2.0), guard_horizon=0.1, guard_stiffness=(0.0, 0.0),
             guard_damping=(0.0, 0.0))
    approaching = np.array([0.95, 0.5, 1.0, 0.0])  # 0.95 + 0.1·1.0 = 1.05 > 1.0
    assert f.step(approaching, np.array([20.0, 0.0]))[0] == 0.0
    leaving = np.array([0.95, 0.5, -1.0, 0.0])
    assert f.step(leaving, np.array([20.0, 0.0]))[0] == 20.0


def test_velocity_guard_damps_above_the_limit():
    f = only(velocity_limit=(5.0, 5.0), velocity_damping=(2.0, 2.0))
    x = np.array([0.0, 0.5, 7.0, -6.0])
    out = f.step(x, np.array([10.0, -10.0]))
    np.testing.assert_allclose(out, [-4.0, 2.0])
    assert f.counts["velocity_guard"].tolist() == [1, 1]
    slow = np.array([0.0, 0.5, 4.0, -4.0])
    np.testing.assert_allclose(f.step(slow, np.array([10.0, -10.0])), [10.0, -10.0])


def test_safe_torque_zero_and_damping_are_saturated():
    assert SafetyFilter(SafetyConfig(safe_torque="zero")).safe(np.array([0, 0, 5.0, 5.0])).tolist() == [0, 0]
    f = SafetyFilter(SafetyConfig(safe_torque="damping", safe_damping=(100.0, 100.0),
                                  torque_limit=(50.0, 20.0)))
    np.testing.assert_allclose(f.safe(np.array([0, 0, 5.0, -5.0])), [-50.0, 20.0])
    np.testing.assert_allclose(f.safe(np.array([0, 0, np.nan, 1.0])), [0.0, -20.0])


def test_random_commands_always_end_finite_and_within_limits():
    rng = np.random.default_rng(3)
    f = SafetyFilter(SafetyConfig(torque_limit=(120.0, 80.0), torque_rate_limit=(5e4, 5e4)))
    for _ in range(2000):
        x = rng.normal(0.0, 2.0, 4)
        u = rng.choice([np.nan, np.inf, -np.inf, 1e9, 0.0, 30.0], 2) * rng.normal(size=2)
        out = f.step(x, u)
        assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= [120.0, 80.0])


@pytest.mark.parametrize("kw,name", [
    (dict(torque_limit=(0.0, 10.0)), "torque_limit"),
    (dict(torque_limit=(10.0,)), "torque_limit"),
    (dict(torque_rate_limit=(float("nan"), 1.0)), "torque_rate_limit"),
    (dict(soft_lower=(1.0, 0.0), soft_upper=(0.5, 1.0)), "soft_lower"),
    (dict(guard_stiffness=(-1.0, 0.0)), "guard_stiffness"),
    (dict(guard_horizon=-0.1), "guard_horizon"),
    (dict(safe_torque="brake"), "safe_torque"),
    (dict(velocity_limit=(0.0, 1.0)), "velocity_limit"),
])
def test_bad_safety_parameters_are_refused_by_name(kw, name):
    with pytest.raises(ParameterError, match=name):
        SafetyConfig(**kw)


def test_pass_through_path_equals_the_full_chain_with_its_counters():
    """``step`` skips the array chain when no stage would act; on states and torques at, inside
    and beyond every limit (equalities included) it returns exactly what the chain returns and
    counts the same events. The chain is run on a second filter through ``_chain``."""
    rng = np.random.default_rng(4)
    cfg = SafetyConfig(torque_limit=(120.0, 80.0), torque_rate_limit=(5e4, 4e4),
                       soft_lower=(-0.6, -0.08), soft_upper=(2.0, 2.3), velocity_limit=(8.0, 12.0))
    fast, full = SafetyFilter(cfg), SafetyFilter(cfg)
    edges = [(2.0 - 8.0 * cfg.guard_horizon, 2.3 - 12.0 * cfg.guard_horizon, 8.0, 12.0, 120.0, -80.0)]
    took_shortcut = 0
    for k in range(4000):
        if k < len(edges):
            q0, q1, dq0, dq1, u0, u1 = edges[k]
        else:
            wide = k % 2
            q0, q1 = rng.uniform(-0.9, 2.6, 2) if wide else rng.uniform(0.0, 1.5, 2)
            dq0, dq1 = rng.uniform(-15, 15, 2) if wide else rng.uniform(-5, 5, 2)
            u0, u1 = rng.normal(0, 100, 2) if wide else fast.last + rng.normal(0, 10, 2)
            if k % 7 == 0:
                u0, u1 = np.array([u0, u1]) * np.inf if k % 14 == 0 else (np.nan, u1)
        x, u = np.array([q0, q1, dq0, dq1]), np.array([u0, u1])
        took_shortcut += fast._inside(x, np.array(u, dtype=float))
        out_fast, out_full = fast.step(x, u), full._chain(x, u)
        np.testing.assert_array_equal(out_fast, out_full, err_msg=f"step {k}: x {x}, u {u}")
        assert np.isfinite(out_fast).all()
    assert fast.count_table() == full.count_table()
    assert 200 < took_shortcut < 3800, took_shortcut
