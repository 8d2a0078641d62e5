"""Study hygiene: runs.csv grows as draws finish; an interrupted study keeps them and
``--resume DIR`` finishes it with the same files, byte for byte, as a study never interrupted."""
import csv
import math

import pytest

from exo_afoftsmc.studies import experiment
from exo_afoftsmc.studies.monte_carlo import draw_runs, execution
from exo_afoftsmc.studies.monte_carlo.runs_log import RunsLog, read_finished

ARGS = ["--monte-carlo", "5", "--seed", "11", "--duration", "0.05", "--workers", "1",
        "--no-sweep", "--no-figures", "-p", "sensor:delay=0"]
OUTPUTS = ("runs.csv", "draws.csv", "summary.csv", "win_rates.csv", "factors.csv",
           "variants.csv")


def _main(argv):
    with pytest.raises(SystemExit) as exc:
        experiment.main(argv)
    return exc.value.code


@pytest.fixture
def one_draw_per_task(monkeypatch):
    """Tasks of one draw each, so that these tests see each draw finish (a study's tasks hold
    up to MAX_DRAWS_PER_TASK draws; the results do not depend on it)."""
    monkeypatch.setattr(execution, "MAX_DRAWS_PER_TASK", 1)


def test_runs_csv_grows_as_draws_finish(tmp_path, monkeypatch, one_draw_per_task):
    out = tmp_path / "mc"
    lines_seen = []
    real = draw_runs.run_draws

    def watching(task):
        if (out / "runs.csv").exists():
            lines_seen.append(len((out / "runs.csv").read_text().splitlines()))
        return real(task)

    monkeypatch.setattr(execution, "run_draws", watching)
    assert _main(ARGS + ["--output", str(out)]) == 0
    # before draw k > 0 runs, the header and the 3 rows of each draw before it are there
    assert lines_seen == [0] + [1 + 3 * k for k in range(1, 5)]


def test_an_interrupted_study_resumes_to_the_same_files(tmp_path, monkeypatch, capsys,
                                                        one_draw_per_task):
    whole = tmp_path / "whole"
    assert _main(ARGS + ["--output", str(whole)]) == 0

    cut = tmp_path / "cut"
    real = draw_runs.run_draws
    calls = []

    def interrupted_at_the_third_draw(task):
        calls.append(task[1])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(execution, "run_draws", interrupted_at_the_third_draw)
    assert _main(ARGS + ["--output", str(cut)]) == 130
    assert "--resume" in capsys.readouterr().err
    assert not (cut / "report.md").exists()
    assert [r["draw"] for r in csv.DictReader(open(cut / "runs.csv"))] == ["0"] * 3 + ["1"] * 3
    # the file may also be cut mid-line (a kill while writing): that row's draw is run again
    with open(cut / "runs.csv", "a") as fh:
        fh.write("2,afoftsmc,0.01")

    ran = []
    monkeypatch.setattr(execution, "run_draws", lambda task: (ran.append(task[1]), real(task))[1])
    assert _main(["--monte-carlo", "--resume", str(cut), "--workers", "1"]) == 0
    assert ran == [(2,), (3,), (4,)]
    for name in OUTPUTS:
        assert (cut / name).read_bytes() == (whole / name).read_bytes(), name


@pytest.mark.parametrize("extra, message", [
    (["--seed", "3"], "drop --seed"),
    (["--draws", "0:2"], "drop --draws"),
])
def test_resume_takes_the_study_from_its_directory(tmp_path, extra, message, capsys):
    out = tmp_path / "mc"
    assert _main(ARGS + ["--output", str(out), "--draws", "0:1"]) == 0
    (out / "report.md").unlink()
    assert _main(["--monte-carlo", "--resume", str(out), *extra]) == 2
    assert message in capsys.readouterr().err


def test_resume_refuses_what_it_cannot_resume(tmp_path, capsys):
    assert _main(["--monte-carlo", "--resume", str(tmp_path / "none")]) == 2
    assert "no study.json" in capsys.readouterr().err
    done = tmp_path / "done"
    assert _main(ARGS + ["--output", str(done), "--draws", "0:1"]) == 0
    assert _main(["--monte-carlo", "--resume", str(done)]) == 2
    assert "complete" in capsys.readouterr().err
    assert _main(ARGS + ["--output", str(done)]) == 2
    assert "holds a study already" in capsys.readouterr().err


@pytest.mark.parametrize("draws", ["3", "3:3", "4:2", "0:6", "a:b", "-1:2"])
def test_bad_shards_exit_2(draws, tmp_path, capsys):
    assert _main(ARGS + ["--output", str(tmp_path / "x"), "--draws", draws]) == 2
    assert "--draws" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_shard_writes_only_its_draws(tmp_path):
    out = tmp_path / "shard"
    assert _main(ARGS + ["--output", str(out), "--draws", "2:4"]) == 0
    assert sorted({r["draw"] for r in csv.DictReader(open(out / "runs.csv"))}) == ["2", "3"]
    assert "draws 2–3 of 5" in (out / "report.md").read_text()


def test_rows_read_back_are_the_rows_written(tmp_path):
    rows = [{"draw": 0, "controller": "a", "rmse_hip": 0.1 + 0.2, "status": "ok", "reason": "",
             "steps": 3, "peak": math.inf, "wall": 1.5},
            {"draw": 0, "controller": "b", "rmse_hip": 1e-300, "status": "diverged",
             "reason": "position error 1.2 rad > 1 rad, \"quoted\"", "steps": 0, "peak": -0.0,
             "wall": 2.0}]
    log = RunsLog(tmp_path / "runs.csv", {})
    log.append(0, rows)
    log.close()
    back = read_finished(tmp_path / "runs.csv", ["a", "b"], range(0, 1))
    assert list(back) == [0]
    assert [{k: v for k, v in r.items() if k != "wall"} for r in back[0]] == \
        [{k: v for k, v in r.items() if k != "wall"} for r in rows]
    assert read_finished(tmp_path / "runs.csv", ["a", "b", "c"], range(0, 1)) == {}
