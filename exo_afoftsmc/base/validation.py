"""Parameter checks, in one place. Each raises :class:`ParameterError` naming the rule."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from exo_afoftsmc.base.errors import ParameterError

N_JOINTS = 2


def finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, "a real number", value) from None
    if not math.isfinite(v):
        raise ParameterError(name, "a finite number", value)
    return v


def positive(name: str, value: float) -> float:
    v = finite(name, value)
    if v <= 0.0:
        raise ParameterError(name, "> 0", value)
    return v


def non_negative(name: str, value: float) -> float:
    v = finite(name, value)
    if v < 0.0:
        raise ParameterError(name, ">= 0", value)
    return v


def in_open_interval(name: str, value: float, lo: float, hi: float) -> float:
    v = finite(name, value)
    if not lo < v < hi:
        raise ParameterError(name, f"{lo} < {name} < {hi}", value)
    return v


def positive_int(name: str, value: int, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ParameterError(name, f"an integer >= {minimum}", value)
    if value < minimum:
        raise ParameterError(name, f"an integer >= {minimum}", value)
    return int(value)


def per_joint(name: str, value: float | Sequence[float], n: int = N_JOINTS) -> np.ndarray:
    """A per-joint vector: a scalar is broadcast, a sequence must have ``n`` finite entries."""
    arr = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, str) else None
    if arr is None or arr.ndim != 1:
        raise ParameterError(name, f"a number or a list of {n} numbers", value)
    if arr.size == 1:
        arr = np.full(n, arr[0])
    if arr.size != n:
        raise ParameterError(name, f"a list of {n} numbers (one per joint)", value)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, "finite numbers", value)
    arr.setflags(write=False)
    return arr


def per_joint_positive(name: str, value: float | Sequence[float], n: int = N_JOINTS) -> np.ndarray:
    arr = per_joint(name, value, n)
    if np.any(arr <= 0.0):
        raise ParameterError(name, "every entry > 0", value)
    return arr


def odd_ratio(name: str, numerator: int, denominator: int) -> float:
    """beta = q/p with p > q > 0, both odd (section 3.2 under eq 15)."""
    q = positive_int(f"{name}_q", numerator)
    p = positive_int(f"{name}_p", denominator)
    if q % 2 == 0 or p % 2 == 0:
        raise ParameterError(name, "q/p with q and p both odd", f"{q}/{p}")
    if not p > q:
        raise ParameterError(name, "q/p with p > q > 0", f"{q}/{p}")
    return q / p


def one_of(name: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ParameterError(name, "one of " + " | ".join(choices), value)
    return value
