"""The exo_reference node on a user's gait file: the knee sign from the data or from the
gait.knee_sign parameter, the side from joint_names, each choice logged, and an impossible
reference refused at start (exit 1) with the cause."""
from __future__ import annotations

import math
import sys

import numpy as np

from helpers import read_log, ros_env, running, stop, wait_for_line

PERIOD = 1.1


def _rajagopal_mot(path):
    """A two-legged Rajagopal-2016-style .mot (degrees, knee flexion positive, with the
    knee_angle_*_beta couplers); the left leg half a cycle behind."""
    t = np.arange(0.0, 3.6, 0.01)
    labels, columns = ["time"], [t]
    for suffix, shift in (("_r", 0.0), ("_l", 0.5)):
        w = 2.0 * math.pi * (t / PERIOD + shift)
        hip = 2.0 + 20.0 * np.cos(w)
        knee = 33.0 + 28.0 * np.cos(w - 4.5) + 8.0 * np.cos(2.0 * w - 9.0)
        labels += [f"hip_flexion{suffix}", f"knee_angle{suffix}", f"knee_angle{suffix}_beta"]
        columns += [hip, knee, knee]
    rows = "\n".join("\t".join(f"{v:.8f}" for v in row) for row in np.column_stack(columns))
    path.write_text("Coordinates\nversion=1\ninDegrees=yes\nendheader\n" + "\t".join(labels)
                    + "\n" + rows + "\n")
    return path


def _reference(path, *params):
    args = [f"gait.source:={path}", "duration:=0.2", *params]
    return [sys.executable, "-m", "exo_reference.node", "--ros-args",
            *(x for p in args for x in ("-p", p))]


def test_the_knee_sign_comes_from_the_data_and_the_side_from_joint_names(tmp_path, ros_domain):
    mot = _rajagopal_mot(tmp_path / "rajagopal.mot")
    with running(_reference(mot, "joint_names:=[hip_flexion_l, knee_flexion_l]"),
                 ros_env(ros_domain), tmp_path / "ref.log") as ref:
        wait_for_line(ref, r"knee 'knee_angle_l': deg .*kept, flexion positive in the file")
        assert stop(ref) == 0
    log = read_log(tmp_path / "ref.log")
    assert "hip 'hip_flexion_l'" in log and "knee_sign auto" in log


def test_an_impossible_reference_stops_the_node_naming_the_cause(tmp_path, ros_domain):
    mot = _rajagopal_mot(tmp_path / "rajagopal.mot")
    with running(_reference(mot, "gait.knee_sign:=-1"), ros_env(ros_domain),
                 tmp_path / "ref.log") as ref:
        assert ref.wait(timeout=120) == 1
    log = read_log(tmp_path / "ref.log")
    assert str(mot) in log and "'knee_angle_r' (knee)" in log and "range of motion" in log
    assert "likely cause: the knee sign" in log and "set knee_sign: 1" in log
