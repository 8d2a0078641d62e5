"""analysis.report: report.md and the CSV tables of synthetic runs, every number checked against
the plain-Python metrics of the arrays the bags were built from."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

from exo_afoftsmc.analysis.modes import mode_metrics
from exo_afoftsmc.analysis.report import CSV_COLUMNS, MODE_CSV_COLUMNS, write_report
from exo_afoftsmc.analysis.run import load_run, run_metrics
from exo_afoftsmc.base.errors import InputError
from synthetic_runs import DT, J, expected_metrics
from synthetic_sessions import SPANS, expected_pooled


def test_report_files_header_and_rows(tmp_path, two_runs, scenario):
    metrics = [run_metrics(r) for r in two_runs]
    paths = write_report(two_runs, metrics, tmp_path / "rep", "Synthetic")
    assert set(paths) == {"report", "csv"}
    with open(paths["csv"], newline="") as handle:
        rows = list(csv.reader(handle))
    header = ["controller", "case", "joint", "rmse", "mae", "mte", "rms_torque", "peak_torque",
              "chattering", "settle_time", "band_fraction", "steps", "bag"]
    assert rows[0][:len(header)] == header
    assert list(CSV_COLUMNS[:len(header)]) == header
    assert len(rows) == 1 + 2 * len(J)
    want = expected_metrics(scenario.t, scenario.e, scenario.u, scenario.s, DT)
    for row, (controller, j) in zip(rows[1:], [("afoftsmc", 0), ("afoftsmc", 1), ("csmc", 0),
                                               ("csmc", 1)]):
        record = dict(zip(rows[0], row))
        assert record["controller"] == controller and record["case"] == "nominal"
        assert record["joint"] == J[j]
        assert int(record["steps"]) == scenario.n
        for key, value in want[j].items():
            assert float(record[key]) == pytest.approx(value, rel=1e-12), key
    text = paths["report"].read_text()
    assert text.startswith("# Synthetic")
    assert "Table 1" in text
    assert "0.0056" in text and "0.0075" in text  # the paper's AFOFTSMC RMSE beside ours
    assert "0.0370 †" in text and "impossible" in text  # FTSMC hip MAE flagged
    assert "Side by side" in text
    assert "No figures drawn." in text


def test_report_rejects_mismatched_metrics(tmp_path, two_runs):
    from exo_afoftsmc.base.errors import InputError
    with pytest.raises(InputError):
        write_report(two_runs, [run_metrics(two_runs[0])], tmp_path, "x")


def test_report_has_per_mode_section_and_csv(tmp_path, session_run, modeless_bag, sc):
    plain = load_run(modeless_bag)
    runs = [session_run, plain]
    paths = write_report(runs, [run_metrics(r) for r in runs], tmp_path, "Session")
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
    metrics = [run_metrics(session_run)]
    by_mode = mode_metrics(session_run)
    with pytest.raises(InputError, match="per-mode metric sets for 1 runs"):
        write_report([session_run], metrics, tmp_path, "x", by_mode=[by_mode, by_mode])
    with pytest.raises(InputError, match="no step is in mode 'jogging'"):
        write_report([session_run], metrics, tmp_path, "x",
                     by_mode=[{**by_mode, "jogging": by_mode["walking"]}])
    with pytest.raises(InputError, match="has modes but no per-mode metrics"):
        write_report([session_run], metrics, tmp_path, "x", by_mode=[None])
