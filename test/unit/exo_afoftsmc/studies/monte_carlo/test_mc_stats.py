"""Monte-Carlo statistics: quantiles and win rates with diverged runs in them, and the
report's medians, p95 and win rates against a direct computation."""
import math

import numpy as np
import pytest

from exo_afoftsmc.control.sensor import Sensor
from exo_afoftsmc.studies.closed_loop import run
from exo_afoftsmc.studies.monte_carlo import draw_runs
from exo_afoftsmc.studies.monte_carlo.stats import quantile, summarize, win_rates
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, JOINTS, sensor_config
from exo_afoftsmc.studies.monte_carlo.tables import REPORT_METRICS
from exo_afoftsmc.studies.scenario import load_scenario
from mc_helpers import N, SHORT


def test_a_diverged_run_loses_every_comparison_and_counts_as_inf():
    rows = [{"draw": 0, "controller": "afoftsmc", "status": "diverged", **draw_runs._inf_metrics()},
            {"draw": 0, "controller": "csmc", "status": "ok",
             **{k: 0.01 for k in draw_runs._inf_metrics()}}]
    assert win_rates(rows, controllers=("afoftsmc", "csmc"))[("hip", "csmc", "afoftsmc")] == 1.0
    s = summarize(rows, controllers=("afoftsmc", "csmc"), metrics=("rmse",))
    assert s[0]["n"] == 1 and s[0]["median"] == math.inf


def test_quantile_matches_numpy_and_handles_divergence():
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 200):
        x = rng.lognormal(size=n)
        assert quantile(x, 0.5) == pytest.approx(np.median(x), rel=1e-12)
        assert quantile(x, 0.95) == pytest.approx(np.percentile(x, 95), rel=1e-12)
    assert quantile([1.0, 2.0, math.inf], 0.5) == 2.0
    assert quantile([1.0, 2.0, math.nan], 0.95) == math.inf


def test_report_numbers_against_a_direct_computation(serial, study):
    """Rerun each draw by hand (load_scenario + closed_loop.run + Sensor) and recompute the
    medians, p95 and win rates the study reports."""
    direct = {c: [] for c in CONTROLLERS}
    for i in range(N):
        params = study.draw(i)
        for c in CONTROLLERS:
            sc = load_scenario(c, "nominal", duration=SHORT,
                               overrides={p: params[p] for p in ("plant", "reference")})
            gait, law, plant, steps = sc.build()
            sensor = Sensor(sensor_config(params["sensor"]),
                            seed=np.random.SeedSequence(study.seed, spawn_key=(i, 1)))
            with np.errstate(all="ignore"):
                res = run(gait, law, plant, steps, sensor=sensor)
            e = res.e
            direct[c].append({
                "rmse": np.sqrt(np.mean(e ** 2, axis=0)),
                "mte": np.max(np.abs(e), axis=0),
                "rms_torque": np.sqrt(np.mean(res.u_applied ** 2, axis=0)),
                "chattering": np.sum(np.abs(np.diff(res.u_applied, axis=0)), axis=0) / SHORT,
                "rmse_late": np.sqrt(np.mean(e[steps // 2:] ** 2, axis=0)),
            })
    summary = {(s["controller"], s["joint"], s["metric"]): s for s in serial.summary}
    for c in CONTROLLERS:
        for j, joint in enumerate(JOINTS):
            for metric in REPORT_METRICS:
                values = np.array([d[metric][j] for d in direct[c]])
                s = summary[(c, joint, metric)]
                assert s["n"] == N
                assert s["median"] == pytest.approx(np.median(values), rel=1e-9)
                assert s["p95"] == pytest.approx(np.percentile(values, 95), rel=1e-9)
    wins = serial.wins
    for j, joint in enumerate(JOINTS):
        for a in CONTROLLERS:
            for b in CONTROLLERS:
                if a != b:
                    expected = np.mean([direct[a][i]["rmse"][j] < direct[b][i]["rmse"][j]
                                        for i in range(N)])
                    assert wins[(joint, a, b)] == pytest.approx(expected)
