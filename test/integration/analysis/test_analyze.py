"""``exo_analyze`` as a subprocess: a synthetic run bag gives exit 0 and the report files;
bad input gives exit 2 and one error line naming the bag, never a traceback."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exo_afoftsmc.bags.message_types import serialize, typestore
from exo_afoftsmc.bags.writer import BagWriter

JOINTS = ("hip_flexion_r", "knee_flexion_r")
JS = "sensor_msgs/msg/JointState"
STEP_NS = 1_000_000
CSV_HEAD = ["controller", "case", "joint", "rmse", "mae", "mte", "rms_torque", "peak_torque",
            "chattering", "settle_time", "band_fraction", "steps", "bag"]
FIGURES = ("fig3_tracking.png", "fig4_control_inputs.png", "fig5_tracking_errors.png",
           "fig6_sliding_variables.png", "fig_adaptive_gain.png")


def analyze(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", "from exo_afoftsmc.analysis.analyze import main; main()",
           *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)


def _state(stamp_ns: int, names, position=(), velocity=(), effort=()) -> bytes:
    t = typestore().types
    msg = t[JS](header=t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=""), name=list(names), position=np.array(position, float),
        velocity=np.array(velocity, float), effort=np.array(effort, float))
    return serialize(msg, JS)


def make_bag(path: Path, steps: int, error: float, with_commands: bool = True) -> Path:
    """States on a sine, internals with q_d = q + error and P, commands u = 2 sin."""
    labels = [f"{g}/{j}" for g in ("q_d", "dq_d", "s", "P") for j in JOINTS]
    with BagWriter(path, custom_data={"case": "nominal", "controller": "afoftsmc"}) as w:
        w.add_topic("/joint_states", JS)
        w.add_topic("/exo_controller/internals", JS)
        if with_commands:
            w.add_topic("/exo_controller/effort_command", JS)
        for k in range(steps):
            ns = k * STEP_NS
            q = np.array([0.4, 0.8]) * np.sin(k * 1e-3 * 5.0)
            u = 2.0 * np.sin(k * 1e-3 * np.array([3.0, 4.0]))
            w.write("/joint_states", ns, _state(ns, JOINTS[::-1], q[::-1], q[::-1], u[::-1]))
            signals = np.concatenate([q + error, q, [1e-3, -1e-3], [1e-12, 2e-12]])
            w.write("/exo_controller/internals", ns, _state(ns, labels, signals))
            if with_commands:
                w.write("/exo_controller/effort_command", ns, _state(ns, JOINTS, effort=u))
    return path


def test_analyze_writes_report_csv_and_figures(tmp_path):
    bags = tmp_path / "bags"
    first = make_bag(bags / "run_a", 1500, 0.01)
    second = make_bag(bags / "run_b", 1500, 0.02)
    result = analyze(first, second, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    out = bags / "report"
    assert str(out) in result.stdout
    assert (out / "report.md").read_text().startswith("# ")
    with open(out / "metrics.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0])[:len(CSV_HEAD)] == CSV_HEAD
    assert len(rows) == 4
    by_bag = {(Path(r["bag"]).name, r["joint"]): r for r in rows}
    for name, error in (("run_a", 0.01), ("run_b", 0.02)):
        for joint in JOINTS:
            row = by_bag[(name, joint)]
            assert row["controller"] == "afoftsmc" and row["case"] == "nominal"
            assert int(row["steps"]) == 1500
            for key in ("rmse", "mae", "mte"):
                assert float(row[key]) == pytest.approx(error, rel=1e-9)
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_analyze_no_figures_and_output_option(tmp_path):
    bag = make_bag(tmp_path / "run", 300, 0.005)
    out = tmp_path / "elsewhere"
    result = analyze(bag, "--output", out, "--no-figures", "--joints", *JOINTS[::-1],
                     cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (out / "report.md").is_file() and (out / "metrics.csv").is_file()
    assert not list(out.glob("*.png"))
    with open(out / "metrics.csv", newline="") as handle:
        assert [r["joint"] for r in csv.DictReader(handle)] == list(JOINTS[::-1])


@pytest.mark.parametrize("kind, message", [
    ("not_a_bag", "not a rosbag2"),
    ("missing", "no such bag"),
    ("no_commands", "no effort commands"),
])
def test_analyze_bad_input_exits_2_with_one_line(tmp_path, kind, message):
    target = tmp_path / kind
    if kind == "not_a_bag":
        target.mkdir()
        (target / "notes.txt").write_text("hello")
    elif kind == "no_commands":
        make_bag(target, 20, 0.0, with_commands=False)
    result = analyze(target, "--output", tmp_path / "out", cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(target) in lines[0] and message in lines[0]
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "out" / "report.md").exists()
