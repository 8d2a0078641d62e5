"""Unit tests of exo_reference.session: modes and legal transitions, C2 continuity at every
transition and change, the integrated phase, scripted sessions, e-stop, determinism.

Expected values come from an independent construction in this file (the quintic smoothstep and
a numerically integrated phase) or from exo_reference.gait, never from the session itself."""
from __future__ import annotations

import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_reference.gait import GaitConfig, GaitReference
from exo_reference.session import Session, SessionConfig

T0 = 1.2289            # builtin period of the gait data [s]
DT = 0.001
SCRIPT = "stand 1; walk 6 cadence=1.0; walk 4 cadence=0.8; stop"


def smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def integrated_phase(t, pieces):
    """Phase at times t of a cadence made of (t_start, c_from, c_to, ramp) pieces, integrated
    numerically on a fine grid from the first piece (phase 0 there)."""
    grid = np.arange(pieces[0][0], t.max() + 1e-3, 1e-5)
    c = np.full(grid.shape, pieces[0][1])
    for ta, c0, c1, d in pieces:
        after = grid >= ta
        c[after] = c0 + (c1 - c0) * smoothstep((grid[after] - ta) / d) if d > 0 else c1
    phase = np.concatenate(([0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * np.diff(grid)))) / T0
    return np.interp(t, grid, phase)


@pytest.fixture(scope="module")
def scripted() -> Session:
    return Session(GaitConfig(), SessionConfig(script=SCRIPT))


def modes(session):
    return [(tr.mode, tr.reason) for tr in session.transitions]


# ------------------------------------------------------------------ config

@pytest.mark.parametrize("kwargs, name", [
    (dict(stop_phases=(1.0,)), "session.stop_phases"), (dict(stop_phases=()), "session.stop_phases"),
    (dict(start_steps=0.0), "session.start_steps"), (dict(change_time=-1.0), "session.change_time"),
    (dict(standing=(0.0, 0.1, 0.2)), "session.standing"),
    (dict(standing=(math.nan, 0.0)), "session.standing")])
