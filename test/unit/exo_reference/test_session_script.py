"""Unit tests of exo_reference.session_script: the script's items, and bad items refused naming
the item."""
from __future__ import annotations

import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_reference.session import SessionConfig
from exo_reference.session_script import ScriptItem, parse_script


def test_script_items_are_parsed():
    items = parse_script("stand 1.5;\nwalk 6 cadence=1.2 rom=0.9 ; stop;")
    assert [(i.action, i.amount, i.settings) for i in items] == [
        ("stand", 1.5, ()), ("walk", 6.0, (("cadence", 1.2), ("rom", 0.9))), ("stop", 0.0, ())]
    assert parse_script("") == ()


@pytest.mark.parametrize("bad", ["run 3", "walk", "stand -1", "walk 2 speed=3", "stop cadence=1",
                                 "walk 2 cadence=0", "walk x", "stand nan"])
def test_bad_script_items_are_refused_with_the_item(bad):
    with pytest.raises(ParameterError, match="session.script") as info:
        SessionConfig(script=bad)
    assert bad.split(";")[0].strip() in repr(info.value.value)


def test_an_item_prints_as_the_text_it_is_parsed_from():
    text = "stand 1.5; walk 6 cadence=1.2 rom=0.9 step_height=1.1; stop"
    items = parse_script(text)
    assert "; ".join(map(str, items)) == text
    assert parse_script("; ".join(map(str, items))) == items


def test_a_session_config_parses_a_script_string():
    assert SessionConfig(script="stand 2\nwalk 3").script == (ScriptItem("stand", 2.0),
                                                               ScriptItem("walk", 3.0))
