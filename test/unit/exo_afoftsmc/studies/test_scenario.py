"""Scenarios from the nodes' YAML files (standard cases of math.md §6) and ``exo_offline``."""
import io
import pickle
import subprocess
import sys
import textwrap
from contextlib import redirect_stderr

import numpy as np
import pytest

from exo_afoftsmc.studies import offline
from exo_afoftsmc.studies.closed_loop import run
from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.studies.scenario import load_scenario

#: Winter's tables for 1.814 m, 72.6 kg (math.md §1)
H, MASS = 1.814, 72.6
M1, M2 = 0.100 * MASS, 0.061 * MASS
L1, L2 = 0.245 * H, 0.246 * H
I1, I2 = M1 * (0.323 * L1) ** 2, M2 * (0.416 * L2) ** 2
LC1, LC2 = 0.433 * L1, 0.606 * L2


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# ------------------------------------------------------------------ standard cases

@pytest.mark.parametrize("case,scale,damping,offset", [
    ("nominal", 1.0, (0.0, 0.0), (0.0, 0.0)),
    ("mismatch", 1.2, (1.0, 0.5), (0.0, 0.0)),
    ("mismatch_offset", 1.2, (1.0, 0.5), (0.05, 0.05)),
])
def test_standard_cases_are_math_md_section_6(case, scale, damping, offset):
    scenario = load_scenario("afoftsmc", case)
    assert scenario.case == case and scenario.duration == 3.0 and scenario.steps == 3000
    gait, law, plant, steps = scenario.build()
    assert steps == 3000
    nominal = law.model.dyn.params
    truth = plant.config.params
    for name, value in (("m1", M1), ("m2", M2), ("l1", L1), ("l2", L2), ("I1", I1), ("I2", I2),
                        ("lc1", LC1), ("lc2", LC2)):
        assert getattr(nominal, name) == pytest.approx(value, rel=1e-12)
    for name, value in (("m1", M1), ("m2", M2), ("I1", I1), ("I2", I2)):
        assert getattr(truth, name) == pytest.approx(scale * value, rel=1e-12)
    for name, value in (("l1", L1), ("l2", L2), ("lc1", LC1), ("lc2", LC2)):
        assert getattr(truth, name) == pytest.approx(value, rel=1e-12)
    assert truth.damping == damping and nominal.damping == (0.0, 0.0)
    x_d0 = gait.sample(0.0).x_d
    np.testing.assert_allclose(plant.x, x_d0 + np.array([*offset, 0.0, 0.0]), rtol=0, atol=1e-15)
    assert plant.config.disturbance.kind == "sin_k"
    assert plant.config.disturbance.amplitude == (5.0, -5.0)


def test_controller_names_select_their_files():
    for name in ("afoftsmc", "csmc", "ftsmc"):
        scenario = load_scenario(name)
        assert scenario.law_name == name
        assert scenario.build()[1].name == name
    s = load_scenario("afoftsmc")
    assert s.controller["afoftsmc.c1"] == (15.0, 10.0)
    assert s.controller["trigger"] == "state"
    assert "trigger" not in s.core("controller") and "afoftsmc.c1" in s.core("controller")
    assert "time_mode" in s.plant and "time_mode" not in s.core("plant")
    assert "window" in s.reference and "window" not in s.core("reference")
    assert "use_sim_time" not in s.controller


def test_scenario_is_immutable_and_picklable():
    s = load_scenario("csmc", "mismatch", duration=0.1)
    with pytest.raises(TypeError):
        s.plant["mass_scale"] = 2.0
    with pytest.raises(AttributeError):
        s.case = "x"
    copy = pickle.loads(pickle.dumps(s))
    assert copy == s
    np.testing.assert_array_equal(copy.run().x, s.run().x)


def test_overrides_and_duration_apply_last():
    s = load_scenario("afoftsmc", "mismatch", duration=0.5,
                      overrides={"controller": {"afoftsmc.memory": 200},
                                 "plant": {"disturbance": "none", "mass_scale": 1.1, "duration": 9.0},
                                 "reference": {"gait.cadence_scale": 1.1}})
    assert s.duration == 0.5 and s.plant["duration"] == 0.5
    assert s.controller["afoftsmc.memory"] == 200
    assert s.plant["mass_scale"] == 1.1 and s.plant["inertia_scale"] == 1.2
    gait, law, plant, steps = s.build()
    assert law.gl.memory == 200 and plant.config.disturbance.kind == "none" and steps == 500
    assert gait.config.cadence_scale == 1.1


