"""Per-mode analysis: synthetic run bags with the reference's session topic /exo_reference/mode.

The session's transitions are laid out here by hand, with the steps each one should cover; every
expected metric is computed in this file from the arrays the bag was built from (plain Python
loops via test_analysis.expected_metrics), never by the code under test.
"""
from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest

from exo_afoftsmc.analysis import runs as analysis

from exo_afoftsmc.analysis import analyze

from exo_afoftsmc.bags.message_types import serialize
from exo_afoftsmc.base.errors import BagError, InputError
from exo_afoftsmc.analysis.report import CSV_COLUMNS, MODE_CSV_COLUMNS, write_report
from test_analysis import (DIAG, DT, F64, J, T_NS, Scenario, _png_size, _t, _time,
                           assert_metrics, expected_metrics, float_array, write_run_bag)

OK, WARN = 0, 1
GAIT_START_NS = 50 * T_NS
#: (stamp, mode, previous, reason, level, log times): one bag message per log time. "starting"
#: is stamped between steps 300 and 301 and logged after "walking"; "walking" comes twice.
SESSION = (
    (GAIT_START_NS, "standing", "", "session start", OK, (50 * T_NS,)),
    (300 * T_NS + T_NS // 2, "starting", "standing", "start requested", OK, (850 * T_NS,)),
    (800 * T_NS, "walking", "starting", "start ramp done", OK, (820 * T_NS, 900 * T_NS)),
    (1400 * T_NS, "stopping", "walking", "stop requested", OK, (1400 * T_NS,)),
    (1600 * T_NS + T_NS // 4, "standing", "stopping", "stopped", OK, (1601 * T_NS,)),
    (1800 * T_NS, "starting", "standing", "start requested", OK, (1800 * T_NS,)),
    (1900 * T_NS, "standing", "starting", "e-stop", WARN, (1905 * T_NS,)),
)
#: The steps [first, stop) of each mode in SESSION, worked out by hand.
SPANS = {
    "unknown": [(0, 50)],
    "standing": [(50, 301), (1601, 1800), (1900, 2000)],
    "starting": [(301, 800), (1800, 1900)],
    "walking": [(800, 1400)],
    "stopping": [(1400, 1601)],
}
TRANSIENTS = (0.03, 0.04, 0.02, 0.05, 0.025, 0.035, 0.06)


def mode_message(stamp_ns: int, mode: str, previous: str = "", reason: str = "", *,
                 level: int = OK, values: dict[str, str | None] | None = None,
                 name: str = analysis.SESSION_STATUS, other_first: bool = False) -> bytes:
    """A DiagnosticArray as the reference publishes one transition; ``values`` overrides
    (None removes a key); ``other_first`` puts another node's status before the session's."""
    t = _t()
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status_type = t["diagnostic_msgs/msg/DiagnosticStatus"]
    fields: dict[str, str | None] = {
        "mode": mode, "previous": previous, "reason": reason,
        "gait_time": repr((stamp_ns - GAIT_START_NS) * 1e-9), "cadence": "0.9", "rom": "1.0",
        "step_height": "0.05", **(values or {})}
    status = status_type(level=level, name=name, message=mode, hardware_id="exo_reference",
                         values=[kv(key=k, value=v) for k, v in fields.items() if v is not None])
    other = status_type(level=OK, name="exo_controller: loop", message="ok", hardware_id="exo",
                        values=[kv(key="mode", value="bogus")])
    msg = t[DIAG](header=t["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=""),
                  status=[other, status] if other_first else [status])
    return serialize(msg, DIAG)


def mode_extra(messages: Sequence[tuple[int, bytes]]) -> list[tuple[str, str, str, int, bytes]]:
    return [(analysis.MODE_TOPIC, DIAG, "transient_local", log_ns, data)
            for log_ns, data in messages]


def session_scenario() -> Scenario:
    """Errors with a decaying transient from each transition, so each interval settles anew."""
    sc = Scenario(n=2000, seed=3)
    e = np.stack([0.002 * np.sin(7 * sc.t), 0.003 * np.cos(5 * sc.t)], axis=1)
    for (stamp, *_), amplitude in zip(SESSION, TRANSIENTS):
        since = sc.t - stamp * 1e-9
        e += np.where(since >= 0, amplitude * np.exp(-np.maximum(since, 0) / 0.04), 0.0)[:, None] \
            * np.array([1.0, -0.7])
    sc.e = e
    sc.q_d = sc.q + e
    sc.dq_d = sc.dq + np.gradient(e, DT, axis=0)
    return sc


def session_messages() -> list[tuple[int, bytes]]:
    return [(log_ns, mode_message(stamp, mode, previous, reason, level=level,
                                  other_first=mode == "stopping"))
            for stamp, mode, previous, reason, level, logs in SESSION for log_ns in logs]


def expected_pooled(sc: Scenario, spans: Sequence[tuple[int, int]], band: float,
                    s_band: float) -> list[dict]:
    """The metrics of the steps in ``spans`` together: point-wise over all of them, chattering
    inside each span over their total length, settle time the worst span's from its start."""
    rows = [k for a, b in spans for k in range(a, b)]
    pooled = expected_metrics(sc.t[rows], sc.e[rows], sc.u[rows], sc.s[rows], DT, band, s_band)
    for j, m in enumerate(pooled):
        m["chattering"] = (sum(abs(sc.u[k + 1, j] - sc.u[k, j])
                               for a, b in spans for k in range(a, b - 1)) / (len(rows) * DT))
        m["settle_time"] = max(
            expected_metrics(sc.t[a:b] - sc.t[a], sc.e[a:b], sc.u[a:b], None, DT, band)[j]
            ["settle_time"] for a, b in spans)
    return pooled


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return session_scenario()


@pytest.fixture(scope="module")
def session_bag(tmp_path_factory, sc) -> Path:
    return write_run_bag(tmp_path_factory.mktemp("modes") / "session", sc,
                         custom_data={"case": "nominal"}, extra=mode_extra(session_messages()))


@pytest.fixture(scope="module")
def plain_bag(tmp_path_factory, sc) -> Path:
    return write_run_bag(tmp_path_factory.mktemp("plain") / "plain", sc,
                         custom_data={"case": "nominal"})


@pytest.fixture(scope="module")
def session_run(session_bag) -> analysis.Run:
    return analysis.load_run(session_bag)


# --------------------------------------------------------------------------- reading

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
    assert not [w for w in session_run.warnings if analysis.MODE_TOPIC in w]


def test_each_step_gets_the_mode_of_the_last_transition_at_or_before_it(session_run, sc):
    got = analysis.step_modes(session_run)
    assert got.shape == (sc.n,)
    want = np.empty(sc.n, dtype=object)
    for mode, spans in SPANS.items():
        for a, b in spans:
            want[a:b] = mode
    assert list(got) == list(want)
    # On a stamp counts as at-or-before; between steps 300 and 301 belongs to 301.
    assert (got[49], got[50], got[300], got[301], got[1600], got[1601]) == \
        ("unknown", "standing", "standing", "starting", "stopping", "standing")


def test_intervals_follow_the_modes(session_run):
    intervals = analysis.mode_intervals(session_run)
    spans = sorted((a, b, mode) for mode, ss in SPANS.items() for a, b in ss)
    assert [(i.start, i.stop, i.mode) for i in intervals] == spans
    for i in intervals:
        assert i.steps == i.stop - i.start
        assert i.t_start == pytest.approx(i.start * DT, abs=1e-12)
        assert i.duration == pytest.approx(i.steps * DT, rel=1e-12)


def test_mode_metrics_equal_independent_pooled_computation(session_run, sc):
    got = analysis.mode_metrics(session_run, error_band=0.01, sliding_band=0.005)
    assert list(got) == ["unknown", "standing", "starting", "walking", "stopping"]
    for mode, spans in SPANS.items():
        assert_metrics(got[mode], expected_pooled(sc, spans, 0.01, 0.005))
    # The transients make the worst standing interval settle late; no interval is trivial.
    assert all(0.0 < m.settle_time < 0.2 for m in got["standing"])


def test_pooled_chattering_leaves_out_the_jumps_between_intervals(session_run, sc):
    got = analysis.mode_metrics(session_run)["standing"]
    rows = [k for a, b in SPANS["standing"] for k in range(a, b)]
    across = expected_metrics(sc.t[rows], sc.e[rows], sc.u[rows], None, DT)
    for g, a in zip(got, across):
        assert g.chattering != pytest.approx(a["chattering"], rel=1e-6)


def test_whole_run_in_one_mode_matches_run_metrics_with_transition_before_first_step(tmp_path):
    sc = Scenario(n=600)
    drop = range(100)
    bag = write_run_bag(tmp_path / "late_recorder", sc, drop=drop, extra=mode_extra(
        [(120 * T_NS, mode_message(50 * T_NS, "walking", "starting", "start ramp done"))]))
    run = analysis.load_run(bag)
    (change,) = run.modes
    assert change.t == pytest.approx(-0.05, abs=1e-12)
    assert set(analysis.step_modes(run)) == {"walking"}
    by_mode = analysis.mode_metrics(run, 0.01, 0.005)
    assert list(by_mode) == ["walking"]
    keep = np.arange(100, 600)
    want = expected_metrics(sc.t[keep] - sc.t[100], sc.e[keep], sc.u[keep], sc.s[keep], DT,
                            0.01, 0.005)
    assert_metrics(by_mode["walking"], want)
    assert_metrics(analysis.run_metrics(run, 0.01, 0.005), want)
    marks = analysis._mode_marks([run])
    assert marks.lines == () and marks.spans == ()
    assert marks.labels == ((0.0, "walking"),)


def test_bag_without_mode_topic_analyses_as_before(plain_bag, session_run, sc, tmp_path):
    run = analysis.load_run(plain_bag)
    assert run.modes == ()
    assert "mode_messages" not in run.counts
    assert set(analysis.step_modes(run)) == {"unknown"}
    assert_metrics(analysis.run_metrics(run), expected_metrics(sc.t, sc.e, sc.u, sc.s, DT))
    assert analysis.run_metrics(run) == analysis.run_metrics(session_run)
    for attr in ("stamp_ns", "q", "dq", "q_d", "dq_d", "u_cmd", "u_applied"):
        np.testing.assert_array_equal(getattr(run, attr), getattr(session_run, attr))
    assert run.warnings == session_run.warnings
    paths = write_report([run], [analysis.run_metrics(run)], tmp_path, "plain")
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
    run = analysis.load_run(write_run_bag(tmp_path / "odd", sc, extra=extra))
    assert [c.mode for c in run.modes] == ["standing", "jogging", "stopping"]
    modes = analysis.step_modes(run)
    assert (modes[99], modes[100], modes[200]) == ("standing", "jogging", "stopping")
    assert list(analysis.mode_metrics(run)) == ["standing", "jogging", "stopping"]
    text = "\n".join(run.warnings)
    assert "unknown mode(s) ['jogging']" in text
    assert f"1 message(s) on {analysis.MODE_TOPIC} without" in text
    assert "previous 'walking', recorded 'jogging'" in text


def test_transitions_all_after_the_run_are_warned(tmp_path):
    sc = Scenario(n=200)
    stamp = 10**18  # a wall-clock stamp against simulated time
    run = analysis.load_run(write_run_bag(tmp_path / "wall", sc, extra=mode_extra(
        [(0, mode_message(stamp, "standing"))])))
    assert set(analysis.step_modes(run)) == {"unknown"}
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
        (analysis.MODE_TOPIC, msgtype, "transient_local", 5 * T_NS, data)])
    with pytest.raises(BagError) as info:
        analysis.load_run(bag)
    text = str(info.value)
    assert analysis.MODE_TOPIC in text and problem in text and kind in text


# --------------------------------------------------------------------------- report + figures

def test_report_has_per_mode_section_and_csv(tmp_path, session_run, plain_bag, sc):
    plain = analysis.load_run(plain_bag)
    runs = [session_run, plain]
    paths = write_report(runs, [analysis.run_metrics(r) for r in runs], tmp_path, "Session")
    assert set(paths) == {"report", "csv", "modes_csv"}
    text = paths["report"].read_text()
    section = text[text.index("## Per mode"):text.index("## Figures")]
    standing_steps = sum(b - a for a, b in SPANS["standing"])
    want = expected_pooled(sc, SPANS["standing"], 0.01, 0.01)
    assert (f"| standing | {J[0]} | {standing_steps} | {standing_steps * DT:.3f} | 3 | "
            f"{want[0]['rmse']:.4f} | {want[0]['mae']:.4f} | {want[0]['mte']:.4f} | "
            f"{want[0]['rms_torque']:.4f} | {want[0]['peak_torque']:.4f} |") in section
    assert "- t = 0.050 s: — → standing (session start)" in section
    assert "standing → starting (start requested)" in section
    assert "starting → standing (e-stop) — forced" in section
    assert section.count(" — forced") == 1
    assert "No mode transitions in this bag." in section

    with open(paths["modes_csv"], newline="") as handle:
        rows = list(csv.reader(handle))
    head = ["controller", "case", "mode", "joint", "rmse", "mae", "mte", "rms_torque",
            "peak_torque", "chattering", "settle_time", "band_fraction", "steps", "bag"]
    assert rows[0] == list(MODE_CSV_COLUMNS) and rows[0][:len(head)] == head
    records = [dict(zip(rows[0], r)) for r in rows[1:]]
    assert [(r["mode"], r["joint"]) for r in records] == [(m, j) for m in SPANS for j in J]
    for record in records:
        spans = SPANS[record["mode"]]
        j = J.index(record["joint"])
        assert record["controller"] == "afoftsmc" and record["case"] == "nominal"
        assert Path(record["bag"]).name == "session"
        assert int(record["steps"]) == sum(b - a for a, b in spans)
        assert int(record["intervals"]) == len(spans)
        for key, value in expected_pooled(sc, spans, 0.01, 0.01)[j].items():
            assert float(record[key]) == pytest.approx(value, rel=1e-9, abs=1e-12), key

    with open(paths["csv"], newline="") as handle:
        plain_rows = list(csv.reader(handle))
    assert plain_rows[0] == list(CSV_COLUMNS) and len(plain_rows) == 1 + 2 * len(J)


def test_report_rejects_per_mode_metrics_that_do_not_fit(tmp_path, session_run):
    metrics = [analysis.run_metrics(session_run)]
    by_mode = analysis.mode_metrics(session_run)
    with pytest.raises(InputError, match="per-mode metric sets for 1 runs"):
        write_report([session_run], metrics, tmp_path, "x", by_mode=[by_mode, by_mode])
    with pytest.raises(InputError, match="no step is in mode 'jogging'"):
        write_report([session_run], metrics, tmp_path, "x",
                     by_mode=[{**by_mode, "jogging": by_mode["walking"]}])
    with pytest.raises(InputError, match="has modes but no per-mode metrics"):
        write_report([session_run], metrics, tmp_path, "x", by_mode=[None])


def test_figures_mark_every_transition(tmp_path, session_run):
    files = analysis.write_figures([session_run], tmp_path / "modes")
    assert {p.name for p in files} == set(analysis.FIGURE_FILES.values())
    for path in files:
        width, height = _png_size(path)
        assert width > 300 and height > 300 and path.stat().st_size > 10_000
    marks = analysis._mode_marks([session_run])
    assert marks.lines == tuple((pytest.approx(s[0] * 1e-9, abs=1e-6), s[4] == WARN)
                                for s in SESSION)
    assert [mode for _, mode in marks.labels] == [s[1] for s in SESSION]
    shaded = sorted((a, b, mode) for mode, ss in SPANS.items()
                    if mode not in ("walking", "unknown") for a, b in ss)
    assert sorted(marks.spans) == [(pytest.approx(a * DT, abs=1e-6),
                                    pytest.approx(b * DT, abs=1e-6), mode)
                                   for a, b, mode in shaded]
    bare = analysis.write_figures([dataclasses.replace(session_run, modes=())], tmp_path / "bare")
    for marked, plain in zip(files, bare):
        assert marked.name == plain.name
        assert marked.read_bytes() != plain.read_bytes()
    assert analysis._mode_marks([dataclasses.replace(session_run, modes=())]) == \
        analysis._ModeMarks()


def test_analyze_prints_rmse_by_mode_and_writes_the_csv(tmp_path, session_bag, capsys):
    out = tmp_path / "out"
    assert analyze.run([str(session_bag), "--output", str(out), "--no-figures"]) == 0
    stdout = capsys.readouterr().out
    line = next(line for line in stdout.splitlines() if "RMSE by mode" in line)
    assert all(mode in line for mode in SPANS)
    assert "metrics_by_mode.csv" in stdout
    assert (out / "metrics_by_mode.csv").is_file() and (out / "metrics.csv").is_file()
    assert not math.isnan(float(next(csv.DictReader(open(out / "metrics_by_mode.csv")))["rmse"]))
