"""analysis.modes: the mode of every step, the intervals and the per-mode metrics of synthetic
session bags, against intervals worked out by hand and plain-Python metrics; exo_analyze's
per-mode output."""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from exo_afoftsmc.analysis import analyze, figures
from exo_afoftsmc.analysis.modes import mode_intervals, mode_metrics, step_modes
from exo_afoftsmc.analysis.run import load_run, run_metrics
from synthetic_runs import DT, T_NS, Scenario, assert_metrics, expected_metrics, write_run_bag
from synthetic_sessions import SPANS, expected_pooled, mode_extra, mode_message


def test_each_step_gets_the_mode_of_the_last_transition_at_or_before_it(session_run, sc):
    got = step_modes(session_run)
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
    intervals = mode_intervals(session_run)
    spans = sorted((a, b, mode) for mode, ss in SPANS.items() for a, b in ss)
    assert [(i.start, i.stop, i.mode) for i in intervals] == spans
    for i in intervals:
        assert i.steps == i.stop - i.start
        assert i.t_start == pytest.approx(i.start * DT, abs=1e-12)
        assert i.duration == pytest.approx(i.steps * DT, rel=1e-12)


def test_mode_metrics_equal_independent_pooled_computation(session_run, sc):
    got = mode_metrics(session_run, error_band=0.01, sliding_band=0.005)
    assert list(got) == ["unknown", "standing", "starting", "walking", "stopping"]
    for mode, spans in SPANS.items():
        assert_metrics(got[mode], expected_pooled(sc, spans, 0.01, 0.005))
    # The transients make the worst standing interval settle late; no interval is trivial.
    assert all(0.0 < m.settle_time < 0.2 for m in got["standing"])


def test_pooled_chattering_leaves_out_the_jumps_between_intervals(session_run, sc):
    got = mode_metrics(session_run)["standing"]
    rows = [k for a, b in SPANS["standing"] for k in range(a, b)]
    across = expected_metrics(sc.t[rows], sc.e[rows], sc.u[rows], None, DT)
    for g, a in zip(got, across):
        assert g.chattering != pytest.approx(a["chattering"], rel=1e-6)


def test_whole_run_in_one_mode_matches_run_metrics_with_transition_before_first_step(tmp_path):
    sc = Scenario(n=600)
    drop = range(100)
    bag = write_run_bag(tmp_path / "late_recorder", sc, drop=drop, extra=mode_extra(
        [(120 * T_NS, mode_message(50 * T_NS, "walking", "starting", "start ramp done"))]))
    run = load_run(bag)
    (change,) = run.modes
    assert change.t == pytest.approx(-0.05, abs=1e-12)
    assert set(step_modes(run)) == {"walking"}
    by_mode = mode_metrics(run, 0.01, 0.005)
    assert list(by_mode) == ["walking"]
    keep = np.arange(100, 600)
    want = expected_metrics(sc.t[keep] - sc.t[100], sc.e[keep], sc.u[keep], sc.s[keep], DT,
                            0.01, 0.005)
    assert_metrics(by_mode["walking"], want)
    assert_metrics(run_metrics(run, 0.01, 0.005), want)
    marks = figures._mode_marks([run])
    assert marks.lines == () and marks.spans == ()
    assert marks.labels == ((0.0, "walking"),)


def test_analyze_prints_rmse_by_mode_and_writes_the_csv(tmp_path, session_bag, capsys):
    out = tmp_path / "out"
    assert analyze.run([str(session_bag), "--output", str(out), "--no-figures"]) == 0
    stdout = capsys.readouterr().out
    line = next(line for line in stdout.splitlines() if "RMSE by mode" in line)
    assert all(mode in line for mode in SPANS)
    assert "metrics_by_mode.csv" in stdout
    assert (out / "metrics_by_mode.csv").is_file() and (out / "metrics.csv").is_file()
    assert not math.isnan(float(next(csv.DictReader(open(out / "metrics_by_mode.csv")))["rmse"]))
