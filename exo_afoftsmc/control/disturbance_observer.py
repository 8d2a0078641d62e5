"""A discrete disturbance observer (DOB) for any of the three laws (option
``disturbance_observer: dob``; the paper's configs use ``none``).

The one-step-delayed estimate of Su, Drakunov & Özgüner (2000): on the nominal discrete model
x(k+1) = f(x(k)) + b(x(k)) u(k) + d(k), b = [0; T M_b⁻¹] (math.md §2), the disturbance that
acted over the last period is what the model does not explain,

    d̂(k−1) = x(k) − f(x(k−1)) − b(x(k−1)) u_a(k−1),

u_a(k−1) the torque *applied* between the two measurements. Only the velocity rows of the
model carry a disturbance (the position rows are q + T q̇, exact up to the integration error),
so the observer returns the generalized-torque disturbance the law can cancel, in N·m:

    τ̂_d(k) = (M_b(x(k−1)) / T) · [velocity rows of d̂]  =  (M_b/T)(q̇(k) − f_v(x(k−1))) − u_a(k−1),

and its first-order low-pass, a = exp(−2π f_c T) with f_c = ``dob_bandwidth`` [Hz],

    τ̃_d(k) = a τ̃_d(k−1) + (1 − a) τ̂_d(k),     τ̃_d = 0 after a reset

(its step response is 1 − a^k; time constant T / (1 − a) ≈ 1 / (2π f_c)). Everything the
nominal model misses shows up in τ̂_d: the external torque, model mismatch (masses, damping),
the plant's own saturation. :class:`exo_afoftsmc.control.safety.SafeController` subtracts τ̃_d from the
law's command before the safety filter, u = law(x, ref) − τ̃_d, which is adding the cancellation
of the estimated disturbance to u_eq = (M_b/T)(…) of any law.

Which command was applied between the measurements (``delay_steps`` = n)
-----------------------------------------------------------------------
The observer is told every command *actually sent* (after the safety filter: saturation, rate
limit and guards included, :meth:`push`) and assumes the loop has n periods of delay between
sending a command and the measurements seeing it act, i.e. that the torque applied between the
measurements y(k−1) and y(k) is the command sent n + 1 steps before y(k) arrives, u(k−1−n):

- n = 0 (no delay compensation): the offline loop of ``closed_loop.py`` without a sensor delay
  (the command computed from x(k) is applied over [k, k+1), so between x(k−1) and x(k) acted
  u(k−1), the previous command);
- n = d (``delay_compensation: predict`` with ``delay_steps`` d, which is how
  ``build_controller`` sets it): the real robot with d = 1 (the command computed from x(k) is
  applied from the next update on, so between x(k−1) and x(k) acted u(k−2)); and the offline
  loop with ``Sensor(SensorConfig(delay=d))`` (the law sees y(k) = x(k−d); between x(k−1−d)
  and x(k−d) acted u(k−1−d)). Both are the same assumption as the state predictor's
  (``delay.py``), whose queue of commands this mirrors one entry deeper.

If the true delay differs from n, the estimate mixes the disturbance with the difference of two
commands; the observer is then wrong, as the predictor is. Before any command the robot applies
zero torque, so the queue starts with zeros (as the predictor's). The first measurement after a
reset gives no estimate (τ̂_d = 0). A measurement bitwise equal to the previous one (a held or
repeated sample: the offline sensor fills its delay line with its first reading) is not a new
sample: the estimate is held, the queue of commands still advances. A non-finite measurement
or estimate is skipped the same way (the estimate is held), so it cannot poison the filter.

Pure numpy, no rclpy.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.batch import lead_shape, matvec

DISTURBANCE_OBSERVERS = ("none", "dob")


@dataclass(frozen=True)
class DobConfig:
    """``bandwidth`` f_c of the low-pass [Hz], 0 < f_c ≤ 1/(2T); ``delay_steps`` n of the
    module docstring (0 = the command sent last is the one applied); ``dt`` = T [s]."""

    bandwidth: float = 20.0
    delay_steps: int = 0
    dt: float = 0.001

    def __post_init__(self) -> None:
        v.positive("dt", self.dt)
        fc = v.positive("dob_bandwidth", self.bandwidth)
        nyquist = 0.5 / self.dt
        if fc > nyquist:
            raise ParameterError("dob_bandwidth", f"0 < dob_bandwidth <= 1/(2 dt) = {nyquist:g} Hz",
                                 self.bandwidth)
        object.__setattr__(self, "bandwidth", fc)
        n = self.delay_steps
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ParameterError("delay_steps", "a whole number of control periods >= 0", n)
        object.__setattr__(self, "delay_steps", int(n))

    @property
    def pole(self) -> float:
        """a = exp(−2π f_c T) of the low-pass."""
        return math.exp(-2.0 * math.pi * self.bandwidth * self.dt)


class DisturbanceObserver:
    """``tau = dob.update(y)`` at each step on the measured state, then ``dob.push(u_sent)``.

    After :meth:`update`, :attr:`raw` is τ̂_d(k) and :attr:`filtered` τ̃_d(k) [N·m], the two
    rows of :attr:`signal_groups`. With ``batch`` = B it observes B runs at once (y (B, 4),
    commands and estimates (B, 2)), each run on its own: a run's held or non-finite sample
    holds only that run's estimate."""

    signal_groups = ("d_hat", "d_hat_f")

    def __init__(self, model, config: DobConfig = DobConfig(), batch: int | None = None) -> None:
        if abs(model.dt - config.dt) > 1e-12:
            raise ParameterError("dt", "the observer's dt equals the nominal model's dt",
                                 (config.dt, model.dt))
        self._lead = lead_shape(batch)
        self.model = model
        self.config = config
        self._a = config.pole
        self.reset()

    def update_config(self, config: DobConfig) -> None:
        """A new bandwidth from the next update on (the estimate is kept); a new delay or dt
        restarts the observer."""
        if (config.delay_steps, config.dt) != (self.config.delay_steps, self.config.dt):
            self.config = config
            self._a = config.pole
            self.reset()
            return
        self.config = config
        self._a = config.pole

    def reset(self) -> None:
        """Forget the previous measurement, the commands sent and the estimate."""
        n = self.config.delay_steps + 1
        joints = self._lead + (2,)
        self._sent: deque[np.ndarray] = deque([np.zeros(joints)] * n, maxlen=n)
        self._prev = np.zeros(self._lead + (4,))
        self._seen = np.zeros(self._lead, dtype=bool)      # a previous measurement, per run
        self.raw = np.zeros(joints)
        self.filtered = np.zeros(joints)

    @property
    def applied(self) -> np.ndarray:
        """The command taken as applied between the previous measurement and the next one."""
        return self._sent[0]

    def estimate(self, x_prev: np.ndarray, x: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """τ̂_d = (M_b(x_prev)/T)(q̇ − f_v(x_prev)) − u_applied [N·m]: the one-step estimate."""
        f, mb = self.model.terms(x_prev)
        return matvec(mb, (x[..., 2:] - f[..., 2:]) / self.model.dt) - u_applied

    def update(self, x: np.ndarray) -> np.ndarray:
        """Take the measurement y(k); returns the filtered estimate τ̃_d(k)."""
        x = np.array(x, dtype=float)
        finite = np.isfinite(x).all(axis=-1)
        if not finite.any():
            return self.filtered
        new = finite & self._seen & (x != self._prev).any(axis=-1)
        if new.any():
            with np.errstate(invalid="ignore", over="ignore"):
                raw = self.estimate(self._prev, x, self.applied)
            take = (new & np.isfinite(raw).all(axis=-1))[..., None]
            self.raw = np.where(take, raw, self.raw)
            self.filtered = np.where(take, self._a * self.filtered + (1.0 - self._a) * raw,
                                     self.filtered)
        self._prev = np.where(finite[..., None], x, self._prev)
        self._seen = self._seen | finite
        return self.filtered

    def push(self, u: np.ndarray) -> None:
        """The command actually sent at this step (after the safety filter)."""
        self._sent.append(np.array(u, dtype=float))
