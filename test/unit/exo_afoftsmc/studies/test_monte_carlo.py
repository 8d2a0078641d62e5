"""Monte-Carlo robustness study: the measurement model, reproducible draws, accounting of every
run, the report's statistics against a direct computation, the command line, the variants
(LAW[+OPTION...]) and the timing of a law's reference behind a sensor delay."""
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from exo_afoftsmc.studies import experiment

from exo_afoftsmc.studies import monte_carlo as mc
from exo_afoftsmc.studies.closed_loop import run
from exo_afoftsmc.studies.scenario import load_scenario
from exo_afoftsmc.control.sensor import Sensor, SensorConfig, encoder_resolution
from exo_afoftsmc.base.errors import ExoError, ParameterError, SimulationError

SHORT = 0.3      # s: keeps every loop here at 300 steps
N = 4


@pytest.fixture(scope="module")
def study():
    return mc.Study(seed=7, n=N, duration=SHORT)


@pytest.fixture(scope="module")
def serial(study):
    return mc.run_study(study, workers=1, sweep=False, show_progress=False)


def _table(result):
    """Every run without its wall time: what must be reproducible."""
    return [{k: v for k, v in r.items() if k != "wall"} for r in result.rows]


# ---- the sensor between plant and law ------------------------------------------------------

def _loop(sensor=None, controller="afoftsmc", case="mismatch_offset", duration=0.1):
    gait, law, plant, steps = load_scenario(controller, case, duration=duration).build()
    return run(gait, law, plant, steps, sensor=sensor)


def test_ideal_sensor_gives_the_plain_loop_bit_for_bit():
    plain = _loop()
    ideal = _loop(Sensor(SensorConfig(), seed=3))
    for name in ("x", "x_d", "u", "u_applied", "signals"):
        np.testing.assert_array_equal(getattr(ideal, name), getattr(plain, name))


class Recorder:
    """A law stand-in that records what it is given."""

    name = "recorder"
    signal_groups = ("s",)

    def __init__(self):
        self.signals = np.zeros((1, 2))
        self.seen = []

    def step(self, x, ref):
        self.seen.append(np.array(x))
        return np.zeros(2)

    def reset(self):
        self.seen.clear()


def test_one_step_delay_shows_the_law_the_previous_state():
    gait, _, plant, _ = load_scenario("csmc", "nominal", duration=0.05).build()
    law = Recorder()
    result = run(gait, law, plant, 50, sensor=Sensor(SensorConfig(delay=1)))
    seen = np.array(law.seen)
    np.testing.assert_array_equal(seen[1:], result.x[:-1])   # y(k) = x(k − 1)
    np.testing.assert_array_equal(seen[0], result.x[0])      # the first reading fills the line


def test_delay_shifts_a_sequence_by_exactly_d_steps():
    xs = np.arange(40.0).reshape(10, 4)
    for d in (1, 3):
        s = Sensor(SensorConfig(delay=d))
        out = np.array([s.step(x) for x in xs])
        np.testing.assert_array_equal(out[d:], xs[:-d])
        np.testing.assert_array_equal(out[:d], np.repeat(xs[:1], d, axis=0))


def test_noise_and_quantisation():
    r = encoder_resolution(14)
    assert r == pytest.approx(2 * math.pi / 16384)
    x = np.array([0.123456, -0.654321, 1.5, -2.5])
    y = Sensor(SensorConfig(resolution=r)).step(x)
    np.testing.assert_allclose(y[:2] / r, np.round(y[:2] / r), atol=1e-9)
    assert np.all(np.abs(y[:2] - x[:2]) <= r / 2 + 1e-15)
    np.testing.assert_array_equal(y[2:], x[2:])             # velocities are not quantised
    noisy = Sensor(SensorConfig(position_noise=1e-3, velocity_noise=0.1), seed=5)
    samples = np.array([noisy.step(np.zeros(4)) for _ in range(4000)])
    np.testing.assert_allclose(samples.std(axis=0), [1e-3, 1e-3, 0.1, 0.1], rtol=0.06)
    again = Sensor(SensorConfig(position_noise=1e-3, velocity_noise=0.1), seed=5)
    np.testing.assert_array_equal(again.step(np.zeros(4)), samples[0])   # same seed, same stream


@pytest.mark.parametrize("kwargs", [{"position_noise": -1.0}, {"resolution": math.nan},
                                    {"delay": -1}, {"delay": 0.5}, {"delay": True}])