def test_case_and_files_may_be_paths(tmp_path):
    case = write(tmp_path, "heavy.yaml", """
        exo_plant_sim:
          ros__parameters:
            mass_scale: 1.5
        """)
    ctrl = write(tmp_path, "mine.yaml", """
        /**:
          ros__parameters:
            use_sim_time: true
        exo_controller:
          ros__parameters:
            controller_type: ftsmc
            ftsmc:
              q_c: 80.0
        """)
    s = load_scenario(case=str(case), controller_file=ctrl)
    assert s.case == "heavy" and s.plant["mass_scale"] == 1.5
    assert s.law_name == "ftsmc" and s.controller["ftsmc.q_c"] == 80.0
    assert s.controller["ftsmc.c1"] == (15.0, 10.0)


# ------------------------------------------------------------------ refusals

def test_unknown_parameters_in_a_file_are_named(tmp_path):
    bad = write(tmp_path, "bad.yaml", """
        exo_controller:
          ros__parameters:
            controller_type: csmc
            csmc:
              qc: 50.0
            trigr: state
        """)
    with pytest.raises(ParameterError) as info:
        load_scenario(controller_file=bad)
    message = str(info.value)
    assert "csmc.qc" in message and "trigr" in message and str(bad) in message
    assert "exo_controller" in message


def test_unknown_overrides_are_named():
    with pytest.raises(ParameterError, match="gait.sauce"):
        load_scenario(overrides={"reference": {"gait.sauce": "builtin"}})
    with pytest.raises(ParameterError, match="planet"):
        load_scenario(overrides={"planet": {"dt": 0.001}})
    with pytest.raises(ParameterError, match="mass_scale"):
        load_scenario(overrides={"plant": {"mass_scale": 0.0}})


def test_rules_across_parameters_fail_at_load():
    with pytest.raises(ParameterError, match="beta"):
        load_scenario(overrides={"controller": {"afoftsmc.beta_q": 4}})
    with pytest.raises(ParameterError, match="dt"):
        load_scenario(overrides={"plant": {"dt": 0.002}})
    with pytest.raises(ParameterError, match="joint_names"):
        load_scenario(overrides={"reference": {"joint_names": ["a", "b"]}})
    with pytest.raises(ParameterError, match="duration"):
        load_scenario(duration=-1.0)


def test_missing_and_misdirected_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="pid"):
        load_scenario("pid")
    with pytest.raises(InputError, match="unknown case"):
        load_scenario(case="heavy_rain")
    wrong = write(tmp_path, "wrong.yaml", """
        exo_controller:
          ros__parameters:
            dt: 0.001
        """)
    with pytest.raises(InputError, match="no section for node exo_plant_sim"):
        load_scenario(plant_file=wrong)
    mixed = write(tmp_path, "mixed.yaml", """
        exo_plant_sim:
          ros__parameters:
            mass_scale: 1.2
        exo_controller:
          ros__parameters:
            csmc:
              q_c: 10.0
        """)
    with pytest.raises(InputError, match="exo_controller"):
        load_scenario(case=str(mixed))


