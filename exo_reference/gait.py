"""Periodic hip/knee gait reference from measured joint angles (pure numpy).

A gait cycle is fitted with a least-squares Fourier series per joint, which makes the reference
smooth, exactly periodic and gives analytic velocity and acceleration. Joint order is (hip, knee);
hip flexion is positive with the thigh forward, knee flexion is positive, 0 = straight knee.

Builtin source
    ``exo_reference/data/subject01_walk1_right.csv`` (OpenSim example subject01, right leg, 60 Hz;
    see ``data/README.md``). The fit covers the two complete right-leg cycles that start at the
    right heel strike at :data:`BUILTIN_HEEL_STRIKE` = 0.6183 s (from the force plates). The
    builtin period :data:`BUILTIN_PERIOD` = 1.2289 s is the mean of those two cycles: heel strike
    0.6183 s to the kinematically estimated third heel strike ≈ 3.076 s, divided by two. The first
    cycle alone lasts 1.235 s by the force plates, the second ≈ 1.22 s. Phase 0 is right heel strike.

User files
    Read by :mod:`exo_reference.gait_files` (formats, columns, side, knee sign and units are
    described there).

Range of motion
    :class:`GaitReference` refuses a reference (after scaling) outside
    ``limit_lower``/``limit_upper`` (default: the controller's soft limits, inside the plant's
    joint stops), naming the file, the column, the range and the likely cause: a knee sign,
    degrees read as radians, swapped hip and knee columns, or a gait beyond the range.

Period of a user file
    With ``period=None`` it is estimated by :func:`estimate_period`: the first dominant peak of the
    normalised autocorrelation of the hip angle (resampled on a uniform grid) with parabolic
    sub-sample interpolation, refined by choosing the period whose periodic Fourier series fits
    the whole record best (grid search over +-2 samples, then a parabola through the best three
    points). This needs about 1.5 cycles of data or more. The fit then uses the largest whole
    number of cycles that the record holds, starting at its first sample (phase 0 = first sample).

Scaling and ramp-in
    * ``cadence_scale`` c: the effective period is ``period / c``, so q_c(t) = q(c t), dq scales
      by c and ddq by c^2.
    * ``rom_scale`` r: q = mean + r (q_fit - mean), with the mean taken over the cycle, i.e. the
      constant Fourier term; dq and ddq scale by r.
    * ``step_height_scale`` h: the knee's flexion above its most extended angle of the cycle
      (after ROM scaling), knee = min + h (knee_r - min): h > 1 flexes the knee more in swing,
      which lifts the foot higher, and leaves the extended knee of stance where it is.
    * ``ramp_time`` Tr > 0: q = s(t) q_gait(t) with the quintic smoothstep
      s(u) = 10u^3 - 15u^4 + 6u^5, u = clip(t / Tr, 0, 1); q = dq = ddq = 0 for t <= 0 and the
      plain gait for t >= Tr. dq and ddq follow by the product rule.
"""
from __future__ import annotations

import functools
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_afoftsmc.base import validation
from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.base.leg import SOFT_LOWER, SOFT_UPPER
from exo_afoftsmc.base.signals import RefSample
from exo_reference.gait_files import (ANGLE_UNITS, DEGREE_THRESHOLD, SIDES, JointAngleData,
                                      parse_knee_sign, read_joint_angles)

DATA_DIR: Path = Path(__file__).resolve().parent / "data"
BUILTIN_CSV: Path = DATA_DIR / "subject01_walk1_right.csv"
BUILTIN_HEEL_STRIKE: float = 0.6183
BUILTIN_PERIOD: float = 1.2289

#: Default range of motion a reference must stay in [rad] (hip, knee): the leg's soft range, the
#: controller's default safety limits.
LIMIT_LOWER: tuple[float, float] = SOFT_LOWER
LIMIT_UPPER: tuple[float, float] = SOFT_UPPER
#: Phases at which a cycle's extremes are taken (range of motion, the knee's most extended angle).
CYCLE_GRID: np.ndarray = np.linspace(0.0, 1.0, 4001)

