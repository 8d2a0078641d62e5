"""Unit tests of exo_reference.session_timeline: a ramped channel, its derivatives and its pieces,
the phase integrated from the cadence, and the time at which the phase reaches a value.

Expected values come from the smoothstep polynomial written out here and from numerical
integration and differentiation, never from the channels themselves."""
from __future__ import annotations

import numpy as np
import pytest

from exo_reference.session_timeline import CadenceChannel, Channel, Timeline

PERIOD = 1.2


def ramp(t, t0, a, b, d):
    """a -> b over [t0, t0 + d] along 10u^3 - 15u^4 + 6u^5, held at both ends."""
    u = np.clip((np.asarray(t, dtype=float) - t0) / d, 0.0, 1.0)
    return a + (b - a) * (10 * u**3 - 15 * u**4 + 6 * u**5)


def cadence_channel() -> CadenceChannel:
    """Cadence 1 from phase 0.25, then a ramp 1 -> 0.6 over [2, 3.5] s."""
    channel = CadenceChannel(1.0, 0.25, PERIOD)
    channel.add(2.0, 1.0, 0.6, 1.5, 0.25 + 2.0 / PERIOD)
    return channel


def test_a_ramp_follows_the_smoothstep_and_holds_at_both_ends():
    channel = Channel(2.0)
    channel.add(1.0, 2.0, 5.0, 2.0)
    t = np.linspace(0.0, 4.0, 4001)
    value, first, second = channel.evaluate(t)[:3]
    np.testing.assert_allclose(value, ramp(t, 1.0, 2.0, 5.0, 2.0), atol=1e-12)
    h = t[1] - t[0]
    np.testing.assert_allclose(first[1:-1], (value[2:] - value[:-2]) / (2 * h), atol=1e-5)
    # (at the ramp's ends the third derivative jumps: the difference quotient is off by h s'''/6)
    np.testing.assert_allclose(second[1:-1], (value[2:] - 2 * value[1:-1] + value[:-2]) / h**2,
                               atol=5e-3)
    assert np.abs(second).max() > 4.0
    assert channel.value(0.5) == 2.0 and channel.value(3.5) == 5.0
    assert channel.value(2.0) == pytest.approx(3.5, abs=1e-12)
    assert channel.target == 5.0 and channel.busy_until == 3.0


def test_a_step_jumps_and_a_new_piece_replaces_the_later_ones():
    channel = Channel(1.0)
    channel.add(1.0, 1.0, 3.0, 2.0)
    channel.add(4.0, 3.0, 4.0, 0.0)
    assert channel.value(3.99) == 3.0 and channel.value(4.0) == 4.0
    channel.add(2.0, 9.0, 0.5, 0.0)              # a step at 2 s: the one at 4 s goes
    assert channel.t0 == [0.0, 1.0, 2.0] and channel.target == 0.5
    assert channel.value(5.0) == 0.5
    channel.truncate_after(1.5)
    assert channel.t0 == [0.0, 1.0] and channel.value(5.0) == 3.0


def test_the_phase_is_the_integral_of_the_cadence():
    channel = cadence_channel()
    t = np.linspace(0.0, 6.0, 60001)
    cadence = np.where(t < 2.0, 1.0, ramp(t, 2.0, 1.0, 0.6, 1.5))
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (cadence[1:] + cadence[:-1]) * np.diff(t))))
    phi, dphi, ddphi = channel.phases(t)
    np.testing.assert_allclose(phi, 0.25 + integral / PERIOD, atol=1e-9)
    np.testing.assert_allclose(dphi, cadence / PERIOD, atol=1e-12)
    h = t[1] - t[0]
    np.testing.assert_allclose(ddphi[1:-1], (dphi[2:] - dphi[:-2]) / (2 * h), atol=1e-6)
    assert channel.phase(6.0) == pytest.approx(phi[-1], abs=1e-12)


@pytest.mark.parametrize("target, t_from", [(0.5, 0.0), (2.2, 0.0), (2.9, 1.0), (4.0, 2.5),
                                            (0.1, 3.0)])
def test_the_time_of_a_phase_inverts_the_phase(target, t_from):
    channel = cadence_channel()
    when = channel.time_of_phase(target, t_from)
    assert when >= t_from
    if channel.phase(t_from) >= target:
        assert when == pytest.approx(t_from, abs=1e-9)      # reached already: at once
    else:
        assert channel.phase(when) == pytest.approx(target, abs=1e-9)


def test_a_timeline_starts_standing_with_the_initial_factors():
    timeline = Timeline({"cadence": 0.8, "rom": 0.9, "step_height": 1.1}, 0.5, (0.1, 0.2), PERIOD)
    assert timeline.mode_at(0.0) == "standing" and timeline.next_event(0.0) is None
    assert [timeline.factor(n).target for n in ("cadence", "rom", "step_height")] == [0.8, 0.9, 1.1]
    assert timeline.weight.target == 0.0
    np.testing.assert_array_equal(timeline.weight.extra[0], [0.1, 0.2])
    assert timeline.cadence.phase(0.0) == 0.5
    timeline.add_event(2.0, "walking", "ramp done")
    timeline.add_event(1.0, "starting", "start")
    assert [timeline.mode_at(t) for t in (0.5, 1.0, 1.5, 2.5)] == ["standing", "starting",
                                                                    "starting", "walking"]
    assert timeline.next_event(1.0)[:2] == (2.0, "walking")
    assert timeline.standing_at() == 0.0
