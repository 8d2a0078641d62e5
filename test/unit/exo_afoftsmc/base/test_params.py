"""Parameter checks (validation), spec tables (param_spec), the core and node tables and the
shipped YAML files, whose values must be the paper's (section 3.4 and the baselines)."""
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.config_files import config_dir, node_parameters
from exo_afoftsmc.control.config import (CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS, build_law,
                                            law_configs)
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.param_spec import ParamSpec, flatten, resolve
from exo_afoftsmc.control.sliding_mode import AfoftsmcConfig, CsmcConfig, FtsmcConfig
from exo_plant_sim.config import PLANT_NODE_PARAMS, PLANT_PARAMS
from exo_reference.config import GAIT_PARAMS, REFERENCE_NODE_PARAMS

ROS_BUILTIN = {"use_sim_time"}
CONFIG = Path(__file__).resolve().parents[4] / "config"

#: every shipped file: (node, full node table)
FILES = {
    "afoftsmc.yaml": ("exo_controller", CONTROLLER_NODE_PARAMS),
    "csmc.yaml": ("exo_controller", CONTROLLER_NODE_PARAMS),
    "ftsmc.yaml": ("exo_controller", CONTROLLER_NODE_PARAMS),
    "afoftsmc_hardware.yaml": ("exo_controller", CONTROLLER_NODE_PARAMS),
    "csmc_hardware.yaml": ("exo_controller", CONTROLLER_NODE_PARAMS),
    "ftsmc_hardware.yaml": ("exo_controller", CONTROLLER_NODE_PARAMS),
    "plant_sim.yaml": ("exo_plant_sim", PLANT_NODE_PARAMS),
    "reference.yaml": ("exo_reference", REFERENCE_NODE_PARAMS),
    "reference_hardware.yaml": ("exo_reference", REFERENCE_NODE_PARAMS),
    "robot_ros2_control.yaml": ("exo_plant_sim", PLANT_NODE_PARAMS),
    "cases/nominal.yaml": ("exo_plant_sim", PLANT_NODE_PARAMS),
    "cases/mismatch.yaml": ("exo_plant_sim", PLANT_NODE_PARAMS),
    "cases/mismatch_offset.yaml": ("exo_plant_sim", PLANT_NODE_PARAMS),
    "cases/opensim.yaml": ("exo_plant_sim", PLANT_NODE_PARAMS),
    "cases/session.yaml": (("exo_plant_sim", PLANT_NODE_PARAMS),
                           ("exo_reference", REFERENCE_NODE_PARAMS)),
}


def _sections(name):
    entry = FILES[name]
    return entry if isinstance(entry[0], tuple) else (entry,)


# ------------------------------------------------------------------ validation

def test_finite_and_positive():
    assert v.finite("x", "2.5") == 2.5
    for bad in (float("nan"), float("inf"), "abc", None):
        with pytest.raises(ParameterError, match="'x'"):
            v.finite("x", bad)
    assert v.positive("x", 1e-9) == 1e-9
    with pytest.raises(ParameterError, match="> 0"):
        v.positive("x", 0.0)
    assert v.non_negative("x", 0.0) == 0.0
    with pytest.raises(ParameterError, match=">= 0"):
        v.non_negative("x", -1e-12)


def test_open_interval_excludes_its_ends():
    assert v.in_open_interval("alpha", 0.5, 0.0, 1.0) == 0.5
    for bad in (0.0, 1.0, -0.1, 1.1):
        with pytest.raises(ParameterError) as info:
            v.in_open_interval("alpha", bad, 0.0, 1.0)
        assert info.value.name == "alpha" and "0.0 < alpha < 1.0" in info.value.rule


def test_positive_int_accepts_whole_numbers_only():
    assert v.positive_int("L", 3) == 3
    assert v.positive_int("L", np.int64(4)) == 4
    assert v.positive_int("L", 5.0) == 5
    for bad in (0, -1, 2.5, True, "3"):
        with pytest.raises(ParameterError, match="'L'"):
            v.positive_int("L", bad)


def test_per_joint_broadcasts_scalars_and_refuses_other_lengths():
    np.testing.assert_array_equal(v.per_joint("c", 2.0), [2.0, 2.0])
    arr = v.per_joint("c", [1.0, 3.0])
    np.testing.assert_array_equal(arr, [1.0, 3.0])
    with pytest.raises(ValueError):
        arr[0] = 5.0
    for bad, rule in (([1.0, 2.0, 3.0], "one per joint"), ([], "one per joint"),
                      ([1.0, float("nan")], "finite"), ("ab", "a number"), ([[1.0, 2.0]], "a number")):
        with pytest.raises(ParameterError, match=rule):
            v.per_joint("c", bad)
    with pytest.raises(ParameterError, match="every entry > 0"):
        v.per_joint_positive("c", [1.0, 0.0])


