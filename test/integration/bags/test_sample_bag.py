"""The committed sample bags (bags/sample/): readable by both readers, and analysed to the
offline loop's numbers for the same configuration."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from exo_afoftsmc.analysis.run import load_run, run_metrics
from exo_afoftsmc.studies.scenario import load_scenario

SAMPLE = Path(__file__).resolve().parents[3] / "bags" / "sample"
CONTROLLERS = ("afoftsmc", "csmc", "ftsmc")


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_sample_bag_opens_with_rosbags_and_mcap(controller):
    bag = SAMPLE / f"{controller}_mismatch_offset"
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/joint_states"] == 3000 and counts["/exo_controller/effort_command"] == 3000
    with open(next(bag.glob("*.mcap")), "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_sample_bag_metrics_equal_the_offline_loop(controller):
    run = load_run(SAMPLE / f"{controller}_mismatch_offset")
    ours = run_metrics(run)
    offline = load_scenario(controller, "mismatch_offset").run().metrics()
    for got, want in zip(ours, offline):
        for field in ("rmse", "mae", "mte", "rms_torque", "chattering"):
            assert getattr(got, field) == pytest.approx(getattr(want, field), rel=1e-6, abs=1e-9), field


def test_exo_analyze_on_the_sample_bags(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "exo_afoftsmc.analysis.analyze",
                           *[str(SAMPLE / f"{c}_mismatch_offset") for c in CONTROLLERS],
                           "--output", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("controller,case,joint,rmse,mae,mte")
    assert len(rows) == 1 + 2 * len(CONTROLLERS)
    assert (tmp_path / "fig3_tracking.png").stat().st_size > 10_000
