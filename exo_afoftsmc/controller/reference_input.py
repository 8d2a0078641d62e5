"""The controller's reference input: received JointTrajectory windows on the states' time axis
(pure numpy, no ROS).

The convention is joint_trajectory_controller's: ``header.stamp`` 0 = start at the first state
after the trajectory arrived, otherwise at ``header.stamp``; ``time_from_start`` is relative to
that start. A window whose first point lies after the current one's first point continues
it (its points replace those from there on); any other replaces it.
"""
from __future__ import annotations

import numpy as np

from exo_afoftsmc.base.signals import RefSample
from exo_reference.trajectory import TrajectorySampler


class ReferenceInput:
    """The received trajectory placed on the states' time axis.

    ``origin_ns`` is the start in the states' time base; the sampler holds times relative to
    it (float seconds stay exact with epoch stamps). A trajectory stamped 0 waits for the
    first state to be placed (``pending``) and is kept whole so that a time reset can place
    it again."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.sampler: TrajectorySampler | None = None
        self.origin_ns = 0
        self.pending: tuple[np.ndarray, ...] | None = None
        self.on_receipt: tuple[np.ndarray, ...] | None = None

    @property
    def ready(self) -> bool:
        """True once a trajectory is here (placed or waiting for the first state)."""
        return self.sampler is not None or self.pending is not None

    def take(self, start_ns: int, points: tuple[np.ndarray, ...], now_ns: int | None) -> bool:
        """Take a trajectory; True if it replaces the current one (not a continuation)."""
        if start_ns == 0:
            self.on_receipt = points
            if now_ns is None:
                self.pending = points
                return self.sampler is not None
            start_ns = now_ns
        else:
            self.on_receipt = None
        return self._place(start_ns, points)

    def _place(self, start_ns: int, points: tuple[np.ndarray, ...]) -> bool:
        """Point times are taken in whole nanoseconds from the origin, as state times are: a
        point has the same time in every window that carries it, and a state on a point's
        time samples that point exactly."""
        times, q, dq, ddq = points
        self.pending = None
        times_ns = np.rint(times * 1e9).astype(np.int64)
        if self.sampler is not None:
            rel = (times_ns + (start_ns - self.origin_ns)) * 1e-9
            if rel[0] > self.sampler.start:
                self.sampler.extend(rel, q, dq, ddq)
                return False
        self.sampler = TrajectorySampler(times_ns * 1e-9, q, dq, ddq, self.dt)
        self.origin_ns = start_ns
        return True

    def place_pending(self, now_ns: int) -> bool:
        """A trajectory stamped 0 waiting for a state starts at ``now_ns``; True if placed."""
        return self._place(now_ns, self.pending) if self.pending is not None else False

    def restart(self, now_ns: int) -> None:
        """After a time reset: a trajectory that started on receipt starts again now."""
        if self.on_receipt is not None:
            self.sampler = None
            self._place(now_ns, self.on_receipt)

    def sample(self, stamp_ns: int) -> RefSample:
        """The reference at the state stamped ``stamp_ns`` (the states' time base) [ns]."""
        return self.sampler.sample((stamp_ns - self.origin_ns) * 1e-9)

    def forget_before(self, stamp_ns: int) -> None:
        """Drop the points more than 1 s before the state stamped ``stamp_ns``."""
        if self.sampler is not None:
            self.sampler.discard_before((stamp_ns - self.origin_ns) * 1e-9 - 1.0)