_TWO_PI = 2.0 * math.pi
_EVAL_CHUNK = 65536
_LOG = logging.getLogger(__name__)
_JOINTS = ("hip", "knee")


@dataclass(frozen=True)
class GaitConfig:
    """Where the gait comes from and how it is shaped in time and amplitude.

    ``source`` is ``"builtin"`` (shipped subject01 right leg) or a path to a .mot/.sto/.csv file.
    ``side`` ("right", "left" or None) picks a file's columns when it holds both legs (the
    nodes take it from ``joint_names``); ``knee_sign`` is "auto" (from the data) or the factor
    (1, -1) that makes the file's knee flexion positive. ``limit_lower``/``limit_upper`` (hip,
    knee) [rad] bound the reference: one outside them is refused.
    ``period`` is the gait-cycle period of the source data [s]; None takes the builtin value or
    estimates it from a user file. ``phase`` in [0, 1) is the gait-cycle phase at t = 0.
    ``dt`` is the control period used for the k+1 values of :class:`RefSample`.
    """

    source: str = "builtin"
    hip_column: str | None = None
    knee_column: str | None = None
    angle_unit: str = "auto"
    side: str | None = "right"
    knee_sign: str | int = "auto"
    limit_lower: tuple[float, float] = LIMIT_LOWER
    limit_upper: tuple[float, float] = LIMIT_UPPER
    period: float | None = None
    harmonics: int = 10
    cadence_scale: float = 1.0
    rom_scale: float = 1.0
    step_height_scale: float = 1.0
    ramp_time: float = 0.0
    phase: float = 0.0
    dt: float = 0.001

    def __post_init__(self) -> None:
        source = os.fspath(self.source) if isinstance(self.source, os.PathLike) else self.source
        if not isinstance(source, str) or not source.strip():
            raise ParameterError("source", '"builtin" or a path to a .mot/.sto/.csv file', self.source)
        object.__setattr__(self, "source", source)
        for name in ("hip_column", "knee_column"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value.strip()):
                raise ParameterError(name, "None (auto-detect) or a column name", value)
        validation.one_of("angle_unit", self.angle_unit, ANGLE_UNITS)
        if self.side is not None:
            validation.one_of("side", self.side, SIDES)
        object.__setattr__(self, "knee_sign", parse_knee_sign(self.knee_sign))
        lower = validation.per_joint("limit_lower", self.limit_lower)
        upper = validation.per_joint("limit_upper", self.limit_upper)
        if np.any(lower >= upper):
            raise ParameterError("limit_lower", "limit_lower < limit_upper for each joint",
                                 (self.limit_lower, self.limit_upper))
        object.__setattr__(self, "limit_lower", tuple(float(x) for x in lower))
        object.__setattr__(self, "limit_upper", tuple(float(x) for x in upper))
        if self.period is not None:
            object.__setattr__(self, "period", validation.positive("period", self.period))
        object.__setattr__(self, "harmonics", validation.positive_int("harmonics", self.harmonics))
        object.__setattr__(self, "cadence_scale", validation.positive("cadence_scale", self.cadence_scale))
        object.__setattr__(self, "rom_scale", validation.positive("rom_scale", self.rom_scale))
        object.__setattr__(self, "step_height_scale",
                           validation.positive("step_height_scale", self.step_height_scale))
        object.__setattr__(self, "ramp_time", validation.non_negative("ramp_time", self.ramp_time))
        phase = validation.finite("phase", self.phase)
        if not 0.0 <= phase < 1.0:
            raise ParameterError("phase", "0 <= phase < 1", self.phase)
        object.__setattr__(self, "phase", phase)
        object.__setattr__(self, "dt", validation.positive("dt", self.dt))

    @property
    def is_builtin(self) -> bool:
        """True when the shipped subject01 right-leg data are used."""
        return self.source == "builtin"


