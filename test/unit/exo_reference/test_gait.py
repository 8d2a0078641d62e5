"""Unit tests of exo_reference.gait: fit quality, periodicity, derivatives, scaling, the period
estimate, the range of motion, errors."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.base.signals import RefSample
from exo_reference.gait import GaitConfig, GaitReference

DATA = Path(__file__).resolve().parents[3] / "exo_reference" / "data"
CSV_RIGHT = DATA / "subject01_walk1_right.csv"
MOT = DATA / "subject01_walk1_ik.mot"
HEEL_STRIKE = 0.6183
PERIOD = 1.2289
DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def gait() -> GaitReference:
    return GaitReference()


@pytest.fixture(scope="module")
def raw_right() -> np.ndarray:
    return np.loadtxt(CSV_RIGHT, delimiter=",", skiprows=1)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _synthetic_rows(period: float, rate: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration, 1.0 / rate)
    w = 2.0 * math.pi / period
    hip = 0.35 * np.cos(w * t) + 0.05 * np.sin(2 * w * t) + 0.02
    knee = 0.5 + 0.4 * np.cos(w * t - 2.0) + 0.15 * np.cos(2 * w * t + 0.3)
    return t, np.column_stack((hip, knee))


def _cycle_mismatch(raw: np.ndarray, period: float) -> float:
    """RMS difference [rad] between the recorded angles one ``period`` apart, over the first
    fitted cycle: how well the record repeats with that period."""
    t, angles = raw[:, 0], raw[:, 1:]
    tau = np.linspace(HEEL_STRIKE, HEEL_STRIKE + period, 200)
    now = np.column_stack([np.interp(tau, t, angles[:, j]) for j in range(2)])
    later = np.column_stack([np.interp(tau + period, t, angles[:, j]) for j in range(2)])
    return float(np.sqrt(np.mean((later - now) ** 2)))


def test_builtin_period_is_where_the_record_repeats(gait: GaitReference, raw_right: np.ndarray) -> None:
    """The builtin period is a property of the data: the recorded cycle repeats best with it
    (within the data's 60 Hz sampling), and worse 3 samples either side."""
    assert gait.period == gait.source_period
    assert gait.fit_window[0] == pytest.approx(HEEL_STRIKE, abs=1e-12)
    candidates = np.arange(1.10, 1.36, 0.002)
    best = candidates[np.argmin([_cycle_mismatch(raw_right, p) for p in candidates])]
    assert gait.period == pytest.approx(best, abs=1.0 / 60.0)
    here = _cycle_mismatch(raw_right, gait.period)
    assert here < 2.0 * DEG
    assert here < _cycle_mismatch(raw_right, gait.period - 3 / 60.0)
    assert here < _cycle_mismatch(raw_right, gait.period + 3 / 60.0)


def test_periodic_to_1e12(gait: GaitReference) -> None:
    t = np.random.default_rng(1).uniform(-5.0, 50.0, 500)
    q0, dq0, ddq0 = gait.evaluate(t)
    for k in (1, 3):
        q1, dq1, ddq1 = gait.evaluate(t + k * PERIOD)
        np.testing.assert_allclose(q1, q0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dq1, dq0, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ddq1, ddq0, rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    "config",
    [GaitConfig(), GaitConfig(cadence_scale=1.3, rom_scale=0.7, phase=0.4, ramp_time=1.0)],
    ids=["plain", "scaled_ramped"],
)
def test_derivatives_match_central_differences(config: GaitConfig) -> None:
    ref = GaitReference(config)
    t = np.linspace(0.01, 4.0, 397)
    h = 1e-6
    q_plus, dq_plus, _ = ref.evaluate(t + h)
    q_minus, dq_minus, _ = ref.evaluate(t - h)
    _, dq, ddq = ref.evaluate(t)
    np.testing.assert_allclose(dq, (q_plus - q_minus) / (2 * h), rtol=0, atol=1e-6)
    np.testing.assert_allclose(ddq, (dq_plus - dq_minus) / (2 * h), rtol=0, atol=1e-4)
    assert np.abs(dq).max() > 1.0


def test_fit_residual_against_raw_csv(gait: GaitReference, raw_right: np.ndarray) -> None:
    t, angles = raw_right[:, 0], raw_right[:, 1:]
    inside = (t >= HEEL_STRIKE) & (t <= HEEL_STRIKE + 2 * PERIOD)
    assert inside.sum() == 147
    q, _, _ = gait.evaluate(t[inside] - HEEL_STRIKE)
    residual = q - angles[inside]
    rms = np.sqrt(np.mean(residual**2, axis=0))
    # measured 0.344 deg (hip), 0.506 deg (knee) rms; max 0.99 / 2.05 deg: stride-to-stride variation
    assert rms[0] < 0.45 * DEG
    assert rms[1] < 0.65 * DEG
    assert np.abs(residual[:, 0]).max() < 1.5 * DEG
    assert np.abs(residual[:, 1]).max() < 3.0 * DEG
    np.testing.assert_allclose(gait.fit_rms, rms, rtol=1e-9)


def test_more_harmonics_fit_better_up_to_the_nyquist_limit() -> None:
    rms = {h: GaitReference(GaitConfig(harmonics=h)).fit_rms for h in (1, 4, 10, 36)}
    assert np.all(rms[1] > 3 * rms[10])
    assert np.all(rms[4] >= rms[10]) and np.all(rms[10] >= rms[36])
    nyquist = math.ceil(60.0 * PERIOD / 2.0) - 1
    with pytest.raises(ParameterError, match="harmonics") as info:
        GaitReference(GaitConfig(harmonics=nyquist + 1))
    assert info.value.name == "harmonics"
    assert str(nyquist) in str(info.value)


def test_ranges_follow_the_recorded_cycles(gait: GaitReference, raw_right: np.ndarray) -> None:
    """The fitted cycle spans what the two recorded cycles span, to within their
    stride-to-stride variation (the fit averages the two)."""
    q, _, _ = gait.evaluate(np.linspace(0.0, PERIOD, 5001))
    t, angles = raw_right[:, 0], raw_right[:, 1:]
    inside = (t >= HEEL_STRIKE) & (t <= HEEL_STRIKE + 2 * PERIOD)
    np.testing.assert_allclose(q.min(axis=0), angles[inside].min(axis=0), atol=1.5 * DEG)
    np.testing.assert_allclose(q.max(axis=0), angles[inside].max(axis=0), atol=1.5 * DEG)


def test_phase_zero_is_right_heel_strike(gait: GaitReference, raw_right: np.ndarray) -> None:
    t, angles = raw_right[:, 0], raw_right[:, 1:]
    hip_at_hs = np.interp(HEEL_STRIKE, t, angles[:, 0])
    assert gait.sample(0.0).q[0] == pytest.approx(hip_at_hs, abs=1.0 * DEG)
    assert gait.sample(0.0).q[0] > 15 * DEG


def test_phase_offsets_the_cycle(gait: GaitReference) -> None:
    shifted = GaitReference(GaitConfig(phase=0.25))
    t = np.linspace(0.0, 3.0, 101)
    for a, b in zip(shifted.evaluate(t), gait.evaluate(t + 0.25 * PERIOD)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_cadence_scaling(gait: GaitReference) -> None:
    c = 1.25
    fast = GaitReference(GaitConfig(cadence_scale=c))
    assert fast.period == pytest.approx(PERIOD / c, rel=1e-12)
    t = np.linspace(0.0, 3.0, 301)
    q_f, dq_f, ddq_f = fast.evaluate(t)
    q_s, dq_s, ddq_s = gait.evaluate(c * t)
    np.testing.assert_allclose(q_f, q_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dq_f, c * dq_s, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ddq_f, c * c * ddq_s, rtol=0, atol=1e-8)


def test_rom_scaling_about_cycle_mean(gait: GaitReference) -> None:
    r = 0.6
    small = GaitReference(GaitConfig(rom_scale=r))
    grid = np.arange(4096) * (PERIOD / 4096)
    q, dq, ddq = gait.evaluate(grid)
    mean = q.mean(axis=0)
    q_r, dq_r, ddq_r = small.evaluate(grid)
    np.testing.assert_allclose(q_r, mean + r * (q - mean), rtol=0, atol=1e-12)
    np.testing.assert_allclose(dq_r, r * dq, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ddq_r, r * ddq, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.ptp(q_r, axis=0), r * np.ptp(q, axis=0), rtol=1e-12)


def test_ramp_in(gait: GaitReference) -> None:
    ramp = 1.5
    ramped = GaitReference(GaitConfig(ramp_time=ramp))
    for t in (-0.3, 0.0):
        s = ramped.sample(t)
        assert np.all(s.q == 0.0) and np.all(s.dq == 0.0) and np.all(s.ddq == 0.0)
    t = np.linspace(ramp, ramp + 3.0, 200)
    for a, b in zip(ramped.evaluate(t), gait.evaluate(t)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)
    mid = np.array([0.3, 0.75, 1.2])
    u = mid / ramp
    smooth = 10 * u**3 - 15 * u**4 + 6 * u**5
    np.testing.assert_allclose(ramped.evaluate(mid)[0], smooth[:, None] * gait.evaluate(mid)[0], atol=1e-14)
    early = ramped.sample(1e-3)
    assert np.abs(early.q).max() < 1e-7 and np.abs(early.dq).max() < 1e-4


def test_sample_agrees_with_evaluate_and_next_step() -> None:
    ref = GaitReference(GaitConfig(ramp_time=0.8, dt=0.002, cadence_scale=0.9))
    for t in (0.0, 0.4, 0.7989, 0.8, 2.5):
        s = ref.sample(t)
        assert isinstance(s, RefSample) and s.t == t
        q, dq, ddq = ref.evaluate(np.array([t]))
        np.testing.assert_allclose(np.concatenate((s.q, s.dq, s.ddq)), np.concatenate((q[0], dq[0], ddq[0])), atol=1e-14)
        nxt = ref.sample(t + 0.002)
        np.testing.assert_allclose(s.x_d_next, nxt.x_d, rtol=0, atol=1e-14)
        assert s.x_d.shape == (4,)
        np.testing.assert_array_equal(s.x_d, np.concatenate((s.q, s.dq)))


def test_mot_period_is_estimated() -> None:
    ref = GaitReference(GaitConfig(source=str(MOT)))
    assert 1.20 < ref.source_period < 1.25
    assert ref.n_cycles == 2
    assert np.all(ref.fit_rms < 1.0 * DEG)


def test_period_estimate_on_synthetic_file(tmp_path: Path) -> None:
    t, q = _synthetic_rows(period=1.1, rate=100.0, duration=4.3)
    lines = ["time,hip_flexion_rad,knee_flexion_rad"] + [f"{a:.5f},{b:.10f},{c:.10f}" for a, b, c in zip(t, *q.T)]
    path = _write(tmp_path / "synthetic.csv", "\n".join(lines) + "\n")
    ref = GaitReference(GaitConfig(source=str(path), harmonics=4))
    assert ref.source_period == pytest.approx(1.1, abs=1e-3)
    assert ref.n_cycles == 3
    assert np.all(ref.fit_rms < 1e-3)
    given = GaitReference(GaitConfig(source=str(path), period=1.1, harmonics=4))
    assert np.all(given.fit_rms < 1e-8)
    np.testing.assert_allclose(given.evaluate(t)[0], q, atol=1e-8)


def test_record_shorter_than_a_period(tmp_path: Path) -> None:
    t, q = _synthetic_rows(period=1.1, rate=100.0, duration=0.8)
    lines = ["time,hip_flexion_rad,knee_flexion_rad"] + [f"{a:.5f},{b:.10f},{c:.10f}" for a, b, c in zip(t, *q.T)]
    path = _write(tmp_path / "short.csv", "\n".join(lines) + "\n")
    with pytest.raises(InputError, match="period"):
        GaitReference(GaitConfig(source=str(path)))
    with pytest.raises(InputError, match="less than one period"):
        GaitReference(GaitConfig(source=str(path), period=1.1, harmonics=3))


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("harmonics", 0),
        ("harmonics", 2.5),
        ("cadence_scale", 0.0),
        ("cadence_scale", -1.2),
        ("rom_scale", 0.0),
        ("rom_scale", -0.5),
        ("ramp_time", -0.1),
        ("phase", 1.0),
        ("phase", -0.1),
        ("dt", 0.0),
        ("dt", -0.001),
        ("period", 0.0),
        ("angle_unit", "grad"),
        ("source", ""),
        ("hip_column", ""),
        ("cadence_scale", float("nan")),
    ],
)
def test_bad_config_values(name: str, value: object) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        GaitConfig(**{name: value})
    assert info.value.name == name


