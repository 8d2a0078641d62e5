"""Unit tests of exo_reference.trajectory: quintic Hermite sampling of trajectory points."""
from __future__ import annotations

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_reference.gait import GaitConfig, GaitReference
from exo_reference.trajectory import TrajectorySampler, sample_points

DT = 0.001


class Quintic:
    """A known quintic per joint, coefficients c[k, j] of t^k."""

    def __init__(self, coef: np.ndarray) -> None:
        self.c = np.asarray(coef, dtype=float)

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)[:, None]
        k = np.arange(6)
        q = sum(self.c[i] * t**i for i in k)
        dq = sum(i * self.c[i] * t ** (i - 1) for i in k[1:])
        ddq = sum(i * (i - 1) * self.c[i] * t ** (i - 2) for i in k[2:])
        return q, dq, ddq


POLY_A = Quintic([[0.1, -0.2], [0.5, 0.3], [-0.4, 0.8], [0.3, -0.6], [-0.2, 0.25], [0.07, -0.05]])
POLY_B = Quintic([[-0.3, 0.4], [0.2, -0.1], [0.6, 0.2], [-0.1, 0.3], [0.05, -0.1], [-0.02, 0.03]])


def _sampler(poly: Quintic, times: np.ndarray, dt: float = DT) -> TrajectorySampler:
    return TrajectorySampler(times, *poly(times), dt=dt)


