"""The leading batch axis of the controller's parts: B runs stepped at once, one configuration.

A part built with ``batch=None`` serves one run (x (4,), u (2,)); with ``batch=B`` it serves B
runs (x (B, 4), u (B, 2)), every operation elementwise or a stacked per-run product, so that
a run's result does not depend on the other runs of its batch."""
from __future__ import annotations

from exo_afoftsmc.base import validation as v


def lead_shape(batch: int | None) -> tuple[int, ...]:
    """() for one run, (B,) for a batch of ``batch`` = B >= 1 runs."""
    return () if batch is None else (v.positive_int("batch", batch),)
