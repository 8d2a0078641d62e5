"""Hip and knee angles from a gait file: OpenSim .mot/.sto or .csv (pure numpy).

Angles come out in the reference's convention (:mod:`exo_reference.gait`): joint order (hip,
knee), radians, hip flexion positive with the thigh forward, knee flexion positive, 0 = straight
knee. :func:`load_joint_angles` reads a file, :func:`read_joint_angles` also says which columns,
units and knee sign it took and why.

Rules
    * OpenSim ``.mot`` / ``.sto`` of any model (Gait2392, Rajagopal 2016, ...): header lines up
      to ``endheader``; ``inDegrees=yes|no`` is honoured; then a tab-separated row of column
      labels and whitespace-separated numbers (extra blanks and tabs are fine). The time column
      is ``time``.
    * ``.csv``: one header row, read with the :mod:`csv` module (a quoted field may hold the
      delimiter); comma, tab or semicolon separated (the one that splits the header into the
      most fields), else whitespace; the time column is one of ``time``, ``time_s``, ``t`` (any
      case), in seconds.
    * Angle columns, when not given: the hip is a column whose name starts with
      ``hip_flexion``, the knee one starting with ``knee_flexion`` or ``knee_angle`` (any case).
      With columns of both legs, the ``side`` (from the nodes' ``joint_names``: ``..._r`` right,
      ``..._l`` left; :func:`side_of`) picks those with an ``r``/``right`` or ``l``/``left``
      token. The coordinate itself (``knee_angle_r``) wins over auxiliary ones that extend its
      name (``knee_angle_r_beta``, Rajagopal's patella coupler); anything else left over is
      reported as ambiguous.
    * Sign: the hip is taken as flexion positive (every OpenSim model's convention). The knee's
      sign is decided from the data (:func:`knee_flexion_sign`): in walking the knee is flexed
      for most of the cycle with a swing peak of 50-75 deg, so the side on which most samples
      lie is flexion (Gait2392's ``knee_angle`` is negative in flexion, Rajagopal's positive,
      under the same name). ``knee_sign`` 1 or -1 overrides it. Every choice and its reason
      is kept in ``conventions`` and logged.
    * Units, per column: a name ending in ``_rad`` / ``_deg`` declares its unit, else the OpenSim
      header's ``inDegrees`` does. ``angle_unit="rad"|"deg"`` sets the unit of undeclared columns
      and must agree with a declared one (a conflict is an :class:`InputError`). With
      ``angle_unit="auto"`` and no declaration, the values are degrees if the largest magnitude
      of the undeclared angle columns exceeds pi (no hip or knee angle in gait exceeds pi rad,
      and a walking trajectory in degrees always has some value above 3.14 deg), else radians.
    * At least :data:`MIN_SAMPLES` rows; NaN values and a time that does not strictly increase
      are refused, naming the column and the row.
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from exo_afoftsmc.base import validation
from exo_afoftsmc.base.errors import InputError, ParameterError

ANGLE_UNITS: tuple[str, ...] = ("auto", "rad", "deg")
TIME_COLUMNS: tuple[str, ...] = ("time", "time_s", "t")
HIP_PREFIXES: tuple[str, ...] = ("hip_flexion",)
KNEE_PREFIXES: tuple[str, ...] = ("knee_flexion", "knee_angle")
SIDES: tuple[str, ...] = ("right", "left")
#: Name tokens that say a side (``hip_flexion_r``, ``knee_angle_left`` ...).
SIDE_TOKENS: dict[str, str] = {"r": "right", "right": "right", "l": "left", "left": "left"}
#: ``knee_sign``: decided from the data, or the factor that makes the file's knee flexion positive.
KNEE_SIGNS: tuple[str | int, ...] = ("auto", 1, -1)
#: What walking looks like at the knee, the basis of the automatic knee sign: flexed (beyond
#: :data:`KNEE_FLEXED_DEG`) for most of the cycle (at least :data:`KNEE_FLEXED_SHARE` of the
#: samples on one side), with a swing peak of :data:`KNEE_SWING_PEAK_DEG`.
KNEE_FLEXED_DEG: float = 5.0
KNEE_FLEXED_SHARE: float = 0.6
KNEE_SWING_PEAK_DEG: tuple[float, float] = (50.0, 75.0)
MIN_SAMPLES: int = 8
DEGREE_THRESHOLD: float = math.pi
CSV_DELIMITERS: tuple[str, ...] = (",", "\t", ";")


def side_of(joint_names: Sequence[str]) -> str | None:
    """The side all ``joint_names`` name (``..._r`` -> "right", ``..._l`` -> "left"), else None."""
    sides = {_side(name) for name in joint_names}
    return sides.pop() if len(sides) == 1 else None


def parse_knee_sign(value: object) -> str | int:
    """A ``knee_sign`` setting as "auto" (also 0, the ROS parameter's auto), 1 or -1; else
    ParameterError."""
    if isinstance(value, str) and value.strip().lower() in ("auto", "1", "+1", "-1", "0"):
        value = value.strip().lower()
        value = "auto" if value in ("auto", "0") else int(value)
    if isinstance(value, bool) or value not in ("auto", 0, 1, -1):
        raise ParameterError("knee_sign", "auto (0), 1 (flexion positive in the file) or -1 "
                             "(flexion negative)", value)
    return "auto" if value in ("auto", 0) else int(value)


@dataclass(frozen=True)
class _Table:
    columns: list[str]
    rows: list[tuple[int, list[str]]]
    header_unit: str | None


@dataclass(frozen=True)
class JointAngleData:
    """Joint angles read from a file: times (N,), angles (N, 2) [rad] in our convention, the
    columns and units read, the knee factor applied, and why each choice was made."""

    t: np.ndarray
    angles: np.ndarray
    columns: tuple[str, str]
    units: tuple[str, str]
    knee_sign: int = 1
    conventions: tuple[str, ...] = ()


def _strip_unit(name: str) -> tuple[str, str | None]:
    low = name.strip().lower()
    for suffix, unit in (("_rad", "rad"), ("_deg", "deg")):
        if low.endswith(suffix):
            return low[: -len(suffix)], unit
    return low, None


def _tokens(column: str) -> list[str]:
    base, _ = _strip_unit(column)
    for sep in ("-", " ", "."):
        base = base.replace(sep, "_")
    return [t for t in base.split("_") if t]


def _side(column: str) -> str | None:
    sides = {SIDE_TOKENS[t] for t in _tokens(column) if t in SIDE_TOKENS}
    return sides.pop() if len(sides) == 1 else None


def _is_exact(column: str, prefixes: tuple[str, ...]) -> bool:
    """The coordinate itself (``knee_angle_r``), not an auxiliary one (``knee_angle_r_beta``)."""
    rest = [t for t in _tokens(column) if t not in SIDE_TOKENS]
    return any(rest == p.split("_") for p in prefixes)


def _read_opensim(path: Path, lines: list[str]) -> _Table:
    end = next((i for i, line in enumerate(lines) if line.strip().lower() == "endheader"), None)
    if end is None:
        raise InputError(str(path), "OpenSim file without an 'endheader' line")
    header_unit = None
    for line in lines[:end]:
        key, sep, value = line.partition("=")
        if sep and key.strip().lower() == "indegrees":
            flag = value.strip().lower()
            if flag not in ("yes", "no"):
                raise InputError(str(path), f"header 'inDegrees={value.strip()}' is neither yes nor no")
            header_unit = "deg" if flag == "yes" else "rad"
    label_idx = next((i for i in range(end + 1, len(lines)) if lines[i].strip()), None)
    if label_idx is None:
        raise InputError(str(path), "no column labels after 'endheader'")
    label_line = lines[label_idx].strip()
    # labels are tab-separated (they may hold spaces); the numbers are whitespace-separated
    columns = ([c.strip() for c in label_line.split("\t") if c.strip()] if "\t" in label_line
               else label_line.split())
    rows = [(i + 1, line.split()) for i, line in enumerate(lines[label_idx + 1 :], start=label_idx + 1) if line.strip()]
    return _Table(columns, rows, header_unit)


def _split_csv(line: str, delimiter: str | None) -> list[str]:
    fields = next(csv.reader([line], delimiter=delimiter, skipinitialspace=True)) if delimiter \
        else line.split()
    return [f.strip().strip("'") for f in fields]


def _read_csv(path: Path, lines: list[str]) -> _Table:
    """Read with the csv module (quoted fields may hold the delimiter); the delimiter is the one
    of :data:`CSV_DELIMITERS` that splits the header into the most fields, else whitespace."""
    numbered = [(i + 1, line) for i, line in enumerate(lines)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise InputError(str(path), "empty file: no header row")
    header = numbered[0][1]
    counts = {d: len(_split_csv(header, d)) for d in CSV_DELIMITERS}
    best = max(CSV_DELIMITERS, key=lambda d: counts[d])
    delimiter = best if counts[best] > 1 else None
    columns = _split_csv(header, delimiter)
    rows = [(n, _split_csv(line, delimiter)) for n, line in numbered[1:]]
    return _Table(columns, rows, None)


def _read_table(path: Path) -> _Table:
    suffix = path.suffix.lower()
    if suffix not in (".mot", ".sto", ".csv"):
        raise InputError(str(path), f"unsupported file type '{suffix}': expected .mot, .sto or .csv")
    if not path.is_file():
        raise InputError(str(path), "file not found")
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise InputError(str(path), f"cannot read file: {exc}") from None
    return _read_opensim(path, lines) if suffix in (".mot", ".sto") else _read_csv(path, lines)


def _available(columns: Sequence[str]) -> str:
    return ", ".join(columns)


def _find_named(path: Path, columns: list[str], name: str, parameter: str) -> int:
    if name in columns:
        return columns.index(name)
    folded = [i for i, c in enumerate(columns) if c.lower() == name.strip().lower()]
    if len(folded) == 1:
        return folded[0]
    raise InputError(
        str(path), f"column '{name}' (from {parameter}) not found; available columns: {_available(columns)}"
    )


def _find_auto(path: Path, columns: list[str], prefixes: tuple[str, ...], joint: str,
               parameter: str, side: str | None) -> int:
    """The column of ``joint``: a name starting with one of ``prefixes``; of ``side`` (or with no
    side) when the file has several; the coordinate itself over auxiliary ones (``*_beta``)."""
    candidates = [i for i, c in enumerate(columns) if _strip_unit(c)[0].startswith(prefixes)]
    wanted = " or ".join(f"'{p}*'" for p in prefixes)
    listed = _available([columns[i] for i in candidates])
    if not candidates:
        raise InputError(
            str(path),
            f"no {joint} angle column found (looked for names starting with {wanted}); set {parameter}; "
            f"available columns: {_available(columns)}",
        )
    sides = {_side(columns[i]) for i in candidates} - {None}
    if side is not None:
        chosen = [i for i in candidates if _side(columns[i]) == side] or \
                 [i for i in candidates if _side(columns[i]) is None]
        if not chosen:
            raise InputError(str(path), f"no {side}-side {joint} angle column (joint_names are of the "
                             f"{side} side) among {listed}; set {parameter} or joint_names")
        candidates = chosen
    elif len(sides) > 1:
        raise InputError(str(path), f"{joint} angle columns of both sides ({listed}) and joint_names "
                         f"do not say which (no _r or _l suffix); set {parameter} or joint_names")
    exact = [i for i in candidates if _is_exact(columns[i], prefixes)]
    if len(exact) == 1:
        return exact[0]
    if len(candidates) == 1:
        return candidates[0]
    raise InputError(
        str(path),
        f"ambiguous {joint} angle column: {_available([columns[i] for i in candidates])}; set {parameter}; "
        f"available columns: {_available(columns)}",
    )


def _column_values(path: Path, table: _Table, index: int) -> np.ndarray:
    name = table.columns[index]
    out = np.empty(len(table.rows))
    for k, (line_no, tokens) in enumerate(table.rows):
        if index >= len(tokens):
            raise InputError(str(path), f"line {line_no} has {len(tokens)} values, too few for column '{name}'")
        token = tokens[index]
        try:
            out[k] = float(token) if token else math.nan
        except ValueError:
            raise InputError(str(path), f"line {line_no}, column '{name}': '{token}' is not a number") from None
    return out


def _check_finite(path: Path, name: str, values: np.ndarray, t: np.ndarray | None) -> None:
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        where = f"data row {bad[0] + 1}" + (f" (t = {t[bad[0]]:.6g} s)" if t is not None and np.isfinite(t[bad[0]]) else "")
        raise InputError(str(path), f"column '{name}' has {bad.size} NaN/non-finite value(s), first at {where}")


def knee_flexion_sign(knee: np.ndarray) -> tuple[int | None, str]:
    """The factor (1 or -1) that makes walking knee angles ``knee`` [rad] flexion-positive,
    and why; ``(None, why)`` when the data do not tell.

    In walking the knee is flexed for most of the cycle: the sign is the side on which at
    least :data:`KNEE_FLEXED_SHARE` of the samples lie beyond :data:`KNEE_FLEXED_DEG`, provided
    the excursion on that side is the larger one. The peak is compared with the swing peak of
    walking, :data:`KNEE_SWING_PEAK_DEG`, in the explanation."""
    deg = np.degrees(np.asarray(knee, dtype=float))
    shares = {1: float(np.mean(deg > KNEE_FLEXED_DEG)), -1: float(np.mean(deg < -KNEE_FLEXED_DEG))}
    sign = 1 if shares[1] >= shares[-1] else -1
    peak, other = float(np.max(sign * deg)), float(np.max(-sign * deg))
    lo, hi = KNEE_SWING_PEAK_DEG
    facts = (f"{shares[sign]:.0%} of the samples beyond {'+' if sign > 0 else '-'}"
             f"{KNEE_FLEXED_DEG:g} deg, peak {sign * peak:+.1f} deg")
    if shares[sign] < KNEE_FLEXED_SHARE or peak <= other:
        return None, (f"no side holds the knee flexed for most of the cycle ({facts}, "
                      f"{shares[-sign]:.0%} on the other side)")
    walking = (f"within the {lo:g}-{hi:g} deg swing peak of walking" if lo <= peak <= hi
               else f"outside the {lo:g}-{hi:g} deg swing peak of walking: check the column")
    return sign, (f"flexion {'positive' if sign > 0 else 'negative'} in the file: {facts} "
                  f"({walking})")


def _decide_knee_sign(path: Path, columns: tuple[str, str], raw: list[np.ndarray],
                      scales: tuple[float, float], knee_sign: str | int) -> tuple[int, str]:
    hip_col, knee_col = columns
    sign, why = knee_flexion_sign(scales[1] * raw[1])
    if knee_sign != "auto":
        agree = "" if sign in (None, knee_sign) else f" (the data suggest the opposite: {why})"
        return int(knee_sign), (f"knee_sign = {knee_sign} (set): "
                                f"{'kept' if knee_sign > 0 else 'negated'}{agree}")
    if sign is None:
        swapped = knee_flexion_sign(scales[0] * raw[0])[0] is not None
        hint = (f"; '{hip_col}' looks like a knee angle: hip and knee columns swapped?" if swapped
                else "; is it a knee angle?")
        raise InputError(str(path), f"cannot tell the sign of knee column '{knee_col}' from the data: "
                         f"{why}{hint} Set knee_sign: 1 (flexion positive) or -1 (flexion negative)")
    return sign, f"{'kept' if sign > 0 else 'negated'}, {why} (knee_sign auto)"


def read_joint_angles(path: str | os.PathLike[str], hip_column: str | None = None,
                      knee_column: str | None = None, angle_unit: str = "auto",
                      side: str | None = "right", knee_sign: str | int = "auto") -> JointAngleData:
    """Read hip and knee angles as :func:`load_joint_angles` does, and return them with the
    columns, units and knee sign taken and why (:class:`JointAngleData`)."""
    validation.one_of("angle_unit", angle_unit, ANGLE_UNITS)
    knee_sign = parse_knee_sign(knee_sign)
    file = Path(path)
    table = _read_table(file)
    columns = table.columns

    time_idx = next((i for i, c in enumerate(columns) if c.lower() in TIME_COLUMNS), None)
    if time_idx is None:
        raise InputError(
            str(file),
            f"no time column (expected one of {', '.join(TIME_COLUMNS)}); available columns: {_available(columns)}",
        )
    hip_idx = (
        _find_named(file, columns, hip_column, "hip_column")
        if hip_column is not None
        else _find_auto(file, columns, HIP_PREFIXES, "hip", "hip_column", side)
    )
    knee_idx = (
        _find_named(file, columns, knee_column, "knee_column")
        if knee_column is not None
        else _find_auto(file, columns, KNEE_PREFIXES, "knee", "knee_column", side)
    )
    if hip_idx == knee_idx:
        raise InputError(str(file), f"hip and knee both map to column '{columns[hip_idx]}'")

    if len(table.rows) < MIN_SAMPLES:
        raise InputError(str(file), f"too few samples: {len(table.rows)} rows, need at least {MIN_SAMPLES}")

    t = _column_values(file, table, time_idx)
    _check_finite(file, columns[time_idx], t, None)
    raw = [_column_values(file, table, i) for i in (hip_idx, knee_idx)]
    for idx, values in zip((hip_idx, knee_idx), raw):
        _check_finite(file, columns[idx], values, t)
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise InputError(
            str(file),
            f"time column '{columns[time_idx]}' is not strictly increasing: "
            f"t = {t[k]:.9g} s at data row {k + 1} is followed by {t[k + 1]:.9g} s",
        )

    units: list[str | None] = []
    why_units: list[str] = []
    for idx in (hip_idx, knee_idx):
        by_name = _strip_unit(columns[idx])[1]
        declared = by_name or table.header_unit
        if declared is not None and angle_unit != "auto" and declared != angle_unit:
            origin = "its name" if by_name else "the file header (inDegrees)"
            raise InputError(
                str(file),
                f"column '{columns[idx]}' is in '{declared}' by {origin}, but angle_unit='{angle_unit}'",
            )
        units.append(declared or (None if angle_unit == "auto" else angle_unit))
        why_units.append("its name" if by_name else "the header's inDegrees" if declared
                         else "angle_unit" if angle_unit != "auto" else "")
    undeclared = [values for values, unit in zip(raw, units) if unit is None]
    if undeclared:
        largest = max(float(np.max(np.abs(v))) for v in undeclared)
        guess = "deg" if largest > DEGREE_THRESHOLD else "rad"
        why_units = [w or f"values up to {largest:.3g} {'>' if guess == 'deg' else '<='} pi"
                     for w in why_units]
        units = [unit or guess for unit in units]

    names = (columns[hip_idx], columns[knee_idx])
    scales = tuple(math.pi / 180.0 if unit == "deg" else 1.0 for unit in units)
    sign, why_sign = _decide_knee_sign(file, names, raw, scales, knee_sign)
    angles = np.column_stack((scales[0] * raw[0], sign * scales[1] * raw[1]))
    conventions = (
        f"hip '{names[0]}': {units[0]} ({why_units[0]}), taken as flexion positive (OpenSim's "
        "convention and ours)",
        f"knee '{names[1]}': {units[1]} ({why_units[1]}), {why_sign}",
    )
    return JointAngleData(t, angles, names, (str(units[0]), str(units[1])), sign, conventions)


def load_joint_angles(path: str | os.PathLike[str], hip_column: str | None = None,
                      knee_column: str | None = None, angle_unit: str = "auto", *,
                      side: str | None = "right", knee_sign: str | int = "auto",
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Read hip and knee angles from an OpenSim .mot/.sto or a .csv file.

    Returns ``(t, angles)``: times (N,) [s] and angles (N, 2) [rad] in our convention
    (hip, knee; flexion positive). Column, side, unit and sign rules are in the module
    docstring. Raises :class:`InputError` for a missing or malformed file, missing or
    ambiguous columns (listing the available ones), NaN values, non-increasing time, fewer than
    :data:`MIN_SAMPLES` rows, or a knee whose sign the data do not tell (``knee_sign`` auto).
    """
    data = read_joint_angles(path, hip_column, knee_column, angle_unit, side, knee_sign)
    return data.t, data.angles

