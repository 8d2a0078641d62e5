"""The Monte-Carlo command line through exo_experiment: bad arguments and variants exit 2 with
a message and write nothing, a good one writes the report."""
import csv

import pytest

from exo_afoftsmc.studies import experiment


@pytest.mark.parametrize("argv, message", [
    (["--monte-carlo", "0", "--seed", "1"], "N >= 1"),
    (["--monte-carlo", "3"], "--seed"),
    (["--monte-carlo", "x", "--seed", "1"], "invalid int"),
    (["--monte-carlo", "3", "--seed", "-1"], "--seed must be >= 0"),
    (["--monte-carlo", "3", "--seed", "1", "--workers", "0"], "--workers"),
    (["--monte-carlo", "3", "--seed", "1", "--duration", "-2"], "--duration"),
    (["--monte-carlo", "3", "--seed", "1", "--case", "nominal"], "unrecognized"),
    (["--monte-carlo", "3", "--seed", "1", "-p", "plant:no_such=1"], "no_such"),
    (["--monte-carlo", "3", "--seed", "1", "-p", "sensor:delay=0.5"], "whole number"),
    (["--monte-carlo", "3", "--seed", "1", "-p", "sensor:gain=1"], "sensor:NAME"),
    (["--monte-carlo", "3", "--seed", "1", "-p", "robot:x=1"], "unknown part"),
    (["--monte-carlo", "3", "--seed", "1", "-p", "controller:controller_type=csmc"], "every controller"),
    (["--monte-carlo", "3", "--seed", "1", "--gait", "/no/such.mot"], "no such file"),
])
def test_bad_arguments_exit_2_with_a_message(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        experiment.main(argv + ["--output", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "exo_experiment --monte-carlo" in err
    assert not (tmp_path / "out").exists()


def test_cli_dispatches_to_the_offline_study(tmp_path, capsys):
    out = tmp_path / "mc"
    with pytest.raises(SystemExit) as exc:
        experiment.main(["--monte", "2", "--seed", "3", "--duration", "0.05", "--workers", "1",
                         "--no-sweep", "--no-figures", "--output", str(out),
                         "-p", "sensor:delay=0"])
    assert exc.value.code == 0
    assert (out / "report.md").is_file() and (out / "runs.csv").is_file()
    assert "sensor:delay=0" in (out / "report.md").read_text()
    with open(out / "draws.csv") as fh:
        assert {r["sensor.delay"] for r in csv.DictReader(fh)} == {"0"}
    assert "afoftsmc" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:            # the same directory twice: refused
        experiment.main(["--monte-carlo", "2", "--seed", "3", "--output", str(out)])
    assert exc.value.code == 2


@pytest.mark.parametrize("argv, message", [
    (["--variants", "afoftsmc", "afoftsmc+nope"], "afoftsmc+nope: unknown option +nope"),
    (["--variants", "afoftsmc+predict", "-p", "controller:delay_steps=2"],
     "sets delay_steps, which -p controller: fixes too"),
])
def test_bad_variants_on_the_command_line_exit_2(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        experiment.main(["--monte-carlo", "2", "--seed", "1", "--output", str(tmp_path / "o"),
                         *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