def test_sensor_config_refuses_bad_values(kwargs):
    with pytest.raises(ParameterError):
        SensorConfig(**kwargs)


def test_closed_loop_without_a_sensor_is_unchanged():
    """The default argument keeps run() as it was: the law sees the true state itself."""
    gait, _, plant, _ = load_scenario("csmc", "nominal", duration=0.02).build()
    law = Recorder()
    result = run(gait, law, plant, 20)
    np.testing.assert_array_equal(np.array(law.seen), result.x)


# ---- draws ---------------------------------------------------------------------------------

def test_draws_depend_only_on_seed_and_index():
    a = mc.draw_parameters(3, 5)
    assert mc.draw_parameters(3, 5) == a
    assert mc.draw_parameters(3, 6) != a and mc.draw_parameters(4, 5) != a
    p = a["plant"]
    assert all(0.8 <= p[k] <= 1.2 for k in ("mass_scale", "inertia_scale", "com_scale"))
    assert 1.0 <= p["disturbance_omega"] <= 1000.0 and p["disturbance"] == "sin_t"
    assert all(abs(o) <= 0.05 for o in p["initial_offset"])
    r = a["reference"]
    assert 0.7 <= r["gait.cadence_scale"] <= 1.3 and 0.5 <= r["gait.rom_scale"] <= 1.0
    assert a["sensor"]["delay"] in (0, 1) and 13 <= a["sensor"]["encoder_bits"] <= 17


def test_draws_cover_the_ranges_and_both_gait_sources():
    draws = [mc.draw_parameters(11, i) for i in range(200)]
    sources = {d["reference"]["gait.source"] for d in draws}
    assert sources == {"builtin", str(mc.MOT_TRIAL)}
    delays = [d["sensor"]["delay"] for d in draws]
    assert 60 < sum(delays) < 140
    omegas = np.log10([d["plant"]["disturbance_omega"] for d in draws])
    assert omegas.min() < 0.3 and omegas.max() > 2.7


def test_fixed_values_apply_over_the_draw():
    st = mc.Study(seed=1, n=2, duration=SHORT,
                  fixed={"sensor": {"delay": 0}, "plant": {"mass_scale": 1.0}})
    for i in range(2):
        d = st.draw(i)
        assert d["sensor"]["delay"] == 0 and d["plant"]["mass_scale"] == 1.0


# ---- determinism and accounting ------------------------------------------------------------

def test_same_seed_same_table_and_independent_of_worker_count(study, serial):
    again = mc.run_study(study, workers=1, sweep=False, show_progress=False)
    assert _table(again) == _table(serial)
    parallel = mc.run_study(study, workers=2, sweep=False, show_progress=False)
    assert _table(parallel) == _table(serial)
    assert parallel.draws == serial.draws
    other = mc.run_study(mc.Study(seed=8, n=N, duration=SHORT), workers=1, sweep=False,
                         show_progress=False)
    assert _table(other) != _table(serial)


def test_every_draw_is_accounted_for(serial):
    rows = serial.rows
    assert len(rows) == N * len(mc.CONTROLLERS)
    assert {(r["draw"], r["controller"]) for r in rows} == \
        {(i, c) for i in range(N) for c in mc.CONTROLLERS}
    counts = serial.counts
    assert sum(sum(c.values()) for c in counts.values()) == N * len(mc.CONTROLLERS)
    for c in mc.CONTROLLERS:
        assert sum(counts[c].values()) == N
    for r in rows:
        assert r["status"] in mc.STATUSES
        saturated = r["saturated_steps_hip"] + r["saturated_steps_knee"] > 0
        assert r["status"] == "diverged" or (r["status"] == "saturated") == saturated


def test_divergent_and_saturating_runs_are_classified_not_dropped():
    base = {"plant": {"torque_limit": [5.0, 5.0], "initial_offset": [0.05, 0.05]}}
    assert mc.run_one("afoftsmc", base, 0.05)["status"] == "saturated"
    # a 2 N·m actuator cannot hold the leg up against gravity: it falls to a hard stop
    weak = {"plant": {"torque_limit": [2.0, 2.0]}}
    row = mc.run_one("csmc", weak, 1.5)
    assert row["status"] == "diverged" and row["reason"]
    rows = [{"draw": 0, "controller": "afoftsmc", "status": "diverged", **mc._inf_metrics()},
            {"draw": 0, "controller": "csmc", "status": "ok",
             **{k: 0.01 for k in mc._inf_metrics()}}]
    assert mc.win_rates(rows, controllers=("afoftsmc", "csmc"))[("hip", "csmc", "afoftsmc")] == 1.0
    s = mc.summarize(rows, controllers=("afoftsmc", "csmc"), metrics=("rmse",))
    assert s[0]["n"] == 1 and s[0]["median"] == math.inf


