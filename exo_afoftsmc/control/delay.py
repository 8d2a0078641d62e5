"""Delay compensation: the law answers the state its command will act on (design.md §7).

On a real robot the command computed from x(k) reaches the actuators during period k and is
applied from the next update on: one sample of delay at least. A deadbeat law (AFOFTSMC with
the paper's ε = 500, P ≈ 1e−12) is not stable with that delay. With a delay of d periods the
predictor runs the nominal discrete model (eq 8 with d = 0, the same model the law uses) d
steps ahead from the measured x(k) with the torques that act meanwhile,

    x̂(k+d) = F(… F(x(k), u_k) …, u_{k+d−1}),   u_j = the newest command sent that acts
                                                      at update j (zero before any),

and the law is computed on x̂(k+d) against the reference at t + dT (a state predictor in the
manner of a Smith predictor). Each command sent is kept with the update it acts from
(``effective``: the state's stamp + dT), so states that were skipped, and a delay that
changes from one state to the next, are accounted for exactly.

``predict``: d = ``delay_steps`` for every state (every state answered, as offline).
``adaptive`` (the node): d per state from the timing, :class:`DelayEstimator` — the update
that follows the command's expected arrival; offline it is ``predict``.

Pure numpy, no rclpy.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.batch import lead_shape

DELAY_COMPENSATIONS = ("none", "predict", "adaptive")
#: commands kept (a delay longer than this many periods is not predicted over)
HISTORY = 64


class StatePredictor:
    """x̂(k+d) from x(k) and the commands sent with the updates they act from (``predict``,
    then ``push`` the new one). Offline every call is the next period and d = ``steps``; the
    node calls :meth:`schedule` first with the state's stamp and its delay.

    With ``batch`` = B it predicts B runs at once (x (B, 4), commands (B, 2)) that share the
    stamps and the delay (offline, ``predict``): the model's batched :meth:`predict`."""

    def __init__(self, model, steps: int, batch: int | None = None) -> None:
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ParameterError("delay_steps", "a whole number of control periods >= 1", steps)
        self.model = model
        self.steps = steps
        self._shape = lead_shape(batch) + (2,)
        self.dt_ns = round(model.dt * 1e9)
        self.reset()

    @property
    def lead_time(self) -> float:
        """How far ahead the law looks for the state being answered [s]: d·T."""
        return self.ahead * self.model.dt

    def reset(self) -> None:
        self._sent: deque[tuple[int, np.ndarray]] = deque(maxlen=HISTORY)
        self._stamp: int | None = None
        self._next_stamp = 0
        self.ahead = self.steps

    def schedule(self, stamp_ns: int, steps: int) -> None:
        """The next :meth:`predict` / :meth:`push` answer the state stamped ``stamp_ns`` [ns],
        whose command acts ``steps`` (>= 1) updates later."""
        self._stamp, self.ahead = int(stamp_ns), max(1, min(int(steps), HISTORY))

    def _stamp_now(self) -> int:
        return self._next_stamp if self._stamp is None else self._stamp

    def applied_at(self, t_ns: int) -> np.ndarray:
        """The torque acting over the period from ``t_ns``: the newest command sent that acts
        from an update at or before it (zero before any)."""
        for effective, u in reversed(self._sent):
            if effective <= t_ns:
                return u
        return np.zeros(self._shape)

    def predict(self, x: np.ndarray, bias: np.ndarray | None = None) -> np.ndarray:
        """x̂(k+d). ``bias`` [N·m] is added to every torque: the torque disturbance estimated
        by a disturbance observer (``disturbance_observer.py``), taken as constant over the d
        periods, so that the prediction uses the same plant model as the observer
        (x(k+1) = F(x(k), u + τ̃_d)). Without it the prediction is the nominal model's."""
        stamp = self._stamp_now()
        for j in range(self.ahead):
            u = self.applied_at(stamp + j * self.dt_ns)
            x = self.model.predict(x, u if bias is None else u + bias)
        return x

    def push(self, u: np.ndarray) -> None:
        """The command just sent: it acts from the update d periods after the state's."""
        stamp = self._stamp_now()
        effective = stamp + self.ahead * self.dt_ns
        if self._sent and effective < self._sent[-1][0]:
            effective = self._sent[-1][0]           # a later command never acts earlier
        self._sent.append((effective, np.array(u, dtype=float)))
        self._next_stamp = stamp + self.dt_ns
        self._stamp = None


class DelayEstimator:
    """The delay of the command answering a state, in periods, from the node's clock.

    The stamps are the robot's update times in its own time base (simulated kT or its wall
    clock); the callback times are this node's monotonic clock. Their smallest difference over
    the last ``window`` states is the offset between the two clocks plus the fastest delivery,
    so update j is taken at stamp_j + offset. A command expected to be published at
    ``now + compute`` and to reach the robot ``margin`` later acts from the first update after
    that: d = floor((now + compute + margin − (stamp + offset)) / T) + 1, at least ``minimum``.
    ``compute`` follows the node's own compute time (exponential average of the last ~20)."""

    def __init__(self, dt: float, minimum: int, margin_s: float, window: int = 500) -> None:
        self.dt_ns = round(dt * 1e9)
        self.minimum = minimum
        self.margin_ns = round(margin_s * 1e9)
        self.window = window
        self.reset()

    def reset(self) -> None:
        self._offsets: deque[int] = deque(maxlen=self.window)
        self._min = None
        self.compute_ns = 0.0

    def steps(self, stamp_ns: int, now_ns: int) -> int:
        offset = now_ns - stamp_ns
        if len(self._offsets) == self.window and self._offsets[0] == self._min:
            self._offsets.append(offset)
            self._min = min(self._offsets)
        else:
            self._offsets.append(offset)
            self._min = offset if self._min is None else min(self._min, offset)
        lateness = offset - self._min + self.compute_ns + self.margin_ns
        return max(self.minimum, int(lateness // self.dt_ns) + 1)

    def computed(self, elapsed_ns: int) -> None:
        self.compute_ns += 0.05 * (elapsed_ns - self.compute_ns)
