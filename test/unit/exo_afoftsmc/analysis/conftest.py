"""Run bags shared by the analysis tests: a plain run (``scenario``, ``plain_bag``, and
``two_runs`` of two controllers over it) and a therapy session (``sc``, ``session_bag`` with the
mode topic, ``session_run``, and ``modeless_bag``: the same steps without the mode topic)."""
from __future__ import annotations

from pathlib import Path

import pytest

from exo_afoftsmc.analysis.run import Run, load_run
from synthetic_runs import Scenario, write_run_bag
from synthetic_sessions import mode_extra, session_messages, session_scenario


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario()


@pytest.fixture(scope="module")
def plain_bag(tmp_path_factory, scenario) -> Path:
    return write_run_bag(tmp_path_factory.mktemp("bags") / "afo", scenario,
                         custom_data={"case": "nominal"})


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, scenario, plain_bag) -> list[Run]:
    other = write_run_bag(tmp_path_factory.mktemp("bags2") / "csmc", scenario,
                          controller="csmc", custom_data={"case": "nominal"})
    return [load_run(plain_bag), load_run(other)]


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return session_scenario()


@pytest.fixture(scope="module")
def session_bag(tmp_path_factory, sc) -> Path:
    return write_run_bag(tmp_path_factory.mktemp("modes") / "session", sc,
                         custom_data={"case": "nominal"}, extra=mode_extra(session_messages()))


@pytest.fixture(scope="module")
def modeless_bag(tmp_path_factory, sc) -> Path:
    return write_run_bag(tmp_path_factory.mktemp("plain") / "plain", sc,
                         custom_data={"case": "nominal"})


@pytest.fixture(scope="module")
def session_run(session_bag) -> Run:
    return load_run(session_bag)