@pytest.mark.parametrize("q,p,ok", [(3, 5, True), (1, 3, True), (5, 7, True), (2, 5, False),
                                    (3, 4, False), (3, 3, False), (5, 3, False), (0, 5, False)])
def test_odd_ratio(q, p, ok):
    if ok:
        assert v.odd_ratio("beta", q, p) == pytest.approx(q / p)
    else:
        with pytest.raises(ParameterError, match="beta"):
            v.odd_ratio("beta", q, p)


def test_one_of():
    assert v.one_of("kind", "a", ("a", "b")) == "a"
    with pytest.raises(ParameterError, match=r"one of a \| b"):
        v.one_of("kind", "c", ("a", "b"))


# ------------------------------------------------------------------ ParamSpec

def test_spec_kind_follows_default():
    assert ParamSpec("a", 1.0, "").kind is float
    assert ParamSpec("a", 1, "").kind is int
    assert ParamSpec("a", True, "").kind is bool
    assert ParamSpec("a", "x", "").kind is str
    assert ParamSpec("a", [1.0, 2.0], "").kind is list


def test_spec_check_numbers():
    f = ParamSpec("gain", 1.0, "", 0.0, 10.0)
    assert f.check(3) == 3.0 and isinstance(f.check(3), float)
    assert f.check(0.0) == 0.0 and f.check(10.0) == 10.0
    for bad, rule in ((10.5, "<= 10.0"), (-1.0, ">= 0.0"), (float("nan"), "NaN"),
                      (True, "number"), ("3", "number"), (None, "number")):
        with pytest.raises(ParameterError, match=rule) as info:
            f.check(bad)
        assert info.value.name == "gain"
    i = ParamSpec("memory", 100, "", 1, 1000)
    assert i.check(7.0) == 7 and isinstance(i.check(7.0), int)
    for bad in (7.5, 0, 1001, False):
        with pytest.raises(ParameterError, match="memory"):
            i.check(bad)
    assert ParamSpec("lim", [math.inf, math.inf], "").check([math.inf, 5]) == [math.inf, 5.0]


def test_spec_check_bool_str_and_choices():
    b = ParamSpec("flag", False, "")
    assert b.check(True) is True
    for bad in (1, 0, "true"):
        with pytest.raises(ParameterError, match="true or false"):
            b.check(bad)
    s = ParamSpec("mode", "euler", "", choices=("euler", "lagrangian"))
    assert s.check("lagrangian") == "lagrangian"
    with pytest.raises(ParameterError, match="one of euler | lagrangian"):
        s.check("rk4")
    with pytest.raises(ParameterError, match="a string"):
        s.check(3)


def test_spec_check_lists():
    lst = ParamSpec("c1", [15.0, 10.0], "")
    assert lst.check((1, 2)) == [1.0, 2.0]
    for bad in ([1.0], [1.0, 2.0, 3.0], 1.0, "ab"):
        with pytest.raises(ParameterError, match="a list of 2 values"):
            lst.check(bad)
    with pytest.raises(ParameterError, match="number"):
        lst.check([1.0, "x"])
    names = ParamSpec("joint_names", ["a", "b"], "")
    assert names.check(("x", "y")) == ["x", "y"]
    for bad in (["x", ""], ["x", 3]):
        with pytest.raises(ParameterError, match="non-empty strings"):
            names.check(bad)


def test_spec_list_length_fixed_any_or_the_defaults():
    robot = ParamSpec("ros2_control.joints", ["a", "b"], "", length=None)
    assert robot.list_length is None
    assert robot.check(["x", "y", "z", "w"]) == ["x", "y", "z", "w"]
    assert robot.check(["x"]) == ["x"]
    with pytest.raises(ParameterError, match="non-empty strings"):
        robot.check(["x", ""])
    with pytest.raises(ParameterError, match="a list") as info:
        robot.check("x")
    assert info.value.name == "ros2_control.joints" and "values" not in info.value.rule
    three = ParamSpec("gains", [1.0, 2.0], "", length=3)
    assert three.check([1, 2, 3]) == [1.0, 2.0, 3.0]
    with pytest.raises(ParameterError, match="a list of 3 values"):
        three.check([1.0, 2.0])
    assert ParamSpec("c1", [15.0, 10.0], "").list_length == 2
    assert ParamSpec("free", [], "").list_length is None


def test_spec_descriptor_of_a_variable_length_string_list_is_a_string_array():
    from rcl_interfaces.msg import ParameterType
    from exo_afoftsmc.ros.ros_io import _descriptor
    spec = ParamSpec("ros2_control.joints", ["a", "b"], "joints", length=None)
    assert _descriptor(spec, True).type == ParameterType.PARAMETER_STRING_ARRAY


