"""The reference sample every block passes along the step shape ``u = law.step(x, ref)``: what the
reference sources produce (gait, session, trajectory sampler) and what the control laws read."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True, eq=False)
class RefSample:
    """Reference at step k and k+1: what a discrete control law needs (x_d(k), x_d(k+1)).

    ``q``, ``dq``, ``ddq`` are (2,) arrays [rad, rad/s, rad/s^2] at time ``t``;
    ``q_next``, ``dq_next`` the position and velocity one control period later. A batch of B
    runs has (B, 2) fields and ``t`` (B,) (:mod:`exo_reference.gait_table`).
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    q_next: np.ndarray
    dq_next: np.ndarray

    @property
    def x_d(self) -> np.ndarray:
        """State reference [q, dq] at t, shape (4,) (a batch: (B, 4))."""
        return np.concatenate((self.q, self.dq), axis=-1)

    @property
    def x_d_next(self) -> np.ndarray:
        """State reference [q_next, dq_next] at t + dt, shape (4,) (a batch: (B, 4))."""
        return np.concatenate((self.q_next, self.dq_next), axis=-1)
