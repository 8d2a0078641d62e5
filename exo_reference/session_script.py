"""The session script: what a therapy session does unattended (pure, no ROS).

A script is a list of items, e.g. ``"stand 1; walk 6 cadence=1.0; walk 4 cadence=0.8; stop"``
(:func:`parse_script`); :class:`exo_reference.session.Session` runs it, keeping its progress in a
:class:`ScriptRun`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from exo_afoftsmc.base.errors import ParameterError

#: The live factors (set by a command or a walk item), by the GaitConfig field that sets their
#: initial value.
FACTORS: dict[str, str] = {"cadence": "cadence_scale", "rom": "rom_scale",
                           "step_height": "step_height_scale"}
SCRIPT_ACTIONS: tuple[str, ...] = ("stand", "walk", "stop")


@dataclass(frozen=True)
class ScriptItem:
    """One line of a session script: ``stand <s>``, ``walk <cycles> [factor=value ...]``, ``stop``."""

    action: str
    amount: float = 0.0
    settings: tuple[tuple[str, float], ...] = ()

    def __str__(self) -> str:
        words = [self.action] + ([f"{self.amount:g}"] if self.action != "stop" else [])
        return " ".join(words + [f"{k}={v:g}" for k, v in self.settings])


def parse_script(text: str) -> tuple[ScriptItem, ...]:
    """Items separated by ``;`` or new lines, e.g. ``"stand 1; walk 6 cadence=1.0; walk 4
    cadence=0.8; stop"``. ``stand S``: stand S seconds (stopping first if walking); ``walk N``:
    walk N gait cycles (starting first if standing; the cycles count from the item's start),
    with optional ``cadence=``, ``rom=``, ``step_height=`` settings; ``stop``: stop, and go on
    once standing. Raises ParameterError naming the item."""
    if not isinstance(text, str):
        raise ParameterError("session.script", "a string of items separated by ';'", text)
    items = []
    for raw in text.replace("\n", ";").split(";"):
        words = raw.split()
        if not words:
            continue
        action, rest = words[0].lower(), words[1:]
        if action not in SCRIPT_ACTIONS:
            raise ParameterError("session.script", "items 'stand <seconds>', 'walk <cycles> "
                                 "[cadence=x] [rom=x] [step_height=x]' or 'stop'", raw.strip())
        amount = 0.0
        if action != "stop":
            if not rest:
                raise ParameterError("session.script", f"'{action}' followed by a number "
                                     f"({'seconds' if action == 'stand' else 'gait cycles'})",
                                     raw.strip())
            amount = _script_number(rest.pop(0), raw)
            if not amount > 0.0:
                raise ParameterError("session.script", f"a {action} amount > 0", raw.strip())
        settings = []
        for word in rest:
            key, sep, value = word.partition("=")
            if action != "walk" or not sep or key not in FACTORS:
                raise ParameterError("session.script", "settings only on 'walk', as "
                                     + ", ".join(f"{k}=<value>" for k in FACTORS), raw.strip())
            number = _script_number(value, raw)
            if not number > 0.0:
                raise ParameterError("session.script", f"{key} > 0", raw.strip())
            settings.append((key, number))
        items.append(ScriptItem(action, amount, tuple(settings)))
    return tuple(items)


def _script_number(word: str, raw: str) -> float:
    try:
        value = float(word)
    except ValueError:
        raise ParameterError("session.script", f"a number where '{word}' is", raw.strip()) from None
    if not math.isfinite(value):
        raise ParameterError("session.script", "finite numbers", raw.strip())
    return value


@dataclass
class ScriptRun:
    """How far a session has run its script: the next item's ``index``, when it is ``due``
    (("time", t), ("standing", after) or ("phase", phase, from_t)), when the ``last`` item ran,
    whether the script is still ``active``, and why it stopped early (``note``)."""

    items: tuple[ScriptItem, ...]
    index: int = 0
    due: tuple = ("time", 0.0)
    last: float = 0.0
    active: bool = True
    note: str = ""