SPECS = [ParamSpec("a", 1.0, "", 0.0, 5.0), ParamSpec("b.c", "x", "", choices=("x", "y")),
         ParamSpec("b.d", [1.0, 2.0], "")]


def test_resolve_defaults_overrides_and_unknown_names():
    assert resolve(SPECS) == {"a": 1.0, "b.c": "x", "b.d": [1.0, 2.0]}
    assert resolve(SPECS, {"a": 2, "b.c": "y"}) == {"a": 2.0, "b.c": "y", "b.d": [1.0, 2.0]}
    with pytest.raises(ParameterError) as info:
        resolve(SPECS, {"zz": 1})
    assert info.value.name == "zz"
    assert all(name in info.value.rule for name in ("a", "b.c", "b.d"))
    assert resolve(SPECS, {"zz": 1}, strict=False) == resolve(SPECS)
    with pytest.raises(ParameterError, match="'a'"):
        resolve(SPECS, {"a": 6.0})


def test_flatten_nested_yaml_to_ros_names():
    tree = {"a": 1, "b": {"c": "x", "d": [1, 2], "e": {"f": True}}}
    assert flatten(tree) == {"a": 1, "b.c": "x", "b.d": [1, 2], "b.e.f": True}
    assert flatten({}) == {}
    assert flatten({"x": {"y": 2}}, "pre.") == {"pre.x.y": 2}


# ------------------------------------------------------------------ tables

@pytest.mark.parametrize("table", [CONTROLLER_NODE_PARAMS, PLANT_NODE_PARAMS, REFERENCE_NODE_PARAMS],
                         ids=["controller", "plant", "reference"])
def test_tables_have_unique_names_and_valid_defaults(table):
    names = [s.name for s in table]
    assert len(names) == len(set(names))
    for spec in table:
        assert spec.check(spec.default) == spec.default or spec.kind is list
        assert spec.description


def test_node_tables_extend_the_core_tables():
    assert CONTROLLER_NODE_PARAMS[:len(CONTROLLER_PARAMS)] == CONTROLLER_PARAMS
    assert PLANT_NODE_PARAMS[:len(PLANT_PARAMS)] == PLANT_PARAMS
    assert REFERENCE_NODE_PARAMS[:len(GAIT_PARAMS)] == GAIT_PARAMS
    assert {"trigger", "publish_internals"} <= \
        {s.name for s in CONTROLLER_NODE_PARAMS} - {s.name for s in CONTROLLER_PARAMS}
    assert {"time_mode", "min_subscribers", "autostart", "resend_period", "lockstep_timeout",
            "command_timeout", "safe_torque", "safe_damping", "ros2_control.joints",
            "ros2_control.command_joints", "ros2_control.command_timeout"} <= \
        {s.name for s in PLANT_NODE_PARAMS} - {s.name for s in PLANT_PARAMS}
    assert {"duration", "window", "point_spacing", "sample_rate"} <= \
        {s.name for s in REFERENCE_NODE_PARAMS} - {s.name for s in GAIT_PARAMS}


def test_node_modules_use_the_moved_tables():
    import exo_afoftsmc.controller.node as controller_node
    import exo_plant_sim.node as plant_node
    assert controller_node.NODE_PARAMS is CONTROLLER_NODE_PARAMS
    assert plant_node.NODE_PARAMS is PLANT_NODE_PARAMS


def test_controller_defaults_are_the_papers():
    p = resolve(CONTROLLER_PARAMS)
    cfg = law_configs(p)
    assert cfg.afoftsmc == AfoftsmcConfig()
    assert cfg.csmc == CsmcConfig()
    assert cfg.ftsmc == FtsmcConfig()
    paper = AfoftsmcConfig()
    assert (paper.c1, paper.c2, paper.lam, paper.beta, paper.epsilon, paper.m, paper.delta,
            paper.sigma, paper.alpha) == ((15.0, 10.0), (100.0, 100.0), -1.7, 3 / 5, 500.0, 2.0,
                                          160.0, (0.6, 0.6), 0.5)
    assert build_law().name == "afoftsmc"
    assert build_law({"controller_type": "csmc"}).name == "csmc"
    with pytest.raises(ParameterError, match="controller_type"):
        build_law({"controller_type": "pid"})


# ------------------------------------------------------------------ shipped YAML files

def test_config_dir_is_the_source_tree():
    assert config_dir().resolve() == CONFIG


def test_every_shipped_yaml_is_listed_here():
    shipped = {str(p.relative_to(CONFIG)) for p in CONFIG.rglob("*.yaml")}
    assert shipped == set(FILES)


