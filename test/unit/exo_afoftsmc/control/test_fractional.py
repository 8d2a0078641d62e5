"""Grünwald–Letnikov operator (eq 11-14)."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.fractional import GLOperator, gl_weight_sum, gl_weights


def binom_general(a, j):
    out = 1.0
    for i in range(j):
        out *= (a - i) / (i + 1)
    return out


@pytest.mark.parametrize("order", [-1.7, -0.5, 0.3, 0.9, 1.5])
def test_weights_match_direct_binomial_sum(order):
    w = gl_weights(order, 60)
    direct = [(-1) ** j * binom_general(order, j) for j in range(60)]
    np.testing.assert_allclose(w, direct, rtol=1e-12, atol=1e-300)


def test_integer_orders_give_classical_differences():
    np.testing.assert_allclose(gl_weights(1.0, 4), [1, -1, 0, 0])
    np.testing.assert_allclose(gl_weights(2.0, 4), [1, -2, 1, 0])
    np.testing.assert_allclose(gl_weights(-1.0, 4), [1, 1, 1, 1])


@pytest.mark.parametrize("order,L", [(-1.7, 10), (-1.7, 1000), (-0.5, 300), (0.4, 50)])
def test_weight_sum_matches_lemma_1(order, L):
    assert gl_weights(order, L + 1).sum() == pytest.approx(gl_weight_sum(order, L), rel=1e-9)
    expected = math.gamma(L + 1 - order) / (math.gamma(1 - order) * math.gamma(L + 1)) if L < 150 else None
    if expected is not None:
        assert gl_weight_sum(order, L) == pytest.approx(expected, rel=1e-10)


def test_negative_order_weights_grow_like_power_law():
    w = gl_weights(-1.7, 2001)
    assert np.all(np.diff(w[1:]) > 0)
    ratio = w[2000] / w[1000]
    assert ratio == pytest.approx(2 ** 0.7, rel=1e-3)


def direct_gl(order, dt, g, L):
    w = gl_weights(order, L + 1)
    out = np.zeros_like(g)
    for k in range(len(g)):
        for j in range(min(k, L) + 1):
            out[k] += w[j] * g[k - j]
    return dt ** (-order) * out


@pytest.mark.parametrize("L", [1, 5, 37])
def test_ring_buffer_operator_matches_direct_sum(L):
    rng = np.random.default_rng(L)
    g = rng.normal(size=(120, 2))
    op = GLOperator(-1.7, 0.001, L)
    got = np.array([op.push(gk) for gk in g])
    np.testing.assert_allclose(got, direct_gl(-1.7, 0.001, g, L), rtol=1e-12, atol=1e-18)


def test_peek_equals_next_push_and_does_not_store():
    rng = np.random.default_rng(1)
    op = GLOperator(-1.7, 0.001, 7)
    for gk in rng.normal(size=(20, 2)):
        op.push(gk)
    nxt = rng.normal(size=2)
    peeked = op.peek(nxt)
    peeked_again = op.peek(nxt)
    np.testing.assert_allclose(peeked, peeked_again)
    np.testing.assert_allclose(op.push(nxt), peeked, rtol=1e-13)


def test_half_integral_of_constant_matches_analytic():
    # I^0.5 of 1 is 2 sqrt(t/pi); GL converges to it as T -> 0
    dt, n = 1e-4, 10000
    op = GLOperator(-0.5, dt, n, channels=1)
    for _ in range(n):
        out = op.push(np.ones(1))
    t = (n - 1) * dt
    assert out[0] == pytest.approx(2 * math.sqrt(t / math.pi), rel=2e-3)


def test_reset_clears_history():
    op = GLOperator(-1.7, 0.001, 10)
    first = op.push(np.array([1.0, 2.0]))
    op.push(np.array([3.0, 4.0]))
    op.reset()
    np.testing.assert_allclose(op.push(np.array([1.0, 2.0])), first)


@pytest.mark.parametrize("kwargs,name", [
    (dict(order=-1.7, dt=0.0, memory=10), "dt"),
    (dict(order=-1.7, dt=0.001, memory=0), "memory"),
    (dict(order=float("nan"), dt=0.001, memory=10), "lambda"),
])
def test_bad_parameters_rejected(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        GLOperator(**kwargs)
