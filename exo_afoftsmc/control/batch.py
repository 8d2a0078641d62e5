"""The leading batch axis of the controller's parts: B runs stepped at once, one configuration.

A part built with ``batch=None`` serves one run (x (4,), u (2,)); with ``batch=B`` it serves B
runs (x (B, 4), u (B, 2)), every operation elementwise or a stacked per-run product, so that
a run's result does not depend on the other runs of its batch."""
from __future__ import annotations

import numpy as np

from exo_afoftsmc.base import validation as v


def lead_shape(batch: int | None) -> tuple[int, ...]:
    """() for one run, (B,) for a batch of ``batch`` = B >= 1 runs."""
    return () if batch is None else (v.positive_int("batch", batch),)


def matvec(m: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """m v for m (..., 2, 2) and v (..., 2): one 2×2 product per run, the same numbers as
    ``m @ v`` of the run alone."""
    if vec.ndim == 1:
        return m @ vec
    return (m @ vec[..., None])[..., 0]
