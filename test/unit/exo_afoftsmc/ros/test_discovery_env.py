"""Which ROS discovery settings the tools hand to the nodes they start.

exo_experiment passes the user's settings on (a run may span two hosts) and limits discovery
to this host only with --isolated; exo_replay --check-controller is self-contained and always
stays on this host. No ROS process is started here: the runner and Popen are replaced.
"""
from pathlib import Path

import pytest

from exo_afoftsmc.studies import experiment

RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
PEERS = "ROS_STATIC_PEERS"


@pytest.fixture
def user_env(monkeypatch):
    """A user's shell: no discovery settings, domain 42 (test/conftest.py sets LOCALHOST)."""
    for name in (RANGE, PEERS, "ROS_DISCOVERY_SERVER"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    return monkeypatch


def test_without_isolated_the_users_range_and_peers_are_kept(user_env):
    user_env.setenv(RANGE, "SUBNET")
    user_env.setenv(PEERS, "192.168.10.2;lab-pc.local")
    env = experiment.ros_environment(None, "run")
    assert env[RANGE] == "SUBNET"
    assert env[PEERS] == "192.168.10.2;lab-pc.local"
    assert env["ROS_DOMAIN_ID"] == "42"


def test_without_isolated_an_unset_range_stays_unset(user_env):
    env = experiment.ros_environment(7, "run")
    assert RANGE not in env          # the middleware's default applies (SUBNET in Jazzy)
    assert env["ROS_DOMAIN_ID"] == "7"


@pytest.mark.parametrize("user_range", [None, "SUBNET", "SYSTEM_DEFAULT"])
def test_isolated_limits_discovery_to_this_host(user_env, user_range):
    if user_range is not None:
        user_env.setenv(RANGE, user_range)
    user_env.setenv(PEERS, "192.168.10.2")
    user_env.setenv("ROS_DISCOVERY_SERVER", "192.168.10.2:11811")
    env = experiment.ros_environment(13, "run", isolated=True)
    assert env[RANGE] == "LOCALHOST"
    assert PEERS not in env and "ROS_DISCOVERY_SERVER" not in env
    assert env["ROS_DOMAIN_ID"] == "13"


class FakeRunner:
    """Stands in for experiment.Runner: records the environment the nodes would get."""

    envs: list[dict[str, str]] = []

    def __init__(self, spec, env, show_progress):
        FakeRunner.envs.append(env)

    def run(self):
        pass

    def cleanup(self):
        pass


def _main_env(user_env, tmp_path, *args) -> dict[str, str]:
    FakeRunner.envs = []
    user_env.setattr(experiment, "Runner", FakeRunner)
    experiment.main(["--controller", "csmc", "--no-record", "--output", str(tmp_path / "out"),
                     *args])
    assert len(FakeRunner.envs) == 1
    return FakeRunner.envs[0]


def test_cli_without_isolated_leaves_the_users_discovery_alone(user_env, tmp_path):
    user_env.setenv(RANGE, "SUBNET")
    env = _main_env(user_env, tmp_path)
    assert env[RANGE] == "SUBNET" and env["ROS_DOMAIN_ID"] == "42"
    user_env.delenv(RANGE)
    env = _main_env(user_env, tmp_path, "--domain-id", "9")
    assert RANGE not in env and env["ROS_DOMAIN_ID"] == "9"


def test_cli_isolated_uses_a_private_domain_on_localhost(user_env, tmp_path):
    user_env.setenv(RANGE, "SUBNET")
    env = _main_env(user_env, tmp_path, "--isolated")
    assert env[RANGE] == "LOCALHOST"
    assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 100 and env["ROS_DOMAIN_ID"] != "42"


def test_controller_check_stays_on_this_host_whatever_the_user_set(user_env, tmp_path):
    from exo_afoftsmc.bags import controller_check

    user_env.setenv(RANGE, "SUBNET")
    seen = {}

    class FakePopen:
        returncode = 0

        def __init__(self, cmd, env, **kw):
            seen.update(env)

        def poll(self):
            return 0

    user_env.setattr(controller_check.subprocess, "Popen", FakePopen)
    setup = controller_check.ControllerSetup("csmc", Path("config/csmc.yaml"), [])
    proc = controller_check.ControllerProcess(setup, 17)
    proc.stop()
    assert seen[RANGE] == "LOCALHOST" and seen["ROS_DOMAIN_ID"] == "17"


def test_the_nodes_get_the_shipped_fastdds_profiles_unless_the_user_has_some(user_env):
    import xml.etree.ElementTree as ET

    for name in experiment.PROFILE_VARIABLES:
        user_env.delenv(name, raising=False)
    env = experiment.ros_environment(None, "run")
    path = Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(path) and path.is_file()
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(path).getroot()
    writer = root.find("f:profiles/f:data_writer[@is_default_profile='true']", ns)
    period = writer.find("f:times/f:heartbeatPeriod", ns)
    assert (period.findtext("f:sec", namespaces=ns), period.findtext("f:nanosec", namespaces=ns)) \
        == ("0", "50000000")
    user_env.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/etc/my_profiles.xml")
    env = experiment.ros_environment(None, "run")
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/my_profiles.xml"
    assert "FASTDDS_DEFAULT_PROFILES_FILE" not in env


@pytest.mark.parametrize("pid", [0, 41, 99, 100, 141, 4242])
def test_private_domain_is_in_range_and_never_the_users(pid):
    from exo_afoftsmc.ros.discovery import private_domain_id

    free = private_domain_id(pid, user_domain="")
    other = private_domain_id(pid, user_domain=str(free))
    assert 1 <= free <= 100 and 1 <= other <= 100
    assert other != free


def test_private_domain_spreads_over_process_ids():
    from exo_afoftsmc.ros.discovery import private_domain_id

    assert len({private_domain_id(pid, user_domain="") for pid in range(100)}) == 100