@pytest.mark.parametrize("name", sorted(FILES))
def test_shipped_yaml_resolves_against_its_node_table(name):
    path = CONFIG / name
    raw = yaml.safe_load(path.read_text())
    assert list(raw) == [node for node, _ in _sections(name)]
    for node, table in _sections(name):
        values = node_parameters(path, node)
        unknown = set(values) - {s.name for s in table} - ROS_BUILTIN
        assert not unknown, f"{name}: unknown {sorted(unknown)}"
        resolved = resolve(table, {k: x for k, x in values.items() if k not in ROS_BUILTIN})
        for key, value in values.items():
            if key not in ROS_BUILTIN:
                expected = [float(x) for x in value] if isinstance(value, list) and \
                    not isinstance(value[0], str) else value
                assert resolved[key] == expected


def controller_file(name):
    return node_parameters(CONFIG / name, "exo_controller")


def test_afoftsmc_yaml_holds_the_papers_section_3_4_values():
    p = controller_file("afoftsmc.yaml")
    assert p["controller_type"] == "afoftsmc"
    assert p["dt"] == 0.001
    assert p["afoftsmc.c1"] == [15.0, 10.0]
    assert p["afoftsmc.c2"] == [100.0, 100.0]
    assert p["afoftsmc.lambda"] == -1.7
    assert p["afoftsmc.beta_q"] / p["afoftsmc.beta_p"] == 3 / 5
    assert p["afoftsmc.beta_q"] % 2 == 1 and p["afoftsmc.beta_p"] % 2 == 1
    assert p["afoftsmc.epsilon"] == 500.0
    assert p["afoftsmc.m"] == 2.0
    assert p["afoftsmc.delta"] == 160.0
    assert p["afoftsmc.sigma"] == [0.6, 0.6]
    assert p["afoftsmc.alpha"] == 0.5
    assert p["afoftsmc.predict_fractional"] is False


def test_csmc_and_ftsmc_yaml_hold_the_papers_baseline_values():
    c = controller_file("csmc.yaml")
    assert c["controller_type"] == "csmc"
    assert c["csmc.c"] == [15.0, 10.0]
    assert c["csmc.eps_c"] == [0.01, 0.01]
    f = controller_file("ftsmc.yaml")
    assert f["controller_type"] == "ftsmc"
    assert f["ftsmc.c1"] == [15.0, 10.0]
    assert f["ftsmc.c2"] == [0.05, 0.05]
    assert f["ftsmc.alpha"] == 0.5
    assert f["ftsmc.eps_c"] == [0.01, 0.01]
    assert f["ftsmc.literal_eq51"] is False
    assert c["csmc.q_c"] == f["ftsmc.q_c"]


def test_robot_yaml_is_a_ros2_control_robot():
    p = node_parameters(CONFIG / "robot_ros2_control.yaml", "exo_plant_sim")
    assert p["use_sim_time"] is False and p["time_mode"] == "ros2_control"
    assert p["min_subscribers"] == 0 and p["ros2_control.command_timeout"] == 0.0
    robot = p["ros2_control.joints"]
    assert set(p["joint_names"]) < set(robot) and len(robot) == 6
    ours = [robot.index(j) for j in p["joint_names"]]
    assert ours != sorted(ours)            # the URDF order differs from ours
    assert sorted(p["ros2_control.command_joints"]) == sorted(p["joint_names"])


def test_plant_yaml_is_the_papers_scenario():
    p = node_parameters(CONFIG / "plant_sim.yaml", "exo_plant_sim")
    assert p["dt"] == 0.001 and p["duration"] == 3.0
    assert p["disturbance"] == "sin_k" and p["disturbance_amplitude"] == [5.0, -5.0]
    assert p["leg.height"] == 1.814 and p["leg.mass"] == 72.6
    c = controller_file("afoftsmc.yaml")
    assert (c["model.height"], c["model.mass"]) == (p["leg.height"], p["leg.mass"])


def test_one_parser_splits_every_tools_part_overrides():
    from exo_afoftsmc.base.param_spec import split_override
    parts = ("controller", "plant")
    assert split_override("plant:damping=[1.0, 0.5]", parts) == ("plant", "damping", "[1.0, 0.5]")
    assert split_override("plant:torque_limit:=[.inf, 50]", parts) == \
        ("plant", "torque_limit", "[.inf, 50]")
    assert split_override("controller:gait.source=/a:b=c.csv", parts) == \
        ("controller", "gait.source", "/a:b=c.csv")
    for bad in ("plant=damping", "plant:=1", "plant:damping"):
        with pytest.raises(ParameterError, match="PART:NAME=VALUE with PART one of controller, plant"):
            split_override(bad, parts)
    with pytest.raises(ParameterError, match="unknown part 'robot'"):
        split_override("robot:x=1", parts, "NODE")