def test_scenario_does_not_import_rclpy():
    code = ("import sys, exo_afoftsmc.studies.scenario, exo_afoftsmc.studies.offline; "
            "sys.exit(1 if any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules) else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# ------------------------------------------------------------------ exo_offline

def run_main(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stderr(err):
        code = offline.main(argv, out=out)
    return code, out.getvalue(), err.getvalue()


def test_offline_prints_all_controllers_beside_the_papers_values():
    code, out, err = run_main(["--duration", "0.05"])
    print(out)
    assert code == 0 and err == ""
    for case in ("nominal", "mismatch", "mismatch_offset"):
        assert f"Case {case}" in out
    rows = [line for line in out.splitlines() if line.startswith("| ")]
    assert len(rows) == 3 * (1 + 6)
    for law in ("afoftsmc", "csmc", "ftsmc"):
        assert sum(line.startswith(f"| {law} ") for line in rows) == 3
    for printed in ("0.0056", "0.0075", "0.0189", "0.0529", "0.0370 (!)", "0.0253"):
        assert printed in out
    assert "likely 0.0037" in out and "wall time per run" in out
    for table in out.split("## ")[1:]:
        widths = {len(line) for line in table.splitlines() if line.startswith("|")}
        assert len(widths) == 1


def test_offline_numbers_are_the_scenarios_metrics():
    code, out, _ = run_main(["--compare", "csmc", "--case", "mismatch", "--duration", "0.2"])
    assert code == 0
    result = load_scenario("csmc", "mismatch", duration=0.2).run()
    e = result.e
    hip = next(line for line in out.splitlines() if line.startswith("| csmc"))
    cells = [c.strip() for c in hip.strip("|").split("|")]
    assert float(cells[2]) == pytest.approx(np.sqrt(np.mean(e[:, 0] ** 2)), abs=1e-5)
    assert float(cells[4]) == pytest.approx(np.mean(np.abs(e[:, 0])), abs=1e-5)
    assert float(cells[6]) == pytest.approx(np.max(np.abs(e[:, 0])), abs=1e-5)
    assert float(cells[8]) == pytest.approx(np.sqrt(np.mean(result.u_applied[:, 0] ** 2)), abs=0.01)
    chat = np.sum(np.abs(np.diff(result.u_applied[:, 0]))) / 0.2
    assert float(cells[9]) == pytest.approx(chat, abs=0.1)
    labels = {line.split("|")[1].strip() for line in out.splitlines() if line.startswith("| ")}
    assert labels == {"controller", "csmc", ""}
    assert "(!)" not in out


def test_offline_overrides_reach_the_runs():
    code, out, _ = run_main(["--compare", "ftsmc", "--case", "nominal", "--duration", "0.3",
                             "-p", "controller:ftsmc.literal_eq51=true", "-p", "plant:disturbance=none"])
    assert code == 0 and "disturbance none" in out
    row = next(line for line in out.splitlines() if line.startswith("| ftsmc"))
    assert float(row.split("|")[3]) > 0.01


@pytest.mark.parametrize("argv,fragment", [
    (["--case", "heavy_rain"], "unknown case"),
    (["--compare", "pid"], "pid"),
    (["--duration", "abc"], "--duration"),
    (["--duration", "0"], "--duration"),
    (["--frobnicate"], "unrecognized"),
    (["-p", "plant:mass_scale"], "PART:NAME=VALUE with PART one of"),
    (["-p", "robot:mass_scale=1"], "robot"),
    (["-p", "plant:nope=1"], "nope"),
    (["-p", "plant:mass_scale=abc"], "mass_scale"),
    (["-p", "controller:afoftsmc.beta_q=2"], "beta"),
    (["-p", "controller:controller_type=csmc"], "--compare"),
    (["--case", "all", "nominal"], "all"),
])
def test_offline_bad_arguments_exit_2_with_one_line(argv, fragment):
    code, out, err = run_main(argv + ["--duration", "0.01"] if "--duration" not in argv else argv)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("exo_offline: error:") and fragment in lines[0]
    assert "Traceback" not in err


def test_offline_console_script_exits_2_on_bad_arguments():
    proc = subprocess.run([sys.executable, "-m", "exo_afoftsmc.studies.offline", "--case", "nope"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("exo_offline: error:")


def test_a_diverging_law_never_reaches_the_plant_with_a_non_finite_torque():
    """δ = 1e9 with ε = 1e-6 makes P ≈ 1 and T P δ|s|^(1+α) ≫ |s|: the reaching law overshoots
    more every step until its torque leaves the floats; the safety filter (with torque limits
    set) must keep every torque the plant sees finite and within the limits."""
    scenario = load_scenario("afoftsmc", "nominal", duration=0.3, overrides={
        "controller": {"afoftsmc.delta": 1e9, "afoftsmc.epsilon": 1.0e-6,
                       "torque_limit": [120.0, 80.0]}})
    gait, law, plant, steps = scenario.build()
    with np.errstate(all="ignore"):
        result = run(gait, law, plant, steps)
    assert np.all(np.isfinite(result.u_applied))
    assert np.all(np.abs(result.u_applied) <= np.array([120.0, 80.0]))
    assert law.safety.counts["saturation"].sum() > 0
    raw = result.signal("u")
    assert np.any(~np.isfinite(raw) | (np.abs(raw) > 1e3)), "the law itself should run away here"


def test_parse_override_reads_values_as_yaml_and_numbers_in_e_notation():
    assert offline.parse_override("plant:damping=[1.0, 0.5]") == ("plant", "damping", [1.0, 0.5])
    assert offline.parse_override("plant:torque_limit:=[.inf, 50]") == \
        ("plant", "torque_limit", [float("inf"), 50])
    assert offline.parse_override("controller:afoftsmc.delta=1e9") == \
        ("controller", "afoftsmc.delta", 1e9)
    assert offline.parse_override("controller:afoftsmc.memory=2e2") == \
        ("controller", "afoftsmc.memory", 200)
    assert offline.parse_override("reference:gait.source=/tmp/a=b.csv") == \
        ("reference", "gait.source", "/tmp/a=b.csv")
    assert offline.parse_override("controller:afoftsmc.predict_fractional=true")[2] is True
