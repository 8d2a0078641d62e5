"""Typed errors of exo_afoftsmc: each says what went wrong and where."""
from __future__ import annotations


class ExoError(Exception):
    """Base class of every error this project raises on purpose."""


class ParameterError(ExoError, ValueError):
    """A configuration value breaks its rule.

    ``name`` is the parameter (dotted path allowed), ``rule`` the condition it must meet,
    ``value`` what was given.
    """

    def __init__(self, name: str, rule: str, value: object = None) -> None:
        self.name = name
        self.rule = rule
        self.value = value
        super().__init__(f"invalid parameter '{name}': must satisfy {rule} (got {value!r})")


class SimulationError(ExoError):
    """The simulated plant left the floats (a diverging closed loop); says at which step."""


class InputError(ExoError, ValueError):
    """A message or file the user supplied cannot be used (``source`` says which)."""

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


class BagError(ExoError):
    """A bag cannot be written, read or repaired (``where`` is the bag path or topic)."""

    def __init__(self, where: object, problem: str) -> None:
        self.where = str(where)
        self.problem = problem
        super().__init__(f"{self.where}: {problem}")
