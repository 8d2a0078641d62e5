"""The leg's M, C q̇ and G written out from math.md §1, for tests that derive expected values
without the code under test (exo_afoftsmc/base/dynamics.py)."""
from __future__ import annotations

import math

import numpy as np

from exo_afoftsmc.base.dynamics import LegParams

G = 9.81


def leg_terms(p: LegParams, x):
    """M, C q̇ and G of math.md §1 at x = [q1, q2, q̇1, q̇2]."""
    q1, q2, w1, w2 = x
    a = p.I1 + p.m1 * p.lc1 ** 2 + p.m2 * p.l1 ** 2
    b = p.m2 * p.l1 * p.lc2
    d = p.I2 + p.m2 * p.lc2 ** 2
    h = b * math.sin(q2)
    M = np.array([[a + d + 2 * b * math.cos(q2), -(d + b * math.cos(q2))],
                  [-(d + b * math.cos(q2)), d]])
    C = h * np.array([[-w2, w2 - w1], [w1, 0.0]])
    Gv = G * np.array([(p.m1 * p.lc1 + p.m2 * p.l1) * math.sin(q1) + p.m2 * p.lc2 * math.sin(q1 - q2),
                       -p.m2 * p.lc2 * math.sin(q1 - q2)])
    return M, C @ np.array([w1, w2]), Gv
