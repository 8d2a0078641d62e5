"""Unit tests of exo_reference.gait: fit quality, periodicity, derivatives, scaling, file loading, errors."""
from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_afoftsmc.base.signals import RefSample
from exo_reference.gait import GaitConfig, GaitReference, load_joint_angles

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


def test_mot_gives_the_same_angles_as_csv() -> None:
    t_csv, q_csv = load_joint_angles(CSV_RIGHT)
    t_mot, q_mot = load_joint_angles(MOT)
    np.testing.assert_allclose(t_mot, t_csv, rtol=0, atol=1e-8)
    np.testing.assert_allclose(q_mot, q_csv, rtol=0, atol=1e-9)
    t_l, q_l = load_joint_angles(MOT, hip_column="hip_flexion_l", knee_column="knee_angle_l")
    _, q_lcsv = load_joint_angles(DATA / "subject01_walk1_left.csv")
    np.testing.assert_allclose(q_l, q_lcsv, rtol=0, atol=1e-9)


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


def test_csv_in_degrees_loads(tmp_path: Path) -> None:
    t = np.arange(20) * 0.01
    hip_deg = 20.0 * np.sin(t * 5)
    knee_deg = 35.0 + 30.0 * np.cos(t * 5)
    rows = "\n".join(f"{a:.2f},{b:.6f},{c:.6f}" for a, b, c in zip(t, hip_deg, knee_deg))
    suffixed = _write(tmp_path / "deg.csv", "time_s,hip_flexion_r_deg,knee_flexion_r_deg\n" + rows + "\n")
    t_read, q = load_joint_angles(suffixed)
    np.testing.assert_allclose(t_read, t, atol=1e-12)
    np.testing.assert_allclose(q, np.column_stack((hip_deg, knee_deg)) * DEG, atol=1e-8)

    opensim_named = _write(tmp_path / "os.csv", "t,hip_flexion_r,knee_angle_r\n" + "\n".join(
        f"{a:.2f},{b:.6f},{-c:.6f}" for a, b, c in zip(t, hip_deg, knee_deg)) + "\n")
    _, q2 = load_joint_angles(opensim_named)
    np.testing.assert_allclose(q2, np.column_stack((hip_deg, knee_deg)) * DEG, atol=1e-8)
    _, q3 = load_joint_angles(opensim_named, angle_unit="deg")
    np.testing.assert_allclose(q3, q2, atol=0)

    with pytest.raises(InputError, match="hip_flexion_r_deg"):
        load_joint_angles(suffixed, angle_unit="rad")


def test_csv_in_radians_by_magnitude_and_explicit_columns(tmp_path: Path) -> None:
    t = np.arange(12) * 0.02
    a, b = 0.3 * np.sin(t), 0.6 + 0.5 * np.cos(t)
    path = _write(tmp_path / "rad.csv", "Time;thigh;shank;label\n" + "\n".join(
        f"{x};{y};{z};step" for x, y, z in zip(t, a, b)) + "\n")
    _, q = load_joint_angles(path, hip_column="thigh", knee_column="shank")
    np.testing.assert_allclose(q, np.column_stack((a, b)), atol=1e-12)
    # read as degrees, the "knee" barely moves (1 deg): its sign must be given
    _, q_deg = load_joint_angles(path, hip_column="thigh", knee_column="shank", angle_unit="deg",
                                 knee_sign=1)
    np.testing.assert_allclose(q_deg, np.column_stack((a, b)) * DEG, atol=1e-12)


def test_sto_in_radians_and_right_side_preference(tmp_path: Path) -> None:
    t = np.arange(10) * 0.1
    hip_r, hip_l = 0.2 * np.sin(t), -0.1 * np.sin(t)
    knee_r = 0.4 + 0.3 * np.cos(t)
    body = "\n".join(
        f"{x:.3f}\t{hl:.8f}\t{hr:.8f}\t{-kr:.8f}\t{0.1:.8f}" for x, hl, hr, kr in zip(t, hip_l, hip_r, knee_r)
    )
    text = (
        "motion\nversion=1\nnRows=10\nnColumns=5\ninDegrees=no\nendheader\n"
        "time\thip_flexion_l\thip_flexion_r\tknee_angle_r\tankle_angle_r\n" + body + "\n"
    )
    path = _write(tmp_path / "run.sto", text)
    _, q = load_joint_angles(path)
    np.testing.assert_allclose(q, np.column_stack((hip_r, knee_r)), atol=1e-8)
    with pytest.raises(InputError, match="inDegrees"):
        load_joint_angles(path, angle_unit="deg")


