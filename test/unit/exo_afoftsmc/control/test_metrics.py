"""Metrics (math.md §7) against values worked out by hand, and the paper's Table 1 as printed."""
import math

import numpy as np
import pytest

from exo_afoftsmc.control import metrics
from exo_afoftsmc.control.metrics import PAPER_TABLE1, PAPER_TABLE1_FLAGS

E = np.array([[1.0, -2.0],
              [-3.0, 4.0]])


def test_rmse_mae_mte_by_hand():
    np.testing.assert_allclose(metrics.rmse(E), [math.sqrt(5.0), math.sqrt(10.0)])
    np.testing.assert_allclose(metrics.mae(E), [2.0, 3.0])
    np.testing.assert_allclose(metrics.mte(E), [3.0, 4.0])


def test_single_column_and_constant_error():
    e = np.full((7, 1), -0.25)
    assert metrics.rmse(e)[0] == pytest.approx(0.25)
    assert metrics.mae(e)[0] == pytest.approx(0.25)
    assert metrics.mte(e)[0] == pytest.approx(0.25)


def test_mae_le_rmse_le_mte_on_any_data():
    rng = np.random.default_rng(0)
    for _ in range(20):
        e = rng.standard_cauchy((50, 2))
        assert np.all(metrics.mae(e) <= metrics.rmse(e) + 1e-12)
        assert np.all(metrics.rmse(e) <= metrics.mte(e) + 1e-12)


def test_chattering_is_total_variation_per_second():
    u = np.array([[0.0, 0.0],
                  [1.0, -2.0],
                  [0.0, 2.0]])
    # |1 − 0| + |0 − 1| = 2 and |−2 − 0| + |2 + 2| = 6, over 2 s
    np.testing.assert_allclose(metrics.chattering(u, 2.0), [1.0, 3.0])
    np.testing.assert_allclose(metrics.chattering(np.ones((10, 2)), 1.0), [0.0, 0.0])


def test_settle_time_is_first_time_after_which_error_stays_in_band():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    e = np.array([[0.5, 0.001, 0.5],
                  [0.2, -0.002, 0.5],
                  [0.005, 0.003, 0.5],
                  [-0.2, 0.0, 0.001],
                  [0.001, 0.0, 0.02]])
    out = metrics.settle_time(t, e, 0.01)
    assert out[0] == pytest.approx(0.4)
    assert out[1] == pytest.approx(0.0)
    assert math.isinf(out[2])


def test_band_fraction_counts_strictly_inside():
    s = np.array([[0.001, 1.0],
                  [0.5, -0.002],
                  [0.0, 0.01]])
    np.testing.assert_allclose(metrics.band_fraction(s, 0.01), [2 / 3, 1 / 3])
    np.testing.assert_allclose(metrics.band_fraction(s, np.array([0.1, 1.0])), [2 / 3, 2 / 3])


def test_joint_metrics_combines_them_with_duration_n_times_t():
    t = np.array([0.0, 0.5, 1.0])
    e = np.array([[0.0, 3.0], [4.0, 0.0], [0.0, 0.0]])
    u = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 3.0]])
    s = np.array([[0.0, 1.0], [0.0, 1.0], [1.0, 1.0]])
    hip, knee = metrics.joint_metrics(t, e, u, s, error_band=0.1, sliding_band=0.5)
    assert hip.rmse == pytest.approx(math.sqrt(16 / 3))
    assert knee.mae == pytest.approx(1.0)
    assert hip.mte == 4.0 and knee.mte == 3.0
    assert hip.rms_torque == pytest.approx(1.0)
    assert knee.rms_torque == pytest.approx(math.sqrt(3.0))
    assert knee.peak_torque == 3.0
    # three samples of 0.5 s each span 1.5 s; hip Σ|Δu| = 4, knee 3
    assert hip.chattering == pytest.approx(4 / 1.5)
    assert knee.chattering == pytest.approx(3 / 1.5)
    assert hip.settle_time == pytest.approx(1.0)
    assert knee.settle_time == pytest.approx(0.5)
    assert hip.band_fraction == pytest.approx(2 / 3)
    assert knee.band_fraction == 0.0
    assert set(hip.as_dict()) == {"rmse", "mae", "mte", "rms_torque", "peak_torque", "chattering",
                                  "settle_time", "band_fraction"}
    no_s = metrics.joint_metrics(t, e, u, None)
    assert math.isnan(no_s[0].band_fraction)


def test_paper_table1_is_as_printed():
    """Zhou et al. 2023, Table 1 (rad), hip then knee."""
    assert PAPER_TABLE1 == {
        "afoftsmc": {"rmse": (0.0056, 0.0075), "mae": (0.0026, 0.0057), "mte": (0.0300, 0.0529)},
        "csmc": {"rmse": (0.0066, 0.0189), "mae": (0.0056, 0.0166), "mte": (0.0174, 0.0529)},
        "ftsmc": {"rmse": (0.0056, 0.0128), "mae": (0.0370, 0.0105), "mte": (0.0253, 0.0529)},
    }


def test_flags_are_exactly_the_entries_breaking_mae_le_rmse_le_mte():
    """MAE ≤ RMSE ≤ MTE holds for any data; an entry breaking it is a misprint."""
    broken = set()
    for law, row in PAPER_TABLE1.items():
        for j in range(2):
            mae, rmse, mte = row["mae"][j], row["rmse"][j], row["mte"][j]
            if mae > rmse or mae > mte:
                broken.add((law, "mae", j))
            if rmse > mte:
                broken.add((law, "rmse", j))
    assert broken == {("ftsmc", "mae", 0)}
    assert set(PAPER_TABLE1_FLAGS) == broken
    assert "0.0370" in PAPER_TABLE1_FLAGS[("ftsmc", "mae", 0)]
