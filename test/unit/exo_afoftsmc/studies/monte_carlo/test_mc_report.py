"""What a Monte-Carlo study writes: the report and CSVs agree with the runs, and a variant
study's glance table and variants.csv."""
import csv

import numpy as np
import pytest

from exo_afoftsmc.studies.monte_carlo.draw_runs import STATUSES
from exo_afoftsmc.studies.monte_carlo.execution import run_study
from exo_afoftsmc.studies.monte_carlo.report import write_outputs
from exo_afoftsmc.studies.monte_carlo.stats import column, glance_rows
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, JOINTS, Study
from mc_helpers import N, SHORT


def test_outputs_are_written_and_agree(serial, tmp_path):
    path = write_outputs(serial, tmp_path, "exo_experiment --monte-carlo 4 --seed 7",
                         figures=False)
    text = path.read_text()
    assert "## Accounting" in text and "## Pairwise win rate" in text
    with open(tmp_path / "runs.csv") as fh:
        runs = list(csv.DictReader(fh))
    assert len(runs) == N * len(CONTROLLERS)
    with open(tmp_path / "summary.csv") as fh:
        summary = list(csv.DictReader(fh))
    hip = next(s for s in summary if s["controller"] == "csmc" and s["joint"] == "hip"
               and s["metric"] == "rmse")
    values = [float(r["rmse_hip"]) for r in runs if r["controller"] == "csmc"]
    assert float(hip["median"]) == pytest.approx(np.median(values), rel=1e-12)
    with open(tmp_path / "draws.csv") as fh:
        assert len(list(csv.DictReader(fh))) == N


def test_glance_table_and_variant_outputs(tmp_path):
    st = Study(seed=3, n=3, duration=SHORT, controllers=("afoftsmc+predict", "csmc"))
    res = run_study(st, workers=1, sweep=False, show_progress=False)
    lines = {g["controller"]: g for g in glance_rows(res.rows, st.controllers)}
    for c in st.controllers:
        assert sum(lines[c][s] for s in STATUSES) == 3
        for joint in JOINTS:
            x = column(res.rows, c, f"rmse_late_{joint}")
            assert lines[c][f"median_rmse_late_{joint}"] == pytest.approx(np.median(x))
            torque = f"median_rms_torque_{joint}"
            assert lines[c][f"rms_torque_{joint}_vs_csmc"] == pytest.approx(
                lines[c][torque] / lines["csmc"][torque])
        assert lines["csmc"][f"rmse_late_{joint}_vs_csmc"] == 1.0
    report = write_outputs(res, tmp_path, "exo_experiment ...", figures=False).read_text()
    assert "## Controllers (--variants)" in report and "`delay_compensation: predict`" in report
    assert "Every draw runs all 2 controllers" in report and "× CSMC hip" in report
    with open(tmp_path / "variants.csv") as fh:
        assert [r["controller"] for r in csv.DictReader(fh)] == list(st.controllers)