def _range_problem(path: Path, data: JointAngleData, config: GaitConfig, q: np.ndarray) -> str | None:
    """Why the reference positions ``q`` (N, 2) leave [limit_lower, limit_upper], or None."""
    lower, upper = np.array(config.limit_lower), np.array(config.limit_upper)
    low, high = q.min(axis=0), q.max(axis=0)

    def fits(j: int, a: float, b: float) -> bool:
        return bool(lower[j] <= a and b <= upper[j])

    problems = []
    for j, joint in enumerate(_JOINTS):
        if fits(j, low[j], high[j]):
            continue
        other = 1 - j
        if (data.units[j] == "rad" and max(-low[j], high[j]) > DEGREE_THRESHOLD
                and fits(j, math.radians(low[j]), math.radians(high[j]))):
            cause = ("the unit: the values look like degrees read as radians "
                     "(set angle_unit: deg or name the column *_deg)")
        elif fits(j, -high[j], -low[j]):
            cause = (f"the knee sign: the file's knee flexion is {'negative' if data.knee_sign > 0 else 'positive'}"
                     f" (set knee_sign: {-data.knee_sign})" if joint == "knee"
                     else "the hip sign: the file's hip flexion is negative (negate the column)")
        elif fits(j, low[other], high[other]) and fits(other, low[j], high[j]):
            cause = (f"the columns: '{data.columns[j]}' looks like the {_JOINTS[other]} and "
                     f"'{data.columns[other]}' like the {joint}: hip and knee columns swapped? "
                     "(set hip_column and knee_column)")
        else:
            cause = (f"a gait beyond this joint's range (rom_scale {config.rom_scale:g}), or a "
                     f"column of another joint (check {joint}_column)")
        problems.append(
            f"column '{data.columns[j]}' ({joint}) gives a reference from {low[j]:.3f} to "
            f"{high[j]:.3f} rad ({math.degrees(low[j]):.1f} to {math.degrees(high[j]):.1f} deg), "
            f"outside the {joint}'s range of motion [{lower[j]:.3f}, {upper[j]:.3f}] rad "
            f"(limit_lower/limit_upper: the controller's soft limits, inside the plant's joint "
            f"stops); likely cause: {cause}")
    if not problems:
        return None
    return "refused, the reference is impossible: " + "; ".join(problems) + \
        ". Read as: " + "; ".join(data.conventions)


def sample_rate(t: np.ndarray) -> float:
    """Sampling rate [Hz] from the median sample interval."""
    return 1.0 / float(np.median(np.diff(t)))


def max_harmonics(period: float, rate: float) -> int:
    """Largest harmonic count whose top frequency stays below the Nyquist frequency rate / 2."""
    return max(int(math.ceil(period * rate / 2.0)) - 1, 0)


def _design(tau: np.ndarray, period: float, harmonics: int) -> np.ndarray:
    theta = np.multiply.outer(tau * (_TWO_PI / period), np.arange(1, harmonics + 1))
    return np.hstack((np.ones((tau.size, 1)), np.cos(theta), np.sin(theta)))


