"""The Monte-Carlo study's sensitivity sweep: every parameter and case, and one point run."""
from exo_afoftsmc.studies.monte_carlo.draw_runs import STATUSES
from exo_afoftsmc.studies.monte_carlo.sweep import SWEEP, SweepPoint, run_sweep_point, sweep_points


def test_sweep_points_cover_every_parameter_and_case():
    points = sweep_points()
    keys = {p.parameter for p in points if p.parameter}
    assert keys == set(SWEEP)
    for key, (_, values, paper, _) in SWEEP.items():
        assert paper in values
        assert len([p for p in points if p.parameter == key]) == len(values) * 3
    row = run_sweep_point((SweepPoint("L", 10, "nominal"), 0.02, {}))
    assert row["parameter"] == "L" and row["case"] == "nominal" and row["status"] in STATUSES
