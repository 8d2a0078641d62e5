"""Declarative parameter tables: one list serves the core (building configs), the nodes
(declaring ROS parameters with descriptors and ranges) and the YAML files."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from exo_afoftsmc.base.errors import ParameterError

#: :attr:`ParamSpec.length` of a list as long as its default (the usual case).
DEFAULT_LENGTH = -1


@dataclass(frozen=True)
class ParamSpec:
    """A parameter: its default fixes its type (float, int, bool, str or a list of floats or
    strings); ``low``/``high`` bound numbers (inclusive), ``choices`` strings. ``length`` is a
    list's number of entries: :data:`DEFAULT_LENGTH` (the default's; any if the default is
    empty), a fixed number, or None for any length."""

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = DEFAULT_LENGTH

    @property
    def kind(self) -> type:
        if isinstance(self.default, list):
            return list
        return type(self.default)

    @property
    def list_length(self) -> int | None:
        """The number of entries a list value must have (None = any)."""
        if self.length == DEFAULT_LENGTH:
            return len(self.default) if self.default else None
        return self.length

    def check(self, value: Any) -> Any:
        """Coerce ``value`` to this parameter's type and bounds, or raise ParameterError."""
        kind = self.kind
        if kind is bool:
            if not isinstance(value, bool):
                raise ParameterError(self.name, "true or false", value)
            return value
        if kind is str:
            if not isinstance(value, str):
                raise ParameterError(self.name, "a string", value)
            if self.choices and value not in self.choices:
                raise ParameterError(self.name, "one of " + " | ".join(self.choices), value)
            return value
        if kind is list:
            n = self.list_length
            if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
                raise ParameterError(self.name, "a list" + (f" of {n} values" if n is not None else ""),
                                     value)
            if self.default and isinstance(self.default[0], str):
                if not all(isinstance(x, str) and x for x in value):
                    raise ParameterError(self.name, "a list of non-empty strings", value)
                return list(value)
            return [self._number(x, float) for x in value]
        return self._number(value, kind)

    def _number(self, value: Any, kind: type) -> float | int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(self.name, f"a {'whole ' if kind is int else ''}number", value)
        if kind is int:
            if float(value) != int(value):
                raise ParameterError(self.name, "a whole number", value)
            value = int(value)
        else:
            value = float(value)
            if math.isnan(value):
                raise ParameterError(self.name, "a number (not NaN)", value)
        if self.low is not None and value < self.low:
            raise ParameterError(self.name, f">= {self.low}", value)
        if self.high is not None and value > self.high:
            raise ParameterError(self.name, f"<= {self.high}", value)
        return value


def resolve(specs: Iterable[ParamSpec], overrides: Mapping[str, Any] | None = None,
            strict: bool = True) -> dict[str, Any]:
    """Defaults updated by ``overrides``, each checked; unknown names are refused when strict."""
    table = {s.name: s for s in specs}
    out = {name: spec.check(spec.default) for name, spec in table.items()}
    for name, value in (overrides or {}).items():
        if name not in table:
            if strict:
                raise ParameterError(name, "a known parameter (one of: " + ", ".join(sorted(table)) + ")", value)
            continue
        out[name] = table[name].check(value)
    return out


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}: nested YAML to ROS parameter names."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def split_override(text: str, parts: Iterable[str], label: str = "PART") -> tuple[str, str, str]:
    """A command line's ``-p PART:NAME=VALUE`` (or ROS's ``PART:NAME:=VALUE``) split into
    (part, name, value text); the value may itself hold ``=`` or ``:``. ParameterError, naming
    the item, when it is malformed or PART is not one of ``parts``."""
    parts = list(parts)
    part, sep, rest = text.partition(":")
    name, eq, value = rest.partition("=")
    name = name.removesuffix(":").strip()
    if not sep or not eq or not name:
        raise ParameterError("-p", f"{label}:NAME=VALUE with {label} one of {', '.join(parts)}",
                             text)
    if part not in parts:
        raise ParameterError("-p", f"a known {label} (unknown part {part!r}; one of "
                             f"{', '.join(parts)})", text)
    return part, name, value