def _lstsq_rms(tau: np.ndarray, angles: np.ndarray, period: float, harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    design = _design(tau, period, harmonics)
    coef, *_ = np.linalg.lstsq(design, angles, rcond=None)
    residual = angles - design @ coef
    return coef, np.sqrt(np.mean(residual**2, axis=0))


def estimate_period(t: np.ndarray, angles: np.ndarray, harmonics: int = 10) -> float:
    """Gait-cycle period [s] of a record: hip autocorrelation, refined by a whole-record periodic fit.

    ``t`` (N,) strictly increasing, ``angles`` (N, 2) [rad] (hip, knee). The hip angle is resampled
    at the median sample rate and its normalised (unbiased) autocorrelation is searched, beyond its
    first zero crossing and up to 75 % of the record length, for the smallest-lag local peak that
    reaches 80 % of the highest one; a parabola through it gives a sub-sample lag. That lag is then
    refined within +-2 samples to the period whose periodic Fourier series (``harmonics`` terms,
    capped at the Nyquist limit) fits both joints over the whole record best. Raises
    :class:`InputError` when the highest peak is below 0.5 or none exists (record shorter than
    about 1.5 cycles, or not periodic).
    """
    t = np.asarray(t, dtype=float)
    angles = np.asarray(angles, dtype=float)
    rate = sample_rate(t)
    n_grid = int(math.floor((t[-1] - t[0]) * rate)) + 1
    grid = t[0] + np.arange(n_grid) / rate
    x = np.interp(grid, t, angles[:, 0])
    x = x - x.mean()
    spectrum = np.fft.rfft(x, 2 * n_grid)
    acf = np.fft.irfft(spectrum * np.conj(spectrum), 2 * n_grid)[:n_grid]
    if acf[0] <= 0.0:
        raise InputError("period estimate", "the hip angle is constant: cannot estimate the gait period")
    acf = acf / (n_grid - np.arange(n_grid)) / (acf[0] / n_grid)
    max_lag = int(0.75 * (n_grid - 1))
    negative = np.flatnonzero(acf[: max_lag + 1] < 0.0)
    problem = "no clear gait cycle in the hip angle (needs about 1.5 cycles or more); give period explicitly"
    if negative.size == 0:
        raise InputError("period estimate", problem)
    lags = np.arange(negative[0] + 1, max_lag)
    peaks = lags[(acf[lags] >= acf[lags - 1]) & (acf[lags] >= acf[lags + 1])]
    if peaks.size == 0 or acf[peaks].max() < 0.5:
        raise InputError("period estimate", problem)
    k = int(peaks[acf[peaks] >= 0.8 * acf[peaks].max()][0])
    left, mid, right = acf[k - 1], acf[k], acf[k + 1]
    curvature = left - 2.0 * mid + right
    coarse = (k + (0.5 * (left - right) / curvature if curvature < 0.0 else 0.0)) / rate

    tau = t - t[0]
    h = max(1, min(harmonics, max_harmonics(coarse, rate)))
    candidates = coarse + np.linspace(-2.0, 2.0, 41) / rate
    cost = np.array([np.sum(_lstsq_rms(tau, angles, p, h)[1] ** 2) for p in candidates])
    b = int(np.clip(np.argmin(cost), 1, candidates.size - 2))
    c_left, c_mid, c_right = cost[b - 1], cost[b], cost[b + 1]
    curvature = c_left - 2.0 * c_mid + c_right
    step = candidates[1] - candidates[0]
    offset = 0.5 * (c_left - c_right) / curvature if curvature > 0.0 else 0.0
    return float(candidates[b] + np.clip(offset, -1.0, 1.0) * step)


def _smoothstep(u: float | np.ndarray, duration: float) -> tuple:
    """C2 quintic smoothstep of u = t / duration in [0, 1]: value and first two time derivatives."""
    s0 = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    s1 = u**2 * (30.0 + u * (-60.0 + 30.0 * u)) / duration
    s2 = u * (60.0 + u * (-180.0 + 120.0 * u)) / (duration * duration)
    return s0, s1, s2


class GaitReference:
    """Smooth, exactly periodic hip/knee reference fitted to measured gait.

    Attributes: ``config``; ``period`` the effective period [s] after cadence scaling;
    ``source_period`` the period of the data [s]; ``harmonics``; ``fit_rms`` (2,) rms residual
    of the Fourier fit against the fitted samples [rad]; ``fit_window`` (start, end) of the
    fitted data [s, source time]; ``n_cycles`` fitted; ``columns`` and ``units`` read;
    ``knee_sign`` the factor applied to the knee column and ``conventions`` why each column,
    unit and sign was taken (logged); ``mean`` (2,) cycle mean [rad] before scaling;
    ``knee_min`` the most extended knee angle of the scaled cycle [rad].

    Raises :class:`InputError` for a reference outside [limit_lower, limit_upper] (naming the
    file, the column, the range and the likely cause: sign, unit or swapped columns).
    """

    def __init__(self, config: GaitConfig = GaitConfig()) -> None:
        self.config = config
        path = BUILTIN_CSV if config.is_builtin else Path(config.source)
        fit = _source_fit(config)
        data, start, period, end, n_cycles, coef, rms = (
            fit.data, fit.start, fit.period, fit.end, fit.n_cycles, fit.coef.copy(), fit.rms.copy())
        self.columns = data.columns
        self.units = data.units
        self.knee_sign = data.knee_sign
        self.conventions = data.conventions

        self.source_period = float(period)
        self.period = self.source_period / config.cadence_scale
        self.harmonics = config.harmonics
        self.fit_window = (float(start), float(end))
        self.n_cycles = n_cycles
        self.fit_rms = rms
        self.fit_rms.setflags(write=False)
        self.mean = coef[0].copy()
        self.mean.setflags(write=False)

        h = config.harmonics
        a = coef[1 : h + 1] * config.rom_scale
        b = coef[h + 1 :] * config.rom_scale
        order = np.arange(1, h + 1, dtype=float)[:, None]
        w = order * (_TWO_PI / self.period)
        self._orders = order[:, 0].copy()
        self._kernel = np.vstack(
            (
                np.hstack((a, w * b, -(w**2) * a)),
                np.hstack((b, -w * a, -(w**2) * b)),
            )
        )
        self._offset = np.concatenate((self.mean, np.zeros(4)))
        self.knee_min = float(self.shape(CYCLE_GRID)[:, 1].min())
        if config.step_height_scale != 1.0:
            hgt = config.step_height_scale
            self._kernel[:, 1::2] *= hgt
            self._offset[1] = self.knee_min + hgt * (self._offset[1] - self.knee_min)
            self.knee_min = float(self.shape(CYCLE_GRID)[:, 1].min())
        self._inv_period = 1.0 / self.period
        self._phase = config.phase
        self._ramp = config.ramp_time if config.ramp_time > 0.0 else -math.inf
        self._dt = config.dt
        cycle = self.shape(CYCLE_GRID)[:, 0:2]
        problem = _range_problem(path, data, config, cycle)
        if problem:
            raise InputError(str(path), problem)
        for line in self.conventions:
            _LOG.info("%s: %s", path, line)

    def _gait(self, t: np.ndarray) -> np.ndarray:
        x = self._phase + t * self._inv_period
        x -= np.floor(x)
        theta = np.multiply.outer(x * _TWO_PI, self._orders)
        out = np.concatenate((np.cos(theta), np.sin(theta)), axis=-1) @ self._kernel
        out += self._offset
        return out

    def _apply_ramp(self, t: np.ndarray, out: np.ndarray) -> np.ndarray:
        s0, s1, s2 = _smoothstep(np.clip(t / self._ramp, 0.0, 1.0), self._ramp)
        m = np.zeros((t.size, 3, 3))
        m[:, 0, 0] = m[:, 1, 1] = m[:, 2, 2] = s0
        m[:, 1, 0] = s1
        m[:, 2, 1] = 2.0 * s1
        m[:, 2, 0] = s2
        return (m @ out.reshape(t.size, 3, 2)).reshape(t.size, 6)

    def shape(self, phase: np.ndarray) -> np.ndarray:
        """The cycle as a function of its phase, without ramp: (N, 6) columns q (hip, knee),
        dq/dphase, d2q/dphase2 at ``phase`` (N,) [cycles; 1 = one period, ``config.phase``
        not added], with this reference's ROM scaling. A session integrates the phase itself
        (:mod:`exo_reference.session`)."""
        x = np.asarray(phase, dtype=float)
        x = x - np.floor(x)
        theta = np.multiply.outer(x * _TWO_PI, self._orders)
        out = np.concatenate((np.cos(theta), np.sin(theta)), axis=-1) @ self._kernel
        out += self._offset
        out[:, 2:4] *= self.period
        out[:, 4:6] *= self.period * self.period
        return out

    def sample(self, t: float) -> RefSample:
        """Reference at t and t + dt (the per-step call of a discrete controller)."""
        t = float(t)
        if not math.isfinite(t):
            raise ParameterError("t", "a finite number", t)
        t_next = t + self._dt
        out = self._gait(np.array((t, t_next)))
        if t < self._ramp:
            rows = []
            for ti in (t, t_next):
                s0, s1, s2 = _smoothstep(min(max(ti / self._ramp, 0.0), 1.0), self._ramp)
                rows.append(((s0, 0.0, 0.0), (s1, s0, 0.0), (s2, 2.0 * s1, s0)))
            out = (np.array(rows) @ out.reshape(2, 3, 2)).reshape(2, 6)
        out.flags.writeable = False
        return RefSample(t, out[0, 0:2], out[0, 2:4], out[0, 4:6], out[1, 0:2], out[1, 2:4])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised reference: q, dq, ddq, each (N, 2), at the times ``t`` (N,) [s]."""
        times = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        if not np.all(np.isfinite(times)):
            raise ParameterError("t", "finite numbers", t)
        out = np.empty((times.size, 6))
        for lo in range(0, times.size, _EVAL_CHUNK):
            chunk = times[lo : lo + _EVAL_CHUNK]
            block = self._gait(chunk)
            if self._ramp > 0.0 and chunk.min() < self._ramp:
                block = self._apply_ramp(chunk, block)
            out[lo : lo + _EVAL_CHUNK] = block
        return out[:, 0:2].copy(), out[:, 2:4].copy(), out[:, 4:6].copy()


@dataclass(frozen=True)
class _SourceFit:
    """What a gait file gives whatever the scaling (cadence, ROM, step height, phase): its
    data, the fitted window and period, the Fourier coefficients and their residual."""

    data: JointAngleData
    start: float
    period: float
    end: float
    n_cycles: int
    coef: np.ndarray
    rms: np.ndarray


def _source_fit(config: GaitConfig) -> _SourceFit:
    """The fit of ``config``'s source, computed once while the file is unchanged (a study
    builds the same few gaits for hundreds of runs)."""
    path = BUILTIN_CSV if config.is_builtin else Path(config.source)
    try:
        stat = path.stat()
        stamp = (str(path), stat.st_mtime_ns, stat.st_size)
    except OSError:
        stamp = (str(path), -1, -1)       # read_joint_angles names the missing file
    return _cached_fit(stamp, config.hip_column, config.knee_column, config.angle_unit,
                       config.side, config.knee_sign, config.harmonics, config.period,
                       config.is_builtin)


@functools.lru_cache(maxsize=32)
def _cached_fit(stamp: tuple[str, int, int], hip_column, knee_column, angle_unit, side,
                knee_sign, harmonics: int, given_period, builtin: bool) -> _SourceFit:
    path = Path(stamp[0])
    data = read_joint_angles(path, hip_column, knee_column, angle_unit, side, knee_sign)
    t, angles = data.t, data.angles
    if builtin:
        start = BUILTIN_HEEL_STRIKE
        period = given_period if given_period is not None else BUILTIN_PERIOD
    else:
        start = float(t[0])
        period = given_period if given_period is not None else estimate_period(t, angles, harmonics)
    rate = sample_rate(t)
    tol = 1e-6 / rate
    span = float(t[-1]) - start
    n_cycles = int(math.floor(span / period + 1e-6))
    if n_cycles < 1:
        raise InputError(
            str(path), f"data from {start:.6g} s to {t[-1]:.6g} s cover less than one period ({period:.6g} s)"
        )
    end = start + n_cycles * period
    inside = (t >= start - tol) & (t <= end + tol)
    h_max = min(max_harmonics(period, rate), (int(inside.sum()) - 1) // 2)
    if harmonics > h_max:
        raise ParameterError(
            "harmonics",
            f"1 <= harmonics <= {h_max} (Nyquist limit of the data: period {period:.6g} s "
            f"sampled at {rate:.6g} Hz, {int(inside.sum())} samples fitted)",
            harmonics,
        )
    coef, rms = _lstsq_rms(t[inside] - start, angles[inside], period, harmonics)
    coef.setflags(write=False)
    rms.setflags(write=False)
    return _SourceFit(data, start, period, end, n_cycles, coef, rms)
