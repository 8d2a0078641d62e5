"""Tracking metrics: the paper's Table 1 (RMSE, MAE, MTE per joint) and more (section 4, math.md §7)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: The paper's Table 1 (rad), hip then knee. FTSMC's hip MAE 0.0370 exceeds its RMSE and MTE,
#: which is impossible (likely 0.0037): reported as printed and flagged.
PAPER_TABLE1 = {
    "afoftsmc": {"rmse": (0.0056, 0.0075), "mae": (0.0026, 0.0057), "mte": (0.0300, 0.0529)},
    "csmc": {"rmse": (0.0066, 0.0189), "mae": (0.0056, 0.0166), "mte": (0.0174, 0.0529)},
    "ftsmc": {"rmse": (0.0056, 0.0128), "mae": (0.0370, 0.0105), "mte": (0.0253, 0.0529)},
}
PAPER_TABLE1_FLAGS = {("ftsmc", "mae", 0): "printed 0.0370 > its RMSE and MTE: impossible, likely 0.0037"}


@dataclass(frozen=True)
class JointMetrics:
    """Metrics of one joint over a run of N steps."""

    rmse: float
    mae: float
    mte: float
    rms_torque: float
    peak_torque: float
    chattering: float
    settle_time: float
    band_fraction: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def rmse(e: np.ndarray) -> np.ndarray:
    """sqrt(mean e²) per column."""
    return np.sqrt(np.mean(np.square(e), axis=0))


def mae(e: np.ndarray) -> np.ndarray:
    """mean |e| per column."""
    return np.mean(np.abs(e), axis=0)


def mte(e: np.ndarray) -> np.ndarray:
    """max |e| per column."""
    return np.max(np.abs(e), axis=0)


def chattering(u: np.ndarray, duration: float) -> np.ndarray:
    """Total variation of the torque per second, Σ|Δu| / duration (N·m/s)."""
    return np.sum(np.abs(np.diff(u, axis=0)), axis=0) / duration


def settle_time(t: np.ndarray, e: np.ndarray, band: float) -> np.ndarray:
    """First time after which |e| stays below ``band`` (inf if it never settles)."""
    out = np.full(e.shape[1], np.inf)
    for j in range(e.shape[1]):
        outside = np.flatnonzero(np.abs(e[:, j]) >= band)
        if outside.size == 0:
            out[j] = t[0]
        elif outside[-1] + 1 < len(t):
            out[j] = t[outside[-1] + 1]
    return out


def band_fraction(s: np.ndarray, band: float | np.ndarray) -> np.ndarray:
    """Share of steps with |s| inside the band."""
    return np.mean(np.abs(s) < band, axis=0)


def joint_metrics(t: np.ndarray, e: np.ndarray, u: np.ndarray, s: np.ndarray | None,
                  error_band: float = 0.01, sliding_band: float = 0.01) -> list[JointMetrics]:
    """Every metric per joint from time (N,), position error (N, J), torque (N, J), surface (N, J)."""
    e = np.asarray(e, dtype=float)
    u = np.asarray(u, dtype=float)
    duration = float(t[-1] - t[0]) + (float(t[1] - t[0]) if len(t) > 1 else 0.0)
    cols = [rmse(e), mae(e), mte(e), rmse(u), mte(u), chattering(u, duration),
            settle_time(t, e, error_band),
            band_fraction(s, sliding_band) if s is not None else np.full(e.shape[1], np.nan)]
    return [JointMetrics(*(float(c[j]) for c in cols)) for j in range(e.shape[1])]