def test_reproduces_a_quintic_exactly() -> None:
    knots = np.array([0.0, 0.13, 0.5, 0.52, 1.1, 1.7, 2.0])
    sampler = _sampler(POLY_A, knots)
    t = np.random.default_rng(3).uniform(0.0, 2.0 - DT, 300)
    q, dq, ddq = POLY_A(t)
    q_n, dq_n, _ = POLY_A(t + DT)
    for k, tk in enumerate(t):
        s = sampler.sample(tk)
        np.testing.assert_allclose(s.q, q[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.dq, dq[k], rtol=0, atol=1e-11)
        np.testing.assert_allclose(s.ddq, ddq[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.q_next, q_n[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.dq_next, dq_n[k], rtol=0, atol=1e-11)


def test_knots_are_reproduced_exactly() -> None:
    rng = np.random.default_rng(7)
    times = np.cumsum(rng.uniform(0.005, 0.05, 12))
    q, dq, ddq = rng.normal(size=(3, 12, 2))
    sampler = TrajectorySampler(times, q, dq, ddq, dt=DT)
    for k in range(times.size - 1):
        s = sampler.sample(times[k])
        np.testing.assert_array_equal(s.q, q[k])
        np.testing.assert_array_equal(s.dq, dq[k])
        np.testing.assert_array_equal(s.ddq, ddq[k])
    last = sampler.sample(times[-1] - DT)
    np.testing.assert_allclose(last.q_next, q[-1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(last.dq_next, dq[-1], rtol=0, atol=1e-9)


def test_gait_through_10ms_points_matches_the_gait() -> None:
    gait = GaitReference(GaitConfig(ramp_time=0.5, cadence_scale=1.2))
    times, q, dq, ddq = sample_points(gait, 0.0, 4.0, 0.01)
    sampler = TrajectorySampler(times, q, dq, ddq, dt=DT)
    t = np.arange(0.0, 4.0 - DT, 0.0007)
    errors = np.zeros(5)
    for tk in t:
        a, b = sampler.sample(tk), gait.sample(tk)
        errors = np.maximum(errors, [np.abs(getattr(a, f) - getattr(b, f)).max()
                                     for f in ("q", "dq", "ddq", "q_next", "dq_next")])
    assert errors[0] < 1e-6 and errors[3] < 1e-6
    assert errors[1] < 1e-4 and errors[4] < 1e-4
    assert errors[2] < 1e-1


def test_sample_points_grid() -> None:
    gait = GaitReference()
    times, q, dq, ddq = sample_points(gait, 0.5, 1.0, 0.03)
    np.testing.assert_allclose(np.diff(times), 0.03, rtol=1e-12)
    assert times[0] == 0.5 and 1.0 <= times[-1] < 1.03
    assert q.shape == dq.shape == ddq.shape == (times.size, 2)
    np.testing.assert_array_equal(q, gait.evaluate(times)[0])
    assert sample_points(gait, 0.0, 1.0, 0.25)[0].tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    with pytest.raises(ParameterError, match="spacing"):
        sample_points(gait, 0.0, 1.0, 0.0)
    with pytest.raises(ParameterError, match="t1"):
        sample_points(gait, 1.0, 1.0, 0.01)


def test_extend_replaces_overlapping_points() -> None:
    old_t = np.linspace(0.0, 1.0, 11)
    sampler = _sampler(POLY_A, old_t)
    new_t = np.linspace(0.55, 1.5, 20)
    sampler.extend(new_t, *POLY_B(new_t))
    assert sampler.start == 0.0 and sampler.end == pytest.approx(1.5)
    assert len(sampler) == 6 + 20
    for t in (0.05, 0.3, 0.45):
        np.testing.assert_allclose(sampler.sample(t).q, POLY_A(np.array([t]))[0][0], atol=1e-12)
    for t in (0.55, 0.8, 1.0, 1.3):
        np.testing.assert_allclose(sampler.sample(t).q, POLY_B(np.array([t]))[0][0], atol=1e-12)
    bridge = sampler.sample(0.5)
    np.testing.assert_allclose(bridge.q, POLY_A(np.array([0.5]))[0][0], atol=0)


def test_extend_rebuilds_the_bridge_segment() -> None:
    old_t = np.linspace(0.0, 1.0, 11)
    sampler = _sampler(POLY_A, old_t)
    sampler.extend(np.array([1.0, 1.4]), *POLY_A(np.array([1.0, 1.4])))
    t = np.array([0.95, 1.0, 1.2, 1.39])
    for k, s in enumerate(sampler.sample(x) for x in t):
        np.testing.assert_allclose(s.q, POLY_A(t)[0][k], atol=1e-12)
    assert len(sampler) == 12


def test_extend_before_start_replaces_everything() -> None:
    sampler = _sampler(POLY_A, np.linspace(1.0, 2.0, 5))
    new_t = np.linspace(0.0, 0.5, 6)
    sampler.extend(new_t, *POLY_B(new_t))
    assert (sampler.start, sampler.end, len(sampler)) == (0.0, 0.5, 6)
    with pytest.raises(InputError, match="at least 2"):
        sampler.extend(np.array([-1.0]), *POLY_B(np.array([-1.0])))


def test_discard_before_keeps_sampling_possible() -> None:
    times = np.linspace(0.0, 2.0, 21)
    sampler = _sampler(POLY_A, times)
    sampler.discard_before(1.05)
    assert sampler.start == pytest.approx(1.0) and len(sampler) == 11
    np.testing.assert_allclose(sampler.sample(1.05).q, POLY_A(np.array([1.05]))[0][0], atol=1e-12)
    with pytest.raises(InputError):
        sampler.sample(0.5)


def test_out_of_range_times_raise() -> None:
    sampler = _sampler(POLY_A, np.linspace(1.0, 2.0, 11))
    sampler.sample(1.0)
    sampler.sample(2.0 - DT)
    for t in (0.999, 2.0 - DT + 1e-6, 2.0, 5.0):
        with pytest.raises(InputError) as info:
            sampler.sample(t)
        message = str(info.value)
        assert repr(t) in message and "1.0" in message and "1.999" in message
    with pytest.raises(InputError):
        sampler.sample(float("nan"))


@pytest.mark.parametrize(
    ("times", "q", "match"),
    [
        (np.array([0.0]), np.zeros((1, 2)), "at least 2"),
        (np.array([0.0, 0.1, 0.1]), np.zeros((3, 2)), "strictly increasing"),
        (np.array([0.0, 0.2, 0.1]), np.zeros((3, 2)), "strictly increasing"),
        (np.array([0.0, np.nan, 0.3]), np.zeros((3, 2)), "NaN"),
        (np.array([0.0, 0.1, 0.2]), np.zeros((3, 3)), "shape"),
        (np.array([0.0, 0.1, 0.2]), np.zeros(3), "shape"),
        (np.zeros((3, 1)), np.zeros((3, 2)), "1-D"),
        (np.array([0.0, 0.1, 0.2]), np.array([[0.0, 0.0], [np.inf, 0.0], [0.0, 0.0]]), "q contains"),
        (np.array(["a", "b"]), np.zeros((2, 2)), "numeric"),
    ],
)
def test_malformed_points_raise(times: np.ndarray, q: np.ndarray, match: str) -> None:
    zeros = np.zeros((np.shape(times)[0], 2))
    with pytest.raises(InputError, match=match):
        TrajectorySampler(times, q, zeros, zeros, dt=DT)


def test_malformed_extend_and_dt() -> None:
    sampler = _sampler(POLY_A, np.linspace(0.0, 1.0, 5))
    with pytest.raises(InputError, match="dq must have shape"):
        sampler.extend(np.array([1.2, 1.4]), np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(InputError, match="strictly increasing"):
        sampler.extend(np.array([1.4, 1.2]), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
    assert sampler.end == 1.0 and len(sampler) == 5
    for dt in (0.0, -0.001):
        with pytest.raises(ParameterError, match="dt"):
            TrajectorySampler(np.array([0.0, 1.0]), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), dt=dt)


def test_x_d_next_is_the_next_step() -> None:
    sampler = _sampler(POLY_B, np.linspace(0.0, 1.0, 9), dt=0.002)
    for t in (0.0, 0.124, 0.125, 0.5, 0.996):
        np.testing.assert_allclose(sampler.sample(t).x_d_next, sampler.sample(t + 0.002).x_d, rtol=0, atol=1e-14)
