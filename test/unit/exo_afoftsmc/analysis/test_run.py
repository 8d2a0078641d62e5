"""analysis.run: synthetic run bags built from known arrays, read back by load_run and checked
against numpy; the metrics against plain-Python ones; every bad bag a clear error."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from exo_afoftsmc.analysis.messages import COMMAND_TOPIC, GROUP_COMMAND_TOPIC, STATE_TOPIC
from exo_afoftsmc.analysis.run import load_run, run_metrics
from exo_afoftsmc.bags.writer import BagWriter
from exo_afoftsmc.base.errors import BagError
from synthetic_runs import (AFOFTSMC_GROUPS, DT, F64, J, JS, T_NS, Scenario, assert_metrics,
                            expected_metrics, float_array, joint_state, run_python, trajectory,
                            write_run_bag)


def test_arrays_come_back_as_written(plain_bag, scenario):
    run = load_run(plain_bag)
    assert run.joints == J
    assert run.controller == "afoftsmc"
    assert run.case == "nominal"
    assert run.steps == scenario.n
    assert run.dt == pytest.approx(DT)
    np.testing.assert_array_equal(run.stamp_ns, np.arange(scenario.n) * T_NS)
    np.testing.assert_allclose(run.t, scenario.t, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(run.q, scenario.q)
    np.testing.assert_array_equal(run.dq, scenario.dq)
    np.testing.assert_array_equal(run.q_d, scenario.q_d)
    np.testing.assert_array_equal(run.dq_d, scenario.dq_d)
    np.testing.assert_array_equal(run.u_cmd, scenario.u)
    np.testing.assert_array_equal(run.u_applied[:-1], scenario.u[:-1])
    assert np.isnan(run.u_applied[-1]).all()
    np.testing.assert_array_equal(run.s, scenario.s)
    np.testing.assert_array_equal(run.P, scenario.P)
    assert set(run.signals) == {"q_d", "dq_d", *AFOFTSMC_GROUPS}
    assert run.reference_source == "internals"
    assert run.counts["state_duplicates"] == 0 and run.counts["gaps"] == 0
    assert run.diagnostics["controller_type"] == "afoftsmc"


def test_metrics_equal_independent_computation(plain_bag, scenario):
    run = load_run(plain_bag)
    got = run_metrics(run, error_band=0.01, sliding_band=0.005)
    want = expected_metrics(scenario.t, scenario.e, scenario.u, scenario.s, DT, 0.01, 0.005)
    assert_metrics(got, want)
    assert 0.0 < got[0].settle_time < 1.0


def test_duplicates_and_gaps_are_counted_and_left_out(tmp_path, scenario):
    duplicates, drop = (10, 11, 500), (100, 700, 701, 702)
    bag = write_run_bag(tmp_path / "gappy", scenario, duplicates=duplicates, drop=drop)
    run = load_run(bag)
    assert run.counts["state_duplicates"] == len(duplicates)
    assert run.counts["command_duplicates"] == len(duplicates)
    assert run.counts["gaps"] == 2
    assert run.counts["missing_steps"] == len(drop)
    keep = np.setdiff1d(np.arange(scenario.n), drop)
    assert run.steps == keep.size
    np.testing.assert_array_equal(run.stamp_ns, keep * T_NS)
    np.testing.assert_array_equal(run.q, scenario.q[keep])
    assert any("duplicate" in w for w in run.warnings)
    assert any("gaps" in w for w in run.warnings)
    want = expected_metrics(scenario.t[keep], scenario.e[keep], scenario.u[keep],
                            scenario.s[keep], DT)
    got = run_metrics(run)
    for key in ("rmse", "mae", "mte", "rms_torque", "peak_torque", "band_fraction"):
        for g, w in zip(got, want):
            assert getattr(g, key) == pytest.approx(w[key], rel=1e-9)
    # Where a step is missing, u_applied has no state k+1 to read from.
    assert np.isnan(run.u_applied[np.flatnonzero(keep == 99)[0]]).all()


def test_joints_matched_by_name_when_bag_order_is_reversed(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "reversed", scenario, state_names=J[::-1],
                        internals_names=J[::-1])
    run = load_run(bag)
    assert run.joints == J
    np.testing.assert_array_equal(run.q, scenario.q)
    np.testing.assert_array_equal(run.q_d, scenario.q_d)
    np.testing.assert_array_equal(run.s, scenario.s)
    np.testing.assert_array_equal(run.u_applied[:-1], scenario.u[:-1])
    swapped = load_run(bag, joints=J[::-1])
    assert swapped.joints == J[::-1]
    np.testing.assert_array_equal(swapped.q, scenario.q[:, ::-1])
    np.testing.assert_array_equal(swapped.u_cmd, scenario.u[:, ::-1])
    assert_metrics(run_metrics(swapped),
                   expected_metrics(scenario.t, scenario.e[:, ::-1], scenario.u[:, ::-1],
                                    scenario.s[:, ::-1], DT))


def test_states_of_other_joints_are_skipped(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "foreign", scenario, extra_state_msgs=5)
    run = load_run(bag)
    assert run.counts["state_foreign"] == 5
    assert run.steps == scenario.n


def test_reference_from_trajectory_when_no_internals(tmp_path):
    sc = Scenario(n=1500)
    coef = np.array([[0.1, -0.2], [0.3, 0.5], [-0.4, 0.2], [0.2, -0.1], [0.0, 0.05],
                     [-0.01, 0.0]])  # a quintic per joint: the sampler reproduces it exactly
    powers = np.arange(6)

    def poly(t, d):
        c = coef.copy()
        for _ in range(d):
            c = (c * powers[:, None])[1:]
            c = np.vstack([c, np.zeros((6 - c.shape[0], 2))])
        return np.vander(np.atleast_1d(t), 6, increasing=True) @ c

    times = np.arange(0.0, 1.75, 0.05)
    sc.q_d = poly(sc.t, 0)
    sc.dq_d = poly(sc.t, 1)
    sc.e = sc.q_d - sc.q
    traj = trajectory(J[::-1], times, poly(times, 0)[:, ::-1], poly(times, 1)[:, ::-1],
                      poly(times, 2)[:, ::-1])
    bag = write_run_bag(tmp_path / "real_exo", sc, internals=False, with_diagnostics=False,
                        trajectory_msg=traj, custom_data={"controller": "CSMC"})
    run = load_run(bag)
    assert run.reference_source == "trajectory"
    assert run.controller == "csmc"
    assert run.s is None and run.P is None
    np.testing.assert_allclose(run.q_d, sc.q_d, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.dq_d, sc.dq_d, rtol=0, atol=1e-8)
    metrics = run_metrics(run)
    assert all(math.isnan(m.band_fraction) for m in metrics)
    want = expected_metrics(sc.t, sc.e, sc.u, None, DT)
    for g, w in zip(metrics, want):
        assert g.rmse == pytest.approx(w["rmse"], rel=1e-8)
        assert g.mte == pytest.approx(w["mte"], rel=1e-8)


def test_trajectory_shorter_than_run_leaves_steps_out(tmp_path):
    sc = Scenario(n=1200)
    times = np.arange(0.0, 1.0001, 0.1)
    zeros = np.zeros((times.size, 2))
    traj = trajectory(J, times, zeros + 0.1, zeros, zeros)
    bag = write_run_bag(tmp_path / "short_ref", sc, internals=False, trajectory_msg=traj)
    run = load_run(bag)
    # The sampler covers [0, 1.0 - dt]: stamps 0 .. 999 ms.
    assert run.steps == 1000
    assert run.counts["no_reference"] == 200
    np.testing.assert_allclose(run.q_d, 0.1, atol=1e-12)


def test_float64_array_commands_are_matched_to_states(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "array_cmd", scenario, command="array")
    run = load_run(bag)
    assert run.command_source == GROUP_COMMAND_TOPIC
    np.testing.assert_array_equal(run.u_cmd, scenario.u)
    assert run.joints == J  # from the internals' u group


def test_run_yaml_sidecar_overrides_custom_data(tmp_path, scenario):
    bag = write_run_bag(tmp_path / "meta", scenario, controller="csmc",
                        custom_data={"case": "nominal", "seed": "3"})
    (bag / "run.yaml").write_text(yaml.safe_dump({"case": {"name": "mismatch"}, "memory": 100}))
    run = load_run(bag)
    assert run.case == "mismatch"
    assert run.metadata["seed"] == "3" and run.metadata["memory"] == 100
    assert run.controller == "csmc"


# --------------------------------------------------------------------------- errors

def test_missing_joint_states_is_an_error(tmp_path):
    with BagWriter(tmp_path / "no_states") as w:
        w.add_topic(COMMAND_TOPIC, JS)
        w.write(COMMAND_TOPIC, 0, joint_state(0, J, effort=[1.0, 2.0]))
    with pytest.raises(BagError, match="/joint_states") as info:
        load_run(tmp_path / "no_states")
    assert "no_states" in str(info.value)


def test_missing_commands_is_an_error(tmp_path):
    with BagWriter(tmp_path / "no_cmd") as w:
        w.add_topic(STATE_TOPIC, JS)
        w.add_topic(COMMAND_TOPIC, JS)
        for k in range(3):
            w.write(STATE_TOPIC, k * T_NS, joint_state(k * T_NS, J, [0, 0], [0, 0]))
    with pytest.raises(BagError, match="no effort commands"):
        load_run(tmp_path / "no_cmd")


def test_no_reference_is_an_error(tmp_path):
    sc = Scenario(n=50)
    bag = write_run_bag(tmp_path / "no_ref", sc, internals=False)
    with pytest.raises(BagError, match="reference"):
        load_run(bag)


def test_not_a_bag_and_missing_path(tmp_path):
    (tmp_path / "plain").mkdir()
    with pytest.raises(BagError, match="not a rosbag2"):
        load_run(tmp_path / "plain")
    with pytest.raises(BagError, match="no such bag"):
        load_run(tmp_path / "absent")


def test_joints_absent_from_states_is_an_error(plain_bag):
    with pytest.raises(BagError, match="ankle"):
        load_run(plain_bag, joints=["ankle", "hip_flexion_r"])


def test_wrong_state_type_is_an_error(tmp_path):
    with BagWriter(tmp_path / "wrong_type") as w:
        w.add_topic(STATE_TOPIC, F64)
        w.write(STATE_TOPIC, 0, float_array([1.0]))
    with pytest.raises(BagError, match="expected sensor_msgs/msg/JointState"):
        load_run(tmp_path / "wrong_type")


def test_analysis_runs_without_rclpy(plain_bag, tmp_path):
    run_python("import sys\n"
               "from exo_afoftsmc.analysis import analyze, messages, modes, report, streams, "
               "transitions\n"
               "from exo_afoftsmc.analysis.figures import write_figures\n"
               "from exo_afoftsmc.analysis.run import load_run, run_metrics\n"
               f"run = load_run({str(plain_bag)!r})\n"
               f"write_figures([run], {str(tmp_path)!r})\n"
               "report.write_report([run], [run_metrics(run)], "
               f"{str(tmp_path)!r}, 'x')\n"
               "assert not [m for m in sys.modules if m.split('.')[0] == 'rclpy'], "
               "'rclpy imported'\n")
