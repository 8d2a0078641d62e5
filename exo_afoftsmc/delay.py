"""Delay compensation: the law answers the state its command will act on (design.md §7).

On a real robot the command computed from x(k) reaches the actuators during period k and is
applied from the next update on: one sample of delay at least. A deadbeat law (AFOFTSMC with
the paper's ε = 500, P ≈ 1e−12) is not stable with that delay. With ``delay_steps`` = d the
predictor runs the nominal discrete model (eq 8 with d = 0, the same model the law uses) d
steps ahead from the measured x(k) with the commands already sent but not yet applied,

    x̂(k+d) = F(… F(x(k), u(k−d)) …, u(k−1)),

and the law is computed on x̂(k+d) against the reference at t + dT (a state predictor in the
manner of a Smith predictor). Before any command the robot applies zero torque, so the queue
starts with zeros.

Pure numpy, no rclpy.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from exo_afoftsmc.errors import ParameterError

DELAY_COMPENSATIONS = ("none", "predict")


class StatePredictor:
    """x̂(k+d) from x(k) and the last d commands sent (``predict``, then ``push`` the new one)."""

    def __init__(self, model, steps: int) -> None:
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ParameterError("delay_steps", "a whole number of control periods >= 1", steps)
        self.model = model
        self.steps = steps
        self.reset()

    @property
    def lead_time(self) -> float:
        """How far ahead the law looks [s]: d·T."""
        return self.steps * self.model.dt

    def reset(self) -> None:
        self._sent: deque[np.ndarray] = deque([np.zeros(2)] * self.steps, maxlen=self.steps)

    def predict(self, x: np.ndarray, bias: np.ndarray | None = None) -> np.ndarray:
        """x̂(k+d). ``bias`` [N·m] is added to every queued command: the torque disturbance
        estimated by a disturbance observer (``disturbance_observer.py``), taken as constant
        over the d periods, so that the prediction uses the same plant model as the observer
        (x(k+1) = F(x(k), u + τ̃_d)). Without it the prediction is the nominal model's."""
        if bias is None:
            for u in self._sent:
                x = self.model.predict(x, u)
            return x
        for u in self._sent:
            x = self.model.predict(x, u + bias)
        return x

    def push(self, u: np.ndarray) -> None:
        self._sent.append(np.array(u, dtype=float))
