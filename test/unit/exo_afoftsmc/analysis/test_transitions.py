"""analysis.transitions: the session's transitions read from /exo_reference/mode of synthetic
run bags (sorted, re-deliveries dropped, oddities warned, malformed messages a clear error), and
a bag without that topic analysed as before."""
from __future__ import annotations

import numpy as np
import pytest

from exo_afoftsmc.analysis.messages import MODE_TOPIC
from exo_afoftsmc.analysis.modes import mode_metrics, step_modes
from exo_afoftsmc.analysis.report import write_report
from exo_afoftsmc.analysis.run import load_run, run_metrics
from exo_afoftsmc.base.errors import BagError
from synthetic_runs import (DIAG, DT, F64, T_NS, Scenario, assert_metrics, expected_metrics,
                            float_array, write_run_bag)
from synthetic_sessions import GAIT_START_NS, SESSION, WARN, mode_extra, mode_message


def test_transitions_sorted_by_stamp_and_duplicate_dropped(session_run):
    modes = session_run.modes
    assert [(c.stamp_ns, c.mode, c.previous, c.reason) for c in modes] == \
        [(stamp, mode, previous, reason) for stamp, mode, previous, reason, *_ in SESSION]
    assert [c.forced for c in modes] == [level == WARN for *_, level, _ in SESSION]
    for change, (stamp, *_) in zip(modes, SESSION):
        assert change.t == pytest.approx(stamp * 1e-9, abs=1e-12)
        assert change.gait_time == pytest.approx((stamp - GAIT_START_NS) * 1e-9, abs=1e-12)
        assert (change.cadence, change.rom, change.step_height) == (0.9, 1.0, 0.05)
    assert session_run.counts["mode_messages"] == sum(len(s[-1]) for s in SESSION)
    assert session_run.counts["mode_duplicates"] == 1
    assert not [w for w in session_run.warnings if MODE_TOPIC in w]


def test_bag_without_mode_topic_analyses_as_before(modeless_bag, session_run, sc, tmp_path):
    run = load_run(modeless_bag)
    assert run.modes == ()
    assert "mode_messages" not in run.counts
    assert set(step_modes(run)) == {"unknown"}
    assert_metrics(run_metrics(run), expected_metrics(sc.t, sc.e, sc.u, sc.s, DT))
    assert run_metrics(run) == run_metrics(session_run)
    for attr in ("stamp_ns", "q", "dq", "q_d", "dq_d", "u_cmd", "u_applied"):
        np.testing.assert_array_equal(getattr(run, attr), getattr(session_run, attr))
    assert run.warnings == session_run.warnings
    paths = write_report([run], [run_metrics(run)], tmp_path, "plain")
    assert set(paths) == {"report", "csv"}
    assert "Per mode" not in paths["report"].read_text()
    assert not (tmp_path / "metrics_by_mode.csv").exists()


def test_unknown_modes_foreign_messages_and_broken_chain_are_warned(tmp_path):
    sc = Scenario(n=300)
    extra = mode_extra([
        (0, mode_message(0, "standing", "", "session start")),
        (10 * T_NS, mode_message(10 * T_NS, "x", name="exo_plant_sim: loop")),
        (100 * T_NS, mode_message(100 * T_NS, "jogging", "standing", "why not")),
        (200 * T_NS, mode_message(200 * T_NS, "stopping", "walking", "stop requested")),
    ])
    run = load_run(write_run_bag(tmp_path / "odd", sc, extra=extra))
    assert [c.mode for c in run.modes] == ["standing", "jogging", "stopping"]
    modes = step_modes(run)
    assert (modes[99], modes[100], modes[200]) == ("standing", "jogging", "stopping")
    assert list(mode_metrics(run)) == ["standing", "jogging", "stopping"]
    text = "\n".join(run.warnings)
    assert "unknown mode(s) ['jogging']" in text
    assert f"1 message(s) on {MODE_TOPIC} without" in text
    assert "previous 'walking', recorded 'jogging'" in text


def test_transitions_all_after_the_run_are_warned(tmp_path):
    sc = Scenario(n=200)
    stamp = 10**18  # a wall-clock stamp against simulated time
    run = load_run(write_run_bag(tmp_path / "wall", sc, extra=mode_extra(
        [(0, mode_message(stamp, "standing"))])))
    assert set(step_modes(run)) == {"unknown"}
    assert any("every transition is after the last analysed step" in w for w in run.warnings)


# --------------------------------------------------------------------------- malformed

def _bad(kind: str) -> tuple[str, bytes]:
    if kind == "wrong_type":
        return F64, float_array([1.0])
    if kind == "bad_bytes":
        return DIAG, b"\x00\x01\x00\x00\xff\xff\xff"
    values = {"not_a_number": {"gait_time": "soon"}, "missing_key": {"reason": None},
              "empty_mode": {"mode": "  "}, "infinite_gait_time": {"gait_time": "inf"}}[kind]
    return DIAG, mode_message(5 * T_NS, "standing", values=values)


@pytest.mark.parametrize("kind, problem", [
    ("wrong_type", "has type std_msgs/msg/Float64MultiArray, expected "
                   "diagnostic_msgs/msg/DiagnosticArray"),
    ("bad_bytes", "a message is not a valid diagnostic_msgs/msg/DiagnosticArray"),
    ("not_a_number", "message 0 (stamp 0.005000000 s): gait_time 'soon' is not a number"),
    ("missing_key", "message 0 (stamp 0.005000000 s) lacks the value(s) ['reason']"),
    ("empty_mode", "has an empty mode"),
    ("infinite_gait_time", "gait_time 'inf' is not finite"),
])
def test_malformed_mode_message_is_a_clear_error(tmp_path, kind, problem):
    msgtype, data = _bad(kind)
    bag = write_run_bag(tmp_path / kind, Scenario(n=50), extra=[
        (MODE_TOPIC, msgtype, "transient_local", 5 * T_NS, data)])
    with pytest.raises(BagError) as info:
        load_run(bag)
    text = str(info.value)
    assert MODE_TOPIC in text and problem in text and kind in text