def test_bad_session_config_is_refused_by_name(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        SessionConfig(**kwargs)


def test_standing_outside_the_range_of_motion_is_refused():
    with pytest.raises(ParameterError, match="session.standing"):
        Session(GaitConfig(), SessionConfig(standing=(0.0, -0.5)))


def test_a_script_that_leaves_the_range_of_motion_is_refused_at_construction():
    with pytest.raises(ParameterError, match="script item 2 'walk 2 rom=2'.*range of motion"):
        Session(GaitConfig(), SessionConfig(script="stand 1; walk 2 rom=2"))


def test_a_gait_ramp_is_refused_in_a_session():
    with pytest.raises(ParameterError, match="gait.ramp_time"):
        Session(GaitConfig(ramp_time=1.0))


# ------------------------------------------------------------------ the scripted timeline

def test_script_runs_through_every_mode_at_independently_computed_times(scripted):
    tr = scripted.transitions
    assert [t.mode for t in tr] == ["standing", "starting", "walking", "stopping", "standing"]
    assert [t.previous for t in tr] == ["", "standing", "starting", "walking", "stopping"]
    assert tr[1].t == pytest.approx(1.0)
    assert tr[2].t == pytest.approx(1.0 + T0)                 # 2 steps = one cycle at cadence 1
    # 6 cycles at cadence 1, then the ramp 1 -> 0.8 over 1 s, and 4 more cycles
    ramp_start = 1.0 + 6 * T0
    pieces = [(1.0, 1.0, 1.0, 0.0), (ramp_start, 1.0, 0.8, 1.0)]
    grid = np.linspace(ramp_start, ramp_start + 8.0, 800001)
    stop_at = float(np.interp(10.0, integrated_phase(grid, pieces), grid))
    assert tr[3].t == pytest.approx(stop_at, abs=2e-6)
    # the 10th cycle ends on a right heel strike (stop phase 0): the blend starts at once
    assert tr[4].t == pytest.approx(stop_at + T0 / 0.8, abs=2e-6)    # 2 steps at cadence 0.8
    assert tr[4].reason == "stopped" and tr[3].cadence == pytest.approx(0.8)
    assert scripted.mode_at(0.5) == "standing" and scripted.mode_at(5.0) == "walking"
    assert scripted.mode_at(tr[4].t + 5.0) == "standing"


def test_standing_holds_the_posture_and_stopping_ends_in_it():
    session = Session(GaitConfig(), SessionConfig(script=SCRIPT, standing=(0.05, 0.1)))
    end = session.transitions[-1].t
    t = np.concatenate((np.linspace(0.0, 0.999, 50), np.linspace(end, end + 3.0, 50)))
    q, dq, ddq = session.evaluate(t)
    np.testing.assert_allclose(q, np.tile([0.05, 0.1], (100, 1)), atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-12)


def test_walking_at_constant_factors_is_the_plain_gait():
    cfg = GaitConfig(cadence_scale=1.2, rom_scale=0.8, step_height_scale=1.1, phase=0.25)
    session = Session(cfg, SessionConfig(script="stand 0.5; walk 20"))
    walking = session.transitions[2].t
    t = np.linspace(walking, walking + 6.0, 3001)
    q, dq, ddq = session.evaluate(t)
    q_ref, dq_ref, ddq_ref = GaitReference(cfg).evaluate(t - 0.5)
    np.testing.assert_allclose(q, q_ref, atol=1e-10)
    np.testing.assert_allclose(dq, dq_ref, atol=1e-9)
    np.testing.assert_allclose(ddq, ddq_ref, atol=1e-7)


def test_start_ramp_is_the_smoothstep_times_the_gait():
    session = Session(GaitConfig(), SessionConfig(script="stand 1; walk 5"))
    t = np.linspace(1.0, 1.0 + T0, 501)
    q = session.evaluate(t)[0]
    gait_q = GaitReference().evaluate(t - 1.0)[0]
    s = smoothstep((t - 1.0) / T0)[:, None]
    np.testing.assert_allclose(q, s * gait_q, atol=1e-10)     # standing posture (0, 0)


def test_cadence_change_integrates_the_phase():
    session = Session(GaitConfig(), SessionConfig(script="stand 0.2; walk 3; walk 6 cadence=0.7"))
    ramp_start = 0.2 + 3 * T0
    t = np.linspace(ramp_start + 1.5, ramp_start + 6.0, 901)      # after the 1 s ramp
    phase = integrated_phase(t, [(0.2, 1.0, 1.0, 0.0), (ramp_start, 1.0, 0.7, 1.0)])
    slow = GaitReference(GaitConfig(cadence_scale=0.7))
    q_expected = slow.evaluate(phase * slow.period)[0]            # the slow gait at that phase
    np.testing.assert_allclose(session.evaluate(t)[0], q_expected, atol=2e-7)
    # rescaling the phase instead (q(c t)) would be off by far more
    rescaled = slow.evaluate((t - 0.2) * 1.0)[0]
    assert np.abs(rescaled - q_expected).max() > 0.05


def test_stop_waits_for_the_next_stop_phase():
    session = Session(GaitConfig(), SessionConfig(stop_phases=(0.0, 0.5)))
    session.request("start", 0.0)                               # starts at 0.1 (command_lead)
    decision = session.request("stop", 2.4)                     # acts at 2.5
    assert decision.accepted
    stopping, standing = session.transitions[-2:]
    blend_start = standing.t - T0 / 2.0 * 2.0                   # 2 steps
    phase = (blend_start - 0.1) / T0
    assert stopping.t == pytest.approx(2.5)
    next_half = math.ceil((2.5 - 0.1) / T0 * 2.0) / 2.0        # phase 1.95 at 2.5 s: 2.0
    assert phase == pytest.approx(next_half, abs=1e-9)


# ------------------------------------------------------------------ continuity

def _one_sample_changes(session, t):
    """|x(t + T/2) - x(t - T/2)| for q, dq, ddq: the change over one sample across t."""
    before = session.evaluate(np.array([t - DT / 2]))
    after = session.evaluate(np.array([t + DT / 2]))
    return [np.abs(a[0] - b[0]) for a, b in zip(after, before)]


def _gait_bounds(cadence):
    """The largest one-sample change of q, dq, ddq over a cycle of the plain gait."""
    gait = GaitReference(GaitConfig(cadence_scale=cadence))
    t = np.arange(0.0, gait.period + DT, DT / 4)
    q, dq, ddq = gait.evaluate(t)
    step = 4
    return [np.abs(x[step:] - x[:-step]).max(axis=0) for x in (q, dq, ddq)]


def _live_session():
    session = Session(GaitConfig(), SessionConfig(change_time=0.8))
    for command, t, value in [("start", 0.5, None), ("cadence", 3.0, 1.3), ("rom", 3.2, 0.8),
                              ("step_height", 5.0, 1.2), ("cadence", 5.1, 0.9), ("stop", 7.0, None),
                              ("start", 12.0, None), ("stop", 12.6, None)]:
        assert session.request(command, t, value).accepted, (command, t)
    return session


def _transition_times(session):
    times = [tr.t for tr in session.transitions[1:] if not tr.forced]
    tl = session._timeline
    for channel in (tl.cadence, tl.rom, tl.step_height, tl.weight):
        for t0, d in zip(channel.t0[1:], channel.d[1:]):
            times += [t0, t0 + d]
    return sorted(set(times))


@pytest.mark.parametrize("build", [lambda: Session(GaitConfig(), SessionConfig(script=SCRIPT)),
                                   _live_session], ids=["script", "live"])
def test_every_transition_and_change_is_c2_within_one_gait_sample(build):
    session = build()
    times = _transition_times(session)
    assert len(times) >= 6
    bounds = _gait_bounds(1.3)
    for t in times:
        for name, jump, bound in zip(("q", "dq", "ddq"), _one_sample_changes(session, t), bounds):
            assert np.all(jump <= bound), f"{name} jumps {jump} at t = {t:.4f} s (bound {bound})"


def test_derivatives_are_consistent_everywhere():
    session = _live_session()
    t = np.arange(0.0, 16.0, 0.0005)
    h = 1e-5
    q, dq, ddq = session.evaluate(t)
    qp, dqp, _ = session.evaluate(t + h)
    qm, dqm, _ = session.evaluate(t - h)
    np.testing.assert_allclose((qp - qm) / (2 * h), dq, atol=2e-5)
    np.testing.assert_allclose((dqp - dqm) / (2 * h), ddq, atol=2e-3)


def test_the_continuity_check_catches_an_estop_freeze():
    """The e-stop is the one deliberate discontinuity (velocity to zero): the same check fails
    on it, so the check above can fail."""
    session = Session(GaitConfig())
    session.request("start", 0.0)
    decision = session.request("estop", 3.0)
    assert decision.accepted
    jumps = _one_sample_changes(session, 3.0)
    assert np.any(jumps[1] > _gait_bounds(1.3)[1])


# ------------------------------------------------------------------ commands

def test_illegal_transitions_are_refused_with_a_reason_and_change_nothing():
    session = Session(GaitConfig())
    cases = [("stop", 0.0, None, "while standing")]
    for command, t, value, reason in cases:
        d = session.request(command, t, value)
        assert not d.accepted and reason in d.reason
    assert session.request("start", 1.0).accepted
    before = session.transitions
    refusals = [("start", 1.5, None, "already starting"), ("start", 4.0, None, "while walking"),
                ("rom", 4.0, 3.0, "range of motion"), ("step_height", 4.0, 3.0, "knee goes")]
    for command, t, value, reason in refusals:
        d = session.request(command, t, value)
        assert not d.accepted and reason in d.reason, d
        assert session.transitions == before
    assert session.request("stop", 5.0).accepted
    for command, t, value, reason in [("stop", 5.2, None, "while stopping"),
                                      ("start", 5.2, None, "while stopping"),
                                      ("cadence", 5.2, 1.1, "held while stopping")]:
        d = session.request(command, t, value)
        assert not d.accepted and reason in d.reason, d
    end = session.transitions[-1].t
    assert session.request("start", end + 0.5).accepted


def test_a_command_never_changes_the_reference_before_it_acts():
    session = Session(GaitConfig(), SessionConfig(script="stand 0.5; walk 30"))
    t = np.arange(0.0, 6.0, DT)
    before = session.evaluate(t)
    for command, value in [("cadence", 1.2), ("stop", None)]:
        decision = session.request(command, 4.0, value)
        assert decision.accepted and decision.t == pytest.approx(4.1)
        after = session.evaluate(t)
        early = t < decision.t
        for a, b in zip(after, before):
            assert np.array_equal(a[early], b[early])
        before = after


def test_live_stop_ends_the_script():
    session = Session(GaitConfig(), SessionConfig(script="stand 0.5; walk 3; stand 1; walk 3"))
    assert not session.script_cancelled and len(session.transitions) == 7
    assert session.request("stop", 2.0).accepted
    assert session.script_cancelled
    assert [t.mode for t in session.transitions] == ["standing", "starting", "walking",
                                                     "stopping", "standing"]


def test_estop_freezes_the_reference_and_needs_a_new_start():
    session = Session(GaitConfig(), SessionConfig(script=SCRIPT))
    decision = session.request("estop", 4.0, reason="e-stop (/exo/estop)")
    assert decision.accepted and session.halted
    last = session.transitions[-1]
    assert (last.mode, last.forced, last.t) == ("standing", True, 4.0)
    assert len(session.transitions) == 4 and session.script_cancelled
    frozen = Session(GaitConfig(), SessionConfig(script=SCRIPT)).evaluate(np.array([4.0]))[0][0]
    q, dq, ddq = session.evaluate(np.linspace(4.0, 30.0, 200))
    np.testing.assert_allclose(q, np.tile(frozen, (200, 1)), atol=1e-12)
    assert np.all(dq == 0.0) and np.all(ddq == 0.0)
    assert session.mode_at(1e4) == "standing"
    start = session.request("start", 10.0)
    assert start.accepted and session.mode_at(10.2) == "starting" and not session.halted
    q = session.evaluate(np.array([10.1, 10.1 + T0 + 0.5]))[0]
    np.testing.assert_allclose(q[0], frozen, atol=1e-12)     # the start blends from the frozen pose


def test_estop_cancels_a_start_waiting_for_its_time():
    session = Session(GaitConfig(), SessionConfig(command_lead=0.5))
    assert session.request("start", 1.0).accepted           # would act at 1.5
    decision = session.request("estop", 1.2)
    assert decision.accepted and "1 command(s) waiting" in decision.reason
    assert session.mode_at(5.0) == "standing"
    assert [t.mode for t in session.transitions] == ["standing"]


def test_several_changes_are_all_or_nothing():
    session = Session(GaitConfig())
    session.request("start", 0.0)
    before = session.transitions
    decisions = session.request_all([("cadence", 1.2), ("rom", 3.0)], 3.0)
    assert [d.accepted for d in decisions] == [False, False]
    assert "another change" in decisions[0].reason and "range of motion" in decisions[1].reason
    assert session.target("cadence") == 1.0 and session.transitions == before


def test_sessions_are_deterministic():
    a, b = _live_session(), _live_session()
    t = np.arange(0.0, 16.0, DT)
    for x, y in zip(a.evaluate(t), b.evaluate(t)):
        assert np.array_equal(x, y)
    assert a.transitions == b.transitions


def test_sample_gives_the_reference_at_t_and_t_plus_dt(scripted):
    s = scripted.sample(5.0)
    q, dq, _ = scripted.evaluate(np.array([5.0, 5.0 + DT]))
    np.testing.assert_array_equal(s.q, q[0])
    np.testing.assert_array_equal(s.q_next, q[1])
    np.testing.assert_array_equal(s.dq_next, dq[1])
    with pytest.raises(ParameterError, match="'t'"):
        scripted.sample(math.nan)


@pytest.mark.parametrize("script, cadence", [
    ("stand 0.3; walk 2 cadence=1.4; walk 1 cadence=1.1 rom=0.9; stop", 1.1),
    ("stand 0.2; walk 3 cadence=0.9; stop", 0.9), (SCRIPT, 0.8)])
def test_a_walk_of_whole_cycles_stops_at_once(script, cadence):
    """The cycles end on a right heel strike, the stop phase: the blend into standing starts
    then, not a cycle later, whatever rounding the phase's end time carries."""
    stopping, standing = Session(GaitConfig(), SessionConfig(script=script)).transitions[-2:]
    assert standing.t - stopping.t == pytest.approx(T0 / cadence, abs=1e-9)
