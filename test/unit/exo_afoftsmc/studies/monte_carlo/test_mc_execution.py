"""Running a Monte-Carlo study: the same table for the same seed whatever the worker count,
every draw accounted for, the progress bar, and the default study against its golden file."""
import json
from pathlib import Path

from exo_afoftsmc.studies.monte_carlo.draw_runs import STATUSES
from exo_afoftsmc.studies.monte_carlo.execution import Progress, run_study
from exo_afoftsmc.studies.monte_carlo.study import CONTROLLERS, Study
from exo_afoftsmc.studies.monte_carlo.variants import parse_variants
from mc_helpers import N, SHORT, table

GOLDEN = Path(__file__).parent / "data" / "monte_carlo_default_seed1.json"


def test_same_seed_same_table_and_independent_of_worker_count(study, serial):
    again = run_study(study, workers=1, sweep=False, show_progress=False)
    assert table(again) == table(serial)
    parallel = run_study(study, workers=2, sweep=False, show_progress=False)
    assert table(parallel) == table(serial)
    assert parallel.draws == serial.draws
    other = run_study(Study(seed=8, n=N, duration=SHORT), workers=1, sweep=False,
                      show_progress=False)
    assert table(other) != table(serial)


def test_every_draw_is_accounted_for(serial):
    rows = serial.rows
    assert len(rows) == N * len(CONTROLLERS)
    assert {(r["draw"], r["controller"]) for r in rows} == \
        {(i, c) for i in range(N) for c in CONTROLLERS}
    counts = serial.counts
    assert sum(sum(c.values()) for c in counts.values()) == N * len(CONTROLLERS)
    for c in CONTROLLERS:
        assert sum(counts[c].values()) == N
    for r in rows:
        assert r["status"] in STATUSES
        saturated = r["saturated_steps_hip"] + r["saturated_steps_knee"] > 0
        assert r["status"] == "diverged" or (r["status"] == "saturated") == saturated


def test_progress_bar_only_on_request(capsys):
    import io
    buf = io.StringIO()
    p = Progress(3, "draws", buf, enabled=True)
    for i in range(1, 4):
        p._last = -1.0
        p.update(i)
    assert "3/3" in buf.getvalue() and buf.getvalue().endswith("\n")
    quiet = io.StringIO()
    Progress(3, "draws", quiet).update(3)          # a StringIO is not a terminal
    assert quiet.getvalue() == ""


def test_the_default_study_is_the_one_before_variants():
    """Rows and draws of monte_carlo.py as it was before --variants (commit 0acd8c6), run on
    the laws and loop of commit 8738a15 (the loop samples the reference at the measurement's
    time since a95db28): seed 1, 3 draws of 0.3 s, as drawn and with delay 1 / no actuator
    limit. The default study and an explicit `--variants afoftsmc csmc ftsmc` reproduce them
    exactly; a change of the laws, the plant or the loop shows here too."""
    golden = json.loads(GOLDEN.read_text())
    assert Study(seed=1, n=1).controllers == ("afoftsmc", "csmc", "ftsmc") == CONTROLLERS
    for name, case in golden.items():
        for controllers in (CONTROLLERS, parse_variants(["afoftsmc", "csmc", "ftsmc"])):
            st = Study(seed=1, n=3, duration=0.3, fixed=case["fixed"], controllers=controllers)
            res = run_study(st, workers=1, sweep=False, show_progress=False)
            assert table(res) == case["rows"], name
            assert res.draws == case["draws"], name


def test_variant_studies_are_reproducible_and_worker_independent():
    st = Study(seed=5, n=3, duration=SHORT, fixed={"sensor": {"delay": 1}},
               controllers=("csmc+predict", "afoftsmc+predict", "afoftsmc"))
    one = run_study(st, workers=1, sweep=False, show_progress=False)
    assert table(run_study(st, workers=2, sweep=False, show_progress=False)) == table(one)
    assert table(run_study(st, workers=1, sweep=False, show_progress=False)) == table(one)
    assert [r["controller"] for r in one.rows] == list(st.controllers) * 3