def test_ambiguous_columns_are_reported(tmp_path: Path) -> None:
    rows = "\n".join(f"{0.1 * k:.1f},0.1,0.2,0.3" for k in range(10))
    path = _write(tmp_path / "amb.csv", "time,hip_flexion_a,hip_flexion_b,knee_flexion\n" + rows + "\n")
    with pytest.raises(InputError, match="ambiguous hip") as info:
        load_joint_angles(path)
    assert "hip_column" in str(info.value)
    _, q = load_joint_angles(path, hip_column="hip_flexion_b")
    assert q.shape == (10, 2)


def test_missing_file() -> None:
    with pytest.raises(InputError, match="not found") as info:
        GaitReference(GaitConfig(source="/nonexistent/walk.mot"))
    assert "/nonexistent/walk.mot" in str(info.value)


def test_unsupported_extension(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"\.txt"):
        load_joint_angles(_write(tmp_path / "a.txt", "time,hip,knee\n"))


def test_missing_column_lists_available(tmp_path: Path) -> None:
    rows = "\n".join(f"{0.1 * k:.1f},0.1,0.2" for k in range(10))
    path = _write(tmp_path / "cols.csv", "time,hip_flexion_rad,ankle_rad\n" + rows + "\n")
    with pytest.raises(InputError) as info:
        load_joint_angles(path)
    message = str(info.value)
    assert "knee" in message and "knee_column" in message
    assert "time, hip_flexion_rad, ankle_rad" in message
    with pytest.raises(InputError, match="knee_r") as info:
        load_joint_angles(path, knee_column="knee_r")
    assert "time, hip_flexion_rad, ankle_rad" in str(info.value)
    with pytest.raises(InputError, match="time column"):
        load_joint_angles(_write(tmp_path / "notime.csv", "clock,hip_flexion,knee_flexion\n" + rows + "\n"))


