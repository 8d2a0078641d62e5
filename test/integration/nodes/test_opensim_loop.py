"""The closed loop over topics with the OpenSim plant (case ``opensim``, issue 8).

For each controller, ``exo_experiment --case opensim`` runs the four real nodes as separate
processes in lockstep: exactly one state and one command per step with consecutive stamps,
the same trajectory as the offline loop with the same files (so the plant node really drives
the OpenSim leg, not the two-link model), and two runs give identical bags. Needs the opensim
extra (`make test` installs it): never skipped.
"""
from __future__ import annotations


import numpy as np
import pytest

from exo_afoftsmc.studies.scenario import load_scenario
from exo_plant_sim.opensim_plant import import_opensim
from helpers import assert_matches_offline, by_name, domain_id_for, read_bag, run_experiment, stamps, step_commands

import_opensim()   # a missing extra must fail here, not skip

CASE = "opensim"
DURATION = 0.5
STEPS = 500
T_NS = 1_000_000
JOINTS = ["hip_flexion_r", "knee_flexion_r"]


CONTROLLERS = ["afoftsmc", "csmc", "ftsmc"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``runs(controller)``: that controller's bag (messages per topic), run once per module."""
    done: dict[str, dict] = {}

    def get(controller: str) -> dict:
        if controller not in done:
            out = tmp_path_factory.mktemp(f"opensim_{controller}")
            proc = run_experiment(out, controller, CASE, domain_id_for(f"opensim-loop-{controller}"),
                                  "--duration", str(DURATION))
            assert proc.returncode == 0, proc.stdout + proc.stderr
            done[controller] = read_bag(out / f"{controller}_{CASE}")
        return done[controller]

    return get


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_lockstep_one_state_and_one_command_per_step(runs, controller):
    bag = runs(controller)
    for topic, msgs in (("/joint_states", bag["/joint_states"]),
                        ("/exo_controller/effort_command", step_commands(bag, STEPS))):
        st = stamps(msgs)
        assert len(st) == STEPS, topic
        np.testing.assert_array_equal(st, np.arange(STEPS) * T_NS, err_msg=topic)
    assert len(bag["/clock"]) == len(range(0, STEPS, 10))          # clock_period 10 ms
    assert list(bag["/joint_states"][0][1].name) == JOINTS


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_ros_loop_with_opensim_plant_reproduces_offline_loop(runs, controller):
    bag = runs(controller)
    offline = load_scenario(controller, CASE, duration=DURATION).run()
    q = assert_matches_offline(bag, offline, JOINTS)
    # and it is not the two-link plant: that one, from the same start, needs other torques
    two_link = load_scenario(controller, CASE, duration=DURATION,
                             overrides={"plant": {"model": "two_link"}}).run()
    assert np.abs(two_link.u - offline.u).max() > 1e-3


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_applied_effort_in_next_state_equals_command(runs, controller):
    bag = runs(controller)
    applied = by_name(bag["/joint_states"], "effort", JOINTS)
    u = by_name(step_commands(bag, len(applied)), "effort", JOINTS)
    np.testing.assert_allclose(applied[1:], u[:-1], rtol=0, atol=0)


def test_two_runs_are_identical(runs, tmp_path):
    first = runs("afoftsmc")
    proc = run_experiment(tmp_path, "afoftsmc", CASE, domain_id_for("opensim-loop-repeat"),
                          "--duration", str(DURATION))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    second = read_bag(tmp_path / f"afoftsmc_{CASE}")
    for topic, field in (("/joint_states", "position"), ("/joint_states", "velocity"),
                         ("/exo_controller/effort_command", "effort")):
        np.testing.assert_array_equal(by_name(first[topic], field, JOINTS),
                                      by_name(second[topic], field, JOINTS))