# ---- statistics against a direct computation -----------------------------------------------

def test_quantile_matches_numpy_and_handles_divergence():
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 200):
        x = rng.lognormal(size=n)
        assert mc.quantile(x, 0.5) == pytest.approx(np.median(x), rel=1e-12)
        assert mc.quantile(x, 0.95) == pytest.approx(np.percentile(x, 95), rel=1e-12)
    assert mc.quantile([1.0, 2.0, math.inf], 0.5) == 2.0
    assert mc.quantile([1.0, 2.0, math.nan], 0.95) == math.inf


def test_report_numbers_against_a_direct_computation(serial, study):
    """Rerun each draw by hand (load_scenario + closed_loop.run + Sensor) and recompute the
    medians, p95 and win rates the study reports."""
    direct = {c: [] for c in mc.CONTROLLERS}
    for i in range(N):
        params = study.draw(i)
        for c in mc.CONTROLLERS:
            sc = load_scenario(c, "nominal", duration=SHORT,
                               overrides={p: params[p] for p in ("plant", "reference")})
            gait, law, plant, steps = sc.build()
            sensor = Sensor(mc.sensor_config(params["sensor"]),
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
    for c in mc.CONTROLLERS:
        for j, joint in enumerate(mc.JOINTS):
            for metric in mc.REPORT_METRICS:
                values = np.array([d[metric][j] for d in direct[c]])
                s = summary[(c, joint, metric)]
                assert s["n"] == N
                assert s["median"] == pytest.approx(np.median(values), rel=1e-9)
                assert s["p95"] == pytest.approx(np.percentile(values, 95), rel=1e-9)
    wins = serial.wins
    for j, joint in enumerate(mc.JOINTS):
        for a in mc.CONTROLLERS:
            for b in mc.CONTROLLERS:
                if a != b:
                    expected = np.mean([direct[a][i]["rmse"][j] < direct[b][i]["rmse"][j]
                                        for i in range(N)])
                    assert wins[(joint, a, b)] == pytest.approx(expected)


def test_outputs_are_written_and_agree(serial, tmp_path):
    path = mc.write_outputs(serial, tmp_path, "exo_experiment --monte-carlo 4 --seed 7",
                            figures=False)
    text = path.read_text()
    assert "## Accounting" in text and "## Pairwise win rate" in text
    with open(tmp_path / "runs.csv") as fh:
        runs = list(csv.DictReader(fh))
    assert len(runs) == N * len(mc.CONTROLLERS)
    with open(tmp_path / "summary.csv") as fh:
        summary = list(csv.DictReader(fh))
    hip = next(s for s in summary if s["controller"] == "csmc" and s["joint"] == "hip"
               and s["metric"] == "rmse")
    values = [float(r["rmse_hip"]) for r in runs if r["controller"] == "csmc"]
    assert float(hip["median"]) == pytest.approx(np.median(values), rel=1e-12)
    with open(tmp_path / "draws.csv") as fh:
        assert len(list(csv.DictReader(fh))) == N


def test_sweep_points_cover_every_parameter_and_case():
    points = mc.sweep_points()
    keys = {p.parameter for p in points if p.parameter}
    assert keys == set(mc.SWEEP)
    for key, (_, values, paper, _) in mc.SWEEP.items():
        assert paper in values
        assert len([p for p in points if p.parameter == key]) == len(values) * 3
    row = mc.run_sweep_point((mc.SweepPoint("L", 10, "nominal"), 0.02, {}))
    assert row["parameter"] == "L" and row["case"] == "nominal" and row["status"] in mc.STATUSES


# ---- command line --------------------------------------------------------------------------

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


def test_progress_bar_only_on_request(capsys):
    import io
    buf = io.StringIO()
    p = mc.Progress(3, "draws", buf, enabled=True)
    for i in range(1, 4):
        p._last = -1.0
        p.update(i)
    assert "3/3" in buf.getvalue() and buf.getvalue().endswith("\n")
    quiet = io.StringIO()
    mc.Progress(3, "draws", quiet).update(3)          # a StringIO is not a terminal
    assert quiet.getvalue() == ""


def test_a_plant_that_blows_up_is_a_diverged_run(monkeypatch):
    """The plant's SimulationError (a state that left the floats) makes the run diverged, with
    infinite metrics, not an aborted study."""
    def explode(*args, **kwargs):
        raise SimulationError("simulation diverged at step 7 (state [nan, nan, nan, nan])")
    monkeypatch.setattr(mc, "run", explode)
    row = mc.run_one("csmc", {}, 0.01)
    assert row["status"] == "diverged" and "diverged at step 7" in row["reason"]
    assert row["rmse_hip"] == math.inf and row["chattering_knee"] == math.inf


@pytest.mark.parametrize("error", [ValueError("bad shape"), ParameterError("x", "> 0", -1),
                                   ZeroDivisionError("division by zero"), KeyError("q")],
                         ids=["ValueError", "ParameterError", "ZeroDivisionError", "KeyError"])
def test_any_other_error_stops_the_study_instead_of_counting_as_divergence(monkeypatch, error):
    """A coding or set-up error inside the loop is not a result: it propagates."""
    def broken(*args, **kwargs):
        raise error
    monkeypatch.setattr(mc, "run", broken)
    with pytest.raises(type(error)):
        mc.run_one("csmc", {}, 0.01)


def test_a_real_divergence_is_counted_through_the_simulation_error():
    """Gains that make the law run away with no torque limit (the plant's SimulationError, or a
    non-finite state): diverged, the others fine, with the real loop."""
    wild = {"controller": {"afoftsmc.delta": 1e9, "afoftsmc.epsilon": 1.0e-6},
            "plant": {"torque_limit": [math.inf, math.inf]}}
    row = mc.run_one("afoftsmc", wild, 0.2)
    assert row["status"] == "diverged", row["reason"]
    assert "diverged" in row["reason"] or "non-finite" in row["reason"] or "hard stop" in row["reason"]


# ---- variants: LAW[+OPTION...] -------------------------------------------------------------

GOLDEN = Path(__file__).parent / "data" / "monte_carlo_default_seed1.json"
NO_LIMIT = {"torque_limit": [math.inf, math.inf]}


def test_the_default_study_is_the_one_before_variants():
    """Rows and draws of monte_carlo.py as it was before --variants (commit 0acd8c6), run on
    the laws and loop of commit 8738a15 (the loop samples the reference at the measurement's
    time since a95db28): seed 1, 3 draws of 0.3 s, as drawn and with delay 1 / no actuator
    limit. The default study and an explicit `--variants afoftsmc csmc ftsmc` reproduce them
    exactly; a change of the laws, the plant or the loop shows here too."""
    golden = json.loads(GOLDEN.read_text())
    assert mc.Study(seed=1, n=1).controllers == ("afoftsmc", "csmc", "ftsmc") == mc.CONTROLLERS
    for name, case in golden.items():
        for controllers in (mc.CONTROLLERS, mc.parse_variants(["afoftsmc", "csmc", "ftsmc"])):
            st = mc.Study(seed=1, n=3, duration=0.3, fixed=case["fixed"], controllers=controllers)
            res = mc.run_study(st, workers=1, sweep=False, show_progress=False)
            assert _table(res) == case["rows"], name
            assert res.draws == case["draws"], name


def test_variant_names_parse_into_law_and_options():
    v = mc.parse_variant("afoftsmc+predict+dob")
    assert (v.name, v.law, v.options) == ("afoftsmc+predict+dob", "afoftsmc", ("predict", "dob"))
    assert v.parameters == ("delay_compensation", "delay_steps", "disturbance_observer")
    assert mc.parse_variant("csmc") == mc.Variant("csmc", "csmc", ())
    draw = {"sensor": {"delay": 2}, "plant": {"torque_limit": [120.0, 80.0]}}
    assert v.overrides(draw) == {"delay_compensation": "predict", "delay_steps": 2,
                                 "disturbance_observer": "dob"}
    # +predict follows the draw's delay and is off without one; +predict1 is fixed
    assert mc.parse_variant("ftsmc+predict").overrides({"sensor": {"delay": 0}}) == {}
    assert mc.parse_variant("ftsmc+predict1").overrides({"sensor": {"delay": 0}}) == \
        {"delay_compensation": "predict", "delay_steps": 1}
    assert mc.parse_variant("csmc+limit").overrides(draw) == {"torque_limit": [120.0, 80.0]}
    assert mc.parse_variant("csmc+limit").overrides({}) == {"torque_limit": [math.inf, math.inf]}
    # every option of the one table has overrides and a description
    for option, (values, laws, text) in mc.VARIANT_OPTIONS.items():
        assert values and text and set(laws) <= set(mc.CONTROLLERS), option


@pytest.mark.parametrize("names, expected", [
    (["afoftsmc+foo", "bar", "csmc"], ["afoftsmc+foo", "+foo", "bar: no law 'bar'", "2 names"]),
    (["csmc+eps"], ["csmc+eps: +eps applies to afoftsmc only"]),
    (["afoftsmc+predict+predict1"], ["+predict and +predict1 both set delay_steps"]),
    (["afoftsmc+predict+predict"], ["an option given twice"]),
    (["afoftsmc+"], ["'+' with nothing after it"]),
    (["csmc", "csmc"], ["given twice: csmc"]),
    ([], ["at least one"]),
])
def test_bad_variant_names_are_refused_each_named(names, expected):
    with pytest.raises(mc.UsageError) as exc:
        mc.parse_variants(names)
    for text in expected:
        assert text in str(exc.value)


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


def _rows(study):
    res = mc.run_study(study, workers=1, sweep=False, show_progress=False)
    return {(r["draw"], r["controller"]): r for r in _table(res)}


def _metrics(row):
    return {k: v for k, v in row.items() if k != "controller"}


def test_a_variant_runs_with_its_overrides_and_follows_the_study_delay():
    """With one period of delay afoftsmc+predict is another run than afoftsmc (the paper law
    diverges or is far worse); without delay +predict is off and the rows are the law's."""
    names = ("afoftsmc", "afoftsmc+predict", "afoftsmc+predict1")
    delayed = _rows(mc.Study(seed=1, n=2, duration=SHORT, controllers=names,
                             fixed={"sensor": {"delay": 1}, "plant": NO_LIMIT}))
    undelayed = _rows(mc.Study(seed=1, n=2, duration=SHORT, controllers=names,
                               fixed={"sensor": {"delay": 0}, "plant": NO_LIMIT}))
    for i in range(2):
        plain, comp = delayed[(i, "afoftsmc")], delayed[(i, "afoftsmc+predict")]
        assert _metrics(comp) != _metrics(plain)
        assert comp["status"] == "ok" and comp["rmse_late_knee"] < plain["rmse_late_knee"]
        # at delay 1, +predict and +predict1 are the same parameters
        assert _metrics(delayed[(i, "afoftsmc+predict1")]) == _metrics(comp)
        assert _metrics(undelayed[(i, "afoftsmc+predict")]) == _metrics(undelayed[(i, "afoftsmc")])
        # ... while a prediction without delay would have changed the run
        assert _metrics(undelayed[(i, "afoftsmc+predict1")]) != _metrics(undelayed[(i, "afoftsmc")])


def test_the_variant_overrides_reach_the_scenario(monkeypatch):
    seen = []
    real = mc.load_scenario

    def spy(controller, case, **kwargs):
        seen.append((controller, dict(kwargs["overrides"]["controller"])))
        return real(controller, case, **kwargs)

    monkeypatch.setattr(mc, "load_scenario", spy)
    st = mc.Study(seed=2, n=1, duration=0.01, controllers=("csmc", "ftsmc+predict+limit"),
                  fixed={"sensor": {"delay": 2}, "controller": {"csmc.q_c": 60.0}})
    mc.run_draw((st, 0))
    limit = st.draw(0)["plant"]["torque_limit"]
    assert seen == [("csmc", {"csmc.q_c": 60.0}),
                    ("ftsmc", {"csmc.q_c": 60.0, "delay_compensation": "predict",
                               "delay_steps": 2, "torque_limit": limit})]


class LeadRecorder(Recorder):
    """A delay-compensated law stand-in: records the time of the reference it is given."""

    def __init__(self, lead):
        super().__init__()
        self.lead_time = lead
        self.times = []

    def step(self, x, ref):
        self.times.append(ref.t)
        return super().step(x, ref)


@pytest.mark.parametrize("sensor_delay, lead_steps", [(0, 1), (1, 1), (2, 2), (2, 1), (1, 0)])
def test_every_law_gets_the_reference_at_the_measurement_time_plus_its_lead(sensor_delay,
                                                                           lead_steps):
    """What the study's +predict relies on: behind a sensor delay d the loop gives the law the
    reference at t(k − d) + lead (the node's state stamp + lead), t(0) + lead while the sensor
    still repeats its first reading; with delay_steps = d that is the reference at t(k)."""
    gait, _, plant, _ = load_scenario("csmc", "nominal", duration=0.02).build()
    dt = plant.config.dt
    law = LeadRecorder(lead_steps * dt)
    run(gait, law, plant, 20, sensor=Sensor(SensorConfig(delay=sensor_delay)))
    k = np.arange(20)
    np.testing.assert_allclose(law.times, (np.maximum(k - sensor_delay, 0) + lead_steps) * dt,
                               atol=1e-12)


def test_a_prediction_over_the_sensor_delay_restores_the_undelayed_tracking():
    """AFOFTSMC+predict behind a one-period sensor delay on the nominal plant tracks as well as
    the law without delay (late RMSE within 20 %), where the paper law with the same delay
    does not (its late RMSE is over 3x larger, or it diverges)."""
    def late(delay, compensation):
        sc = load_scenario("afoftsmc", "nominal", duration=1.0, overrides={"controller": {
            "delay_compensation": compensation, "delay_steps": max(delay, 1)}})
        gait, law, plant, steps = sc.build()
        with np.errstate(all="ignore"):
            try:
                r = run(gait, law, plant, steps, sensor=Sensor(SensorConfig(delay=delay)))
            except (ExoError, ValueError, ArithmeticError):    # a diverging plant
                return np.array([math.inf, math.inf])
        e = mc.late_rmse(r.e)
        return np.where(np.isfinite(e), e, math.inf)
    undelayed, predicted, plain = late(0, "none"), late(1, "predict"), late(1, "none")
    assert np.all(predicted < 1.2 * undelayed), (predicted, undelayed)
    assert np.all(plain > 3 * predicted), (plain, predicted)


def test_variant_studies_are_reproducible_and_worker_independent():
    st = mc.Study(seed=5, n=3, duration=SHORT, fixed={"sensor": {"delay": 1}},
                  controllers=("csmc+predict", "afoftsmc+predict", "afoftsmc"))
    one = mc.run_study(st, workers=1, sweep=False, show_progress=False)
    assert _table(mc.run_study(st, workers=2, sweep=False, show_progress=False)) == _table(one)
    assert _table(mc.run_study(st, workers=1, sweep=False, show_progress=False)) == _table(one)
    assert [r["controller"] for r in one.rows] == list(st.controllers) * 3


def test_glance_table_and_variant_outputs(tmp_path):
    st = mc.Study(seed=3, n=3, duration=SHORT, controllers=("afoftsmc+predict", "csmc"))
    res = mc.run_study(st, workers=1, sweep=False, show_progress=False)
    lines = {g["controller"]: g for g in mc.glance_rows(res.rows, st.controllers)}
    for c in st.controllers:
        assert sum(lines[c][s] for s in mc.STATUSES) == 3
        for joint in mc.JOINTS:
            x = mc.column(res.rows, c, f"rmse_late_{joint}")
            assert lines[c][f"median_rmse_late_{joint}"] == pytest.approx(np.median(x))
            torque = f"median_rms_torque_{joint}"
            assert lines[c][f"rms_torque_{joint}_vs_csmc"] == pytest.approx(
                lines[c][torque] / lines["csmc"][torque])
        assert lines["csmc"][f"rmse_late_{joint}_vs_csmc"] == 1.0
    report = mc.write_outputs(res, tmp_path, "exo_experiment ...", figures=False).read_text()
    assert "## Controllers (--variants)" in report and "`delay_compensation: predict`" in report
    assert "Every draw runs all 2 controllers" in report and "× CSMC hip" in report
    with open(tmp_path / "variants.csv") as fh:
        assert [r["controller"] for r in csv.DictReader(fh)] == list(st.controllers)


def test_figures_leave_the_callers_matplotlib_state_alone(serial, tmp_path):
    """No pyplot in the library: the caller's backend and figure list are untouched."""
    import matplotlib
    import matplotlib.pyplot as plt

    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        mc.boxplot_figure(serial.rows, tmp_path / "box.png")
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == []
    finally:
        matplotlib.use(before)
    assert (tmp_path / "box.png").read_bytes()[:4] == b"\x89PNG"
