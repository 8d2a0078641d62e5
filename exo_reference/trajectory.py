"""Per-step sampling of a received joint trajectory with quintic Hermite interpolation (pure numpy).

The controller gets its reference as trajectory points (time_from_start, positions, velocities,
accelerations), joint order (hip, knee). Between two points the quintic polynomial matching
position, velocity and acceleration at both ends is used, so q, dq and ddq are continuous and a
quintic polynomial (or anything smoother sampled densely) is reproduced. Each segment's
polynomial coefficients are computed once, when points arrive; :meth:`TrajectorySampler.sample`
then costs one bisection and one small matrix product.
"""
from __future__ import annotations

import bisect
import math

import numpy as np

from exo_afoftsmc.base import validation
from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.base.signals import RefSample
from exo_reference.gait import GaitReference

_SOURCE = "TrajectorySampler"
_SPAN_TOLERANCE = 1e-9
_ZERO_ROW = (0.0,) * 6


def _as_points(
    times: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, minimum: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    try:
        t = np.asarray(times, dtype=float)
        arrays = [np.asarray(a, dtype=float) for a in (q, dq, ddq)]
    except (TypeError, ValueError) as exc:
        raise InputError(_SOURCE, f"trajectory points are not numeric: {exc}") from None
    if t.ndim != 1:
        raise InputError(_SOURCE, f"times must be a 1-D array, got shape {t.shape}")
    if t.size < minimum:
        raise InputError(_SOURCE, f"need at least {minimum} trajectory point(s), got {t.size}")
    for name, a in zip(("q", "dq", "ddq"), arrays):
        if a.shape != (t.size, 2):
            raise InputError(_SOURCE, f"{name} must have shape ({t.size}, 2) (hip, knee), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InputError(_SOURCE, f"{name} contains NaN or infinite values")
    if not np.all(np.isfinite(t)):
        raise InputError(_SOURCE, "times contain NaN or infinite values")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise InputError(
            _SOURCE, f"times must be strictly increasing: point {k + 1} at {t[k + 1]!r} s follows {t[k]!r} s"
        )
    return t.copy(), arrays[0].copy(), arrays[1].copy(), arrays[2].copy()


def quintic_coefficients(
    times: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray
) -> np.ndarray:
    """Coefficients (N-1, 6, 2) of p(tau) = sum_k c_k tau^k on each segment, tau = t - times[i]."""
    h = np.diff(times)[:, None]
    p0, p1 = q[:-1], q[1:]
    v0, v1 = dq[:-1], dq[1:]
    a0, a1 = ddq[:-1], ddq[1:]
    d = p1 - p0 - v0 * h - 0.5 * a0 * h**2
    e = (v1 - v0 - a0 * h) * h
    f = (a1 - a0) * h**2
    coef = np.empty((h.shape[0], 6, 2))
    coef[:, 0] = p0
    coef[:, 1] = v0
    coef[:, 2] = 0.5 * a0
    coef[:, 3] = (20.0 * d - 8.0 * e + f) / (2.0 * h**3)
    coef[:, 4] = (-30.0 * d + 14.0 * e - 2.0 * f) / (2.0 * h**4)
    coef[:, 5] = (12.0 * d - 6.0 * e + f) / (2.0 * h**5)
    return coef


def _rows(tau: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    t2 = tau * tau
    t3 = t2 * tau
    return (
        (1.0, tau, t2, t3, t3 * tau, t3 * t2),
        (0.0, 1.0, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t3 * tau),
        (0.0, 0.0, 2.0, 6.0 * tau, 12.0 * t2, 20.0 * t3),
    )


class TrajectorySampler:
    """Quintic Hermite interpolation of trajectory points, sampled once per control step.

    ``times`` (N,) strictly increasing [s], ``q``, ``dq``, ``ddq`` (N, 2) (hip, knee) [rad, rad/s,
    rad/s^2]; ``dt`` the control period used for the k+1 values. :meth:`sample` covers
    ``[start, end - dt]``.
    """

    def __init__(self, times: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, dt: float) -> None:
        self._dt = validation.positive("dt", dt)
        self._set(*_as_points(times, q, dq, ddq, minimum=2))

    def _set(self, times: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, coef: np.ndarray | None = None) -> None:
        self._times = times
        self._q, self._dq, self._ddq = q, dq, ddq
        self._coef = quintic_coefficients(times, q, dq, ddq) if coef is None else coef
        self._knots = times.tolist()
        self._last_segment = times.size - 2

    @property
    def start(self) -> float:
        """Time of the first point [s]."""
        return self._knots[0]

    @property
    def end(self) -> float:
        """Time of the last point [s]."""
        return self._knots[-1]

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._dt

    @property
    def times(self) -> np.ndarray:
        """Point times (N,) [s] (a copy)."""
        return self._times.copy()

    def __len__(self) -> int:
        return len(self._knots)

    def _segment(self, t: float) -> int:
        return min(max(bisect.bisect_right(self._knots, t) - 1, 0), self._last_segment)

    def sample(self, t: float) -> RefSample:
        """Reference at t and t + dt; t must lie in [start, end - dt], else :class:`InputError`."""
        t = float(t)
        knots = self._knots
        if not (knots[0] <= t <= knots[-1] - self._dt + _SPAN_TOLERANCE):
            raise InputError(
                _SOURCE,
                f"t = {t!r} s is outside the covered span [{knots[0]!r}, {knots[-1] - self._dt!r}] s "
                f"(points {knots[0]!r} to {knots[-1]!r} s, dt = {self._dt!r} s)",
            )
        t_next = t + self._dt
        i = self._segment(t)
        j = self._segment(t_next)
        now = _rows(t - knots[i])
        after = _rows(t_next - knots[j])
        if i == j:
            out = np.array((*now, after[0], after[1])) @ self._coef[i]
        elif j == i + 1:
            # the usual case (points one period apart): both segments in one batched product
            rows = np.array((now, (after[0], after[1], _ZERO_ROW)))
            out = (rows @ self._coef[i:j + 1]).reshape(6, 2)
        else:
            out = np.empty((5, 2))
            out[:3] = np.array(now) @ self._coef[i]
            out[3:] = np.array(after[:2]) @ self._coef[j]
        out.flags.writeable = False
        return RefSample(t, out[0], out[1], out[2], out[3], out[4])

    def extend(self, times: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> None:
        """Append points; stored points at or after the first new time are replaced by the new ones."""
        t, q, dq, ddq = _as_points(times, q, dq, ddq, minimum=1)
        keep = bisect.bisect_left(self._knots, float(t[0]))
        if keep + t.size < 2:
            raise InputError(
                _SOURCE, f"extend() would leave {keep + t.size} point(s); at least 2 are needed"
            )
        first = max(keep - 1, 0)
        merged = (
            np.concatenate((self._times[:keep], t)),
            np.concatenate((self._q[:keep], q)),
            np.concatenate((self._dq[:keep], dq)),
            np.concatenate((self._ddq[:keep], ddq)),
        )
        fresh = quintic_coefficients(*(a[first:] for a in merged))
        self._set(*merged, coef=np.concatenate((self._coef[:first], fresh)))

    def discard_before(self, t: float) -> None:
        """Drop points no longer needed to sample at times >= t (keeps the segment containing t)."""
        t = validation.finite("t", t)
        first = self._segment(t)
        if first > 0:
            self._set(
                self._times[first:], self._q[first:], self._dq[first:], self._ddq[first:], coef=self._coef[first:]
            )


def sample_points(
    gait: GaitReference, t0: float, t1: float, spacing: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Trajectory points of ``gait`` at t0, t0 + spacing, ... up to the first point >= t1.

    Returns ``(times (N,), q, dq, ddq (N, 2))``, ready for :class:`TrajectorySampler` or a
    JointTrajectory message; uniform spacing and coverage of [t0, t1].
    """
    t0 = validation.finite("t0", t0)
    t1 = validation.finite("t1", t1)
    spacing = validation.positive("spacing", spacing)
    if not t1 > t0:
        raise ParameterError("t1", f"t1 > t0 = {t0!r}", t1)
    count = int(math.ceil((t1 - t0) / spacing - 1e-9)) + 1
    times = t0 + spacing * np.arange(count)
    q, dq, ddq = gait.evaluate(times)
    return times, q, dq, ddq