def test_non_finite_time_is_rejected(gait: GaitReference) -> None:
    with pytest.raises(ParameterError, match="'t'"):
        gait.sample(float("nan"))
    with pytest.raises(ParameterError, match="'t'"):
        gait.evaluate(np.array([0.0, np.inf]))


def test_a_gait_scaled_beyond_the_range_of_motion_is_refused(gait: GaitReference) -> None:
    with pytest.raises(InputError, match="range of motion") as info:
        GaitReference(GaitConfig(rom_scale=2.0))
    assert "rom_scale 2" in str(info.value) and "subject01_walk1_right.csv" in str(info.value)
    q, _, _ = gait.evaluate(np.linspace(0.0, PERIOD, 2001))
    tight = GaitConfig(limit_lower=(-1.0, float(q[:, 1].min()) + 0.01))
    with pytest.raises(InputError, match="'knee_flexion_rad' \\(knee\\)"):
        GaitReference(tight)


def test_the_default_range_of_motion_is_the_controllers_soft_limits_inside_the_plant_stops() -> None:
    from exo_afoftsmc.base.config_files import config_dir, node_parameters
    config = GaitConfig()
    for name in ("afoftsmc.yaml", "csmc_hardware.yaml"):
        ctl = node_parameters(config_dir() / name, "exo_controller")
        assert config.limit_lower == tuple(ctl["soft_lower"])
        assert config.limit_upper == tuple(ctl["soft_upper"])
    plant = node_parameters(config_dir() / "plant_sim.yaml", "exo_plant_sim")
    assert all(a >= b for a, b in zip(config.limit_lower, plant["joint_lower"]))
    assert all(a <= b for a, b in zip(config.limit_upper, plant["joint_upper"]))


def test_step_height_scales_the_knee_flexion_above_its_most_extended_angle(gait):
    higher = GaitReference(GaitConfig(step_height_scale=1.25))
    t = np.linspace(0.0, PERIOD, 2001)
    q, dq, ddq = gait.evaluate(t)
    q_h, dq_h, ddq_h = higher.evaluate(t)
    knee_min = q[:, 1].min()
    np.testing.assert_allclose(q_h[:, 0], q[:, 0], atol=1e-12)              # hip unchanged
    np.testing.assert_allclose(q_h[:, 1], knee_min + 1.25 * (q[:, 1] - knee_min), atol=1e-6)
    np.testing.assert_allclose(dq_h[:, 1], 1.25 * dq[:, 1], atol=1e-9)
    np.testing.assert_allclose(ddq_h[:, 1], 1.25 * ddq[:, 1], atol=1e-7)
    assert q_h[:, 1].max() - q[:, 1].max() > 0.25 * (q[:, 1].max() - knee_min) - 1e-6
    with pytest.raises(InputError, match="knee"):
        GaitReference(GaitConfig(step_height_scale=2.5))      # swing flexion beyond the soft limit
    with pytest.raises(ParameterError, match="step_height_scale"):
        GaitConfig(step_height_scale=0.0)