def test_nan_values_are_rejected(tmp_path: Path) -> None:
    rows = [f"{0.1 * k:.1f},0.1,0.2" for k in range(10)]
    rows[4] = "0.4,0.1,nan"
    path = _write(tmp_path / "nan.csv", "time,hip_flexion,knee_flexion\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError, match="knee_flexion") as info:
        load_joint_angles(path)
    assert "NaN" in str(info.value) and "0.4" in str(info.value)
    rows[4] = "0.4,,0.2"
    with pytest.raises(InputError, match="hip_flexion"):
        load_joint_angles(_write(tmp_path / "empty.csv", "time,hip_flexion,knee_flexion\n" + "\n".join(rows) + "\n"))


def test_non_numeric_value_is_rejected(tmp_path: Path) -> None:
    rows = [f"{0.1 * k:.1f},0.1,0.2" for k in range(10)]
    rows[2] = "0.2,abc,0.2"
    with pytest.raises(InputError, match="abc"):
        load_joint_angles(_write(tmp_path / "txt.csv", "time,hip_flexion,knee_flexion\n" + "\n".join(rows) + "\n"))


def test_non_monotonic_time_is_rejected(tmp_path: Path) -> None:
    times = [0.0, 0.1, 0.2, 0.3, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9]
    rows = "\n".join(f"{x},0.1,0.2" for x in times)
    with pytest.raises(InputError, match="strictly increasing") as info:
        load_joint_angles(_write(tmp_path / "mono.csv", "time_s,hip_flexion,knee_flexion\n" + rows + "\n"))
    assert "time_s" in str(info.value)


def test_too_few_samples(tmp_path: Path) -> None:
    rows = "\n".join(f"{0.1 * k:.1f},0.1,0.2" for k in range(3))
    with pytest.raises(InputError, match="too few samples"):
        load_joint_angles(_write(tmp_path / "few.csv", "time,hip_flexion,knee_flexion\n" + rows + "\n"))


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


# ------------------------------------------------------------------ users' files of any convention
#
# Each file below is written here from a known walking gait (flexion positive, degrees), in the
# convention under test; the loader must give back that gait in ours, without hand-set columns.

WALK_PERIOD = 1.1
WALK_RATE = 100.0
# the other coordinates of a full-body model, and auxiliary ones beside the knee (the
# Rajagopal 2016 patella coupler knee_angle_*_beta carries the knee angle itself)
OTHER_COORDINATES = ("pelvis_tilt", "hip_adduction", "ankle_angle")


def _walk(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hip and knee flexion [deg] of a walking-like cycle at ``phase`` [cycles]."""
    w = 2.0 * math.pi * phase
    hip = 2.0 + 20.0 * np.cos(w) + 3.0 * np.sin(2.0 * w)
    knee = 33.0 + 28.0 * np.cos(w - 2.0 * math.pi * 0.72) + 8.0 * np.cos(2.0 * w - 4.0 * math.pi * 0.72)
    return hip, knee


def test_the_synthetic_walk_looks_like_walking() -> None:
    """Precondition of the tests below: a knee flexed all cycle, swing peak 50-75 deg."""
    hip, knee = _walk(np.linspace(0.0, 1.0, 1001))
    assert 0.0 < knee.min() < 15.0 and 50.0 <= knee.max() <= 75.0
    assert -25.0 < hip.min() < -10.0 and 15.0 < hip.max() < 30.0


def _truth(side: str) -> tuple[np.ndarray, np.ndarray]:
    """Times and the (hip, knee) flexion-positive angles [rad] of ``side`` in the files."""
    t = np.arange(0.0, 3.6, 1.0 / WALK_RATE)
    phase = t / WALK_PERIOD + (0.5 if side == "left" else 0.0)
    hip, knee = _walk(phase)
    return t, np.radians(np.column_stack((hip, knee)))


def _walk_columns(knee_name: str, knee_sign: int, unit: str) -> tuple[list[str], np.ndarray]:
    """Column labels and values of a two-sided file: the knee written with ``knee_sign``
    (-1: flexion negative, as Gait2392's knee_angle), angles in ``unit``."""
    scale = 1.0 if unit == "deg" else math.pi / 180.0
    t, _ = _truth("right")
    labels, values = ["time"], [t]
    for suffix, side in (("_r", "right"), ("_l", "left")):
        _, q = _truth(side)
        hip, knee = np.degrees(q).T
        for other in OTHER_COORDINATES:
            labels.append(other + suffix)
            values.append(scale * (5.0 + 0.1 * hip))
        labels += ["hip_flexion" + suffix, knee_name + suffix, knee_name + suffix + "_beta"]
        values += [scale * hip, scale * knee_sign * knee, scale * knee_sign * knee]
    return labels, np.column_stack(values)


def _write_opensim(path: Path, labels: list[str], values: np.ndarray, unit: str) -> Path:
    """An OpenSim .mot/.sto, with the whitespace OpenSim and editors leave: a leading tab before
    the labels, padded numbers, trailing blanks, an empty line after the data."""
    header = (f"Coordinates\nversion=1\nnRows={len(values)}\nnColumns={len(labels)}\n"
              f"inDegrees={'yes' if unit == 'deg' else 'no'}\n\n"
              "Units are S.I. units (second, meters, Newtons, ...)\nendheader\n")
    rows = "\n".join("\t".join(f"{v:16.10f}" for v in row) + " \t" for row in values)
    return _write(path, header + "\t" + "\t".join(labels) + "\t\n" + rows + "\n\n")


def _write_csv(path: Path, labels: list[str], values: np.ndarray) -> Path:
    """A .csv with a quoted field holding the delimiter (a free-text column before the angles)
    and spaces around the fields."""
    head = ", ".join([labels[0], '"trial, note"', *labels[1:]])
    rows = [" , ".join([f"{row[0]:.4f}", '"S01, walk 1"', *(f"{v:.10f}" for v in row[1:])])
            for row in values]
    return _write(path, head + "  \n" + "\n".join(rows) + "\n")


def _walk_file(tmp_path: Path, fmt: str, knee_sign: int, unit: str, knee_name: str = "knee_angle") -> Path:
    labels, values = _walk_columns(knee_name, knee_sign, unit)
    path = tmp_path / f"walk_{fmt}_{knee_sign}_{unit}.{fmt}"
    return _write_opensim(path, labels, values, unit) if fmt != "csv" else _write_csv(path, labels, values)


@pytest.mark.parametrize("unit", ["deg", "rad"])
@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("knee_sign", [1, -1], ids=["flexion+", "flexion-"])
@pytest.mark.parametrize("fmt", ["mot", "sto", "csv"])
def test_any_convention_loads_without_hand_set_columns(tmp_path: Path, fmt: str, knee_sign: int,
                                                       side: str, unit: str) -> None:
    """Both knee signs (Rajagopal 2016: flexion positive; Gait2392: negative, both named
    knee_angle_*), both sides (from the side), degrees and radians, three formats, with
    auxiliary *_beta columns and extra whitespace: the loader gives the written gait back."""
    path = _walk_file(tmp_path, fmt, knee_sign, unit)
    t, q = load_joint_angles(path, side=side)
    t_true, q_true = _truth(side)
    np.testing.assert_allclose(t, t_true, atol=1e-9)
    np.testing.assert_allclose(q, q_true, rtol=0, atol=1e-8)
    ref = GaitReference(GaitConfig(source=str(path), side=side, harmonics=6))
    suffix = "_r" if side == "right" else "_l"
    assert ref.columns == ("hip_flexion" + suffix, "knee_angle" + suffix)
    assert ref.knee_sign == knee_sign and ref.units == (unit, unit)
    assert ref.source_period == pytest.approx(WALK_PERIOD, abs=2e-3)
    assert any(("negated" if knee_sign < 0 else "kept") in line for line in ref.conventions)


def test_joint_names_choose_the_side(tmp_path: Path) -> None:
    from exo_reference.config import gait_config
    from exo_reference.gait import side_of
    assert side_of(["hip_flexion_r", "knee_flexion_r"]) == "right"
    assert side_of(["hip_flexion_l", "knee_angle_l"]) == "left"
    assert side_of(["hip_l", "knee_r"]) is None and side_of(["hip", "knee"]) is None
    path = _walk_file(tmp_path, "mot", -1, "deg")
    left = GaitReference(gait_config({"gait.source": str(path), "gait.harmonics": 6,
                                      "joint_names": ["hip_flexion_l", "knee_flexion_l"]}))
    assert left.columns == ("hip_flexion_l", "knee_angle_l")
    with pytest.raises(InputError, match="both sides") as info:
        GaitReference(gait_config({"gait.source": str(path), "joint_names": ["hip", "knee"]}))
    assert "hip_flexion_r" in str(info.value) and "joint_names" in str(info.value)


def test_the_rajagopal_knee_named_by_hand_is_not_negated(tmp_path: Path) -> None:
    """The issue's case: knee_column: knee_angle_r on a flexion-positive model."""
    path = _walk_file(tmp_path, "mot", 1, "deg")
    ref = GaitReference(GaitConfig(source=str(path), knee_column="knee_angle_r", harmonics=6))
    q, _, _ = ref.evaluate(np.linspace(0.0, ref.period, 500))
    assert ref.knee_sign == 1
    assert np.degrees(q[:, 1]).max() == pytest.approx(_walk(np.linspace(0, 1, 1001))[1].max(), abs=1.0)


def test_knee_sign_override_and_the_log_of_the_convention(tmp_path: Path, caplog) -> None:
    path = _walk_file(tmp_path, "sto", -1, "rad")
    _, q_auto = load_joint_angles(path)
    _, q_set = load_joint_angles(path, knee_sign=-1)
    np.testing.assert_array_equal(q_set, q_auto)
    with caplog.at_level(logging.INFO, logger="exo_reference.gait"):
        GaitReference(GaitConfig(source=str(path), harmonics=6))
    logged = caplog.text
    assert str(path) in logged and "knee 'knee_angle_r': rad (the header's inDegrees), negated" in logged
    assert "flexion negative in the file" in logged and "knee_sign auto" in logged
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="exo_reference.gait"):
        GaitReference(GaitConfig(source=str(path), harmonics=6, knee_sign="-1"))
    assert "knee_sign = -1 (set): negated" in caplog.text


@pytest.mark.parametrize("value", ["up", 2, 0.5, True])
def test_bad_knee_sign_is_refused(value: object) -> None:
    with pytest.raises(ParameterError, match="knee_sign"):
        GaitConfig(knee_sign=value)
    assert GaitConfig(knee_sign=0).knee_sign == "auto"      # the ROS parameter's auto


def test_an_exact_coordinate_wins_over_auxiliary_ones(tmp_path: Path) -> None:
    t, q = _truth("right")
    hip, knee = np.degrees(q).T
    rows = "\n".join(f"{a:.4f},{b:.8f},{c + 5.0:.8f},{c:.8f},{-c:.8f}" for a, b, c in zip(t, hip, knee))
    path = _write(tmp_path / "aux.csv",
                  "time,hip_flexion_r_deg,knee_flexion_r_beta_deg,knee_flexion_r_deg,knee_angle_r_offset\n"
                  + rows + "\n")
    _, got = load_joint_angles(path)
    np.testing.assert_allclose(got, q, atol=1e-8)
    only_aux = _write(tmp_path / "only_aux.csv", "time,hip_flexion_r,knee_angle_r_beta,knee_angle_r_x\n"
                      + "\n".join(f"{a:.4f},{b:.8f},{c:.8f},{c:.8f}" for a, b, c in zip(t, hip, knee)) + "\n")
    with pytest.raises(InputError, match="ambiguous knee") as info:
        load_joint_angles(only_aux)
    assert "knee_angle_r_beta" in str(info.value) and "knee_column" in str(info.value)


def test_hip_and_knee_columns_in_any_order(tmp_path: Path) -> None:
    t, q = _truth("right")
    hip, knee = np.degrees(q).T
    path = _write(tmp_path / "order.csv", "knee_flexion_deg;t;hip_flexion_deg\n" + "\n".join(
        f"{c:.8f};{a:.4f};{b:.8f}" for a, b, c in zip(t, hip, knee)) + "\n")
    _, got = load_joint_angles(path)
    np.testing.assert_allclose(got, q, atol=1e-8)


def _relabelled(tmp_path: Path, name: str, hip_label: str, knee_label: str,
                swapped: bool = False) -> Path:
    """The right leg [deg] under the labels given, the hip and knee data swapped if asked."""
    t, q = _truth("right")
    hip, knee = np.degrees(q).T
    first, second = (knee, hip) if swapped else (hip, knee)
    return _write(tmp_path / name, f"time,{hip_label},{knee_label}\n" + "\n".join(
        f"{a:.4f},{b:.8f},{c:.8f}" for a, b, c in zip(t, first, second)) + "\n")


def test_swapped_hip_and_knee_labels_are_refused_naming_the_cause(tmp_path: Path) -> None:
    path = _relabelled(tmp_path, "swapped.csv", "hip_flexion_deg", "knee_flexion_deg", swapped=True)
    with pytest.raises(InputError, match="swapped") as info:
        GaitReference(GaitConfig(source=str(path), harmonics=6))
    assert str(path) in str(info.value) and "knee_flexion_deg" in str(info.value)
    with pytest.raises(InputError, match="range of motion") as info:      # sign given: range
        GaitReference(GaitConfig(source=str(path), harmonics=6, knee_sign=1))
    message = str(info.value)
    assert "hip and knee columns swapped" in message and str(path) in message


def test_a_wrong_knee_sign_is_refused_naming_file_column_range_and_sign(tmp_path: Path) -> None:
    path = _walk_file(tmp_path, "mot", 1, "deg")
    with pytest.raises(InputError) as info:
        GaitReference(GaitConfig(source=str(path), harmonics=6, knee_sign=-1))
    message = str(info.value)
    peak = math.radians(_walk(np.linspace(0, 1, 1001))[1].max())
    assert str(path) in message and "'knee_angle_r'" in message and "range of motion" in message
    low = float(re.search(r"'knee_angle_r' \(knee\) gives a reference from (-?[0-9.]+)", message).group(1))
    assert low == pytest.approx(-peak, abs=0.02)
    assert "knee sign" in message and "knee_sign: 1" in message
    assert "the data suggest the opposite" in message


def test_degrees_in_a_radian_column_are_refused_naming_the_unit(tmp_path: Path) -> None:
    path = _relabelled(tmp_path, "unit.csv", "hip_flexion_rad", "knee_flexion_rad")
    with pytest.raises(InputError, match="range of motion") as info:
        GaitReference(GaitConfig(source=str(path), harmonics=6))
    message = str(info.value)
    assert "'hip_flexion_rad' (hip)" in message and "'knee_flexion_rad' (knee)" in message
    assert message.count("degrees read as radians") == 2 and "angle_unit: deg" in message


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


def test_a_quoted_field_holding_the_delimiter_is_one_field(tmp_path: Path) -> None:
    t, q = _truth("right")
    rows = "\n".join(f'{a:.4f},"S01, walk",{b:.8f},{c:.8f}' for a, (b, c) in zip(t, q))
    path = _write(tmp_path / "quoted.csv", "time,label,hip_flexion_rad,knee_flexion_rad\n" + rows + "\n")
    _, got = load_joint_angles(path)
    np.testing.assert_allclose(got, q, atol=1e-8)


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
