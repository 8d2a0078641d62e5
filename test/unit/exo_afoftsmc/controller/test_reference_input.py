"""Unit tests of exo_afoftsmc.controller.reference_input: where a received trajectory starts on
the states' time axis (stamp 0: the first state after it; else its stamp), continuation and
replacement of windows, a restart after a time reset, and exact samples at epoch stamps.

The points come from a cubic, which the quintic interpolation reproduces: the expected values
are the cubic's, at the time the convention gives."""
from __future__ import annotations

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError
from exo_afoftsmc.controller.reference_input import ReferenceInput

DT = 0.001
MS = 1_000_000
EPOCH_NS = 1_765_000_000_123_456_789          # a robot's wall clock, not a whole second


def cubic(t: np.ndarray, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, dq, ddq (N, 2) of (0.1 + 0.2 t + 0.3 t^2 + shift, 0.5 - 0.1 t^3)."""
    t = np.asarray(t, dtype=float)
    q = np.column_stack((0.1 + 0.2 * t + 0.3 * t**2 + shift, 0.5 - 0.1 * t**3))
    dq = np.column_stack((0.2 + 0.6 * t, -0.3 * t**2))
    ddq = np.column_stack((np.full_like(t, 0.6), -0.6 * t))
    return q, dq, ddq


def window(duration: float = 2.0, shift: float = 0.0) -> tuple[np.ndarray, ...]:
    """Points every 10 ms from time_from_start 0 to ``duration`` [s]."""
    times = np.round(np.arange(0.0, duration + 1e-9, 0.01), 9)
    return (times, *cubic(times, shift))


def test_a_trajectory_stamped_0_waits_for_the_first_state():
    ref = ReferenceInput(DT)
    assert not ref.ready
    assert ref.take(0, window(), None) is False          # nothing placed yet, nothing replaced
    assert ref.ready and ref.sampler is None
    assert ref.place_pending(EPOCH_NS) is True and ref.origin_ns == EPOCH_NS
    assert ref.place_pending(EPOCH_NS + MS) is False     # placed once
    s = ref.sample(EPOCH_NS + 30 * MS)
    q, dq, _ = cubic(np.array([0.03]))
    np.testing.assert_allclose(s.q, q[0], atol=1e-12)
    np.testing.assert_allclose(s.dq, dq[0], atol=1e-12)


def test_a_trajectory_stamped_0_after_a_state_starts_at_that_state():
    ref = ReferenceInput(DT)
    assert ref.take(0, window(), EPOCH_NS + 7 * MS) is True
    assert ref.origin_ns == EPOCH_NS + 7 * MS and ref.pending is None


def test_a_state_on_a_point_samples_the_point_exactly_at_epoch_stamps():
    ref = ReferenceInput(DT)
    times, q, dq, ddq = window()
    assert ref.take(EPOCH_NS, (times, q, dq, ddq), None) is True
    for k in (0, 1, 37, 150):
        s = ref.sample(EPOCH_NS + k * 10 * MS)
        np.testing.assert_array_equal(s.q, q[k])
        np.testing.assert_array_equal(s.dq, dq[k])


def test_a_later_window_continues_and_an_earlier_one_replaces():
    ref = ReferenceInput(DT)
    ref.take(EPOCH_NS, window(), None)
    later = EPOCH_NS + 500 * MS
    assert ref.take(later, window(shift=1.0), None) is False         # continues
    assert ref.origin_ns == EPOCH_NS
    np.testing.assert_allclose(ref.sample(EPOCH_NS + 200 * MS).q, cubic(np.array([0.2]))[0][0],
                               atol=1e-12)
    np.testing.assert_allclose(ref.sample(later + 300 * MS).q,
                               cubic(np.array([0.3]), shift=1.0)[0][0], atol=1e-12)
    assert ref.take(EPOCH_NS, window(shift=2.0), None) is True       # same start: replaces
    np.testing.assert_allclose(ref.sample(EPOCH_NS + 900 * MS).q,
                               cubic(np.array([0.9]), shift=2.0)[0][0], atol=1e-12)


def test_after_a_time_reset_only_a_trajectory_stamped_0_starts_again():
    ref = ReferenceInput(DT)
    ref.take(0, window(), 5 * MS)
    ref.restart(2 * MS)
    assert ref.origin_ns == 2 * MS
    np.testing.assert_allclose(ref.sample(12 * MS).q, cubic(np.array([0.01]))[0][0], atol=1e-12)
    stamped = ReferenceInput(DT)
    stamped.take(EPOCH_NS, window(), None)
    stamped.restart(2 * MS)
    assert stamped.origin_ns == EPOCH_NS


def test_points_a_second_behind_the_state_are_forgotten():
    ref = ReferenceInput(DT)
    ref.take(EPOCH_NS, window(duration=3.0), None)
    ref.forget_before(EPOCH_NS + 2500 * MS)
    ref.sample(EPOCH_NS + 1500 * MS)
    with pytest.raises(InputError, match="outside the covered span"):
        ref.sample(EPOCH_NS + 1400 * MS)
    ref.forget_before(0)                       # before the origin: nothing to forget
    ref.sample(EPOCH_NS + 1500 * MS)
