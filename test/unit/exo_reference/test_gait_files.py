"""Unit tests of exo_reference.gait_files: .mot/.sto/.csv formats, columns, sides, units, the
knee sign, bad files, and a file read in the wrong convention refused naming the cause."""
from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np
import pytest

from exo_afoftsmc.base.errors import InputError, ParameterError
from exo_reference.gait import GaitConfig, GaitReference
from exo_reference.gait_files import load_joint_angles, side_of

DATA = Path(__file__).resolve().parents[3] / "exo_reference" / "data"
CSV_RIGHT = DATA / "subject01_walk1_right.csv"
MOT = DATA / "subject01_walk1_ik.mot"
DEG = math.pi / 180.0


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_mot_gives_the_same_angles_as_csv() -> None:
    t_csv, q_csv = load_joint_angles(CSV_RIGHT)
    t_mot, q_mot = load_joint_angles(MOT)
    np.testing.assert_allclose(t_mot, t_csv, rtol=0, atol=1e-8)
    np.testing.assert_allclose(q_mot, q_csv, rtol=0, atol=1e-9)
    t_l, q_l = load_joint_angles(MOT, hip_column="hip_flexion_l", knee_column="knee_angle_l")
    _, q_lcsv = load_joint_angles(DATA / "subject01_walk1_left.csv")
    np.testing.assert_allclose(q_l, q_lcsv, rtol=0, atol=1e-9)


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


def test_a_quoted_field_holding_the_delimiter_is_one_field(tmp_path: Path) -> None:
    t, q = _truth("right")
    rows = "\n".join(f'{a:.4f},"S01, walk",{b:.8f},{c:.8f}' for a, (b, c) in zip(t, q))
    path = _write(tmp_path / "quoted.csv", "time,label,hip_flexion_rad,knee_flexion_rad\n" + rows + "\n")
    _, got = load_joint_angles(path)
    np.testing.assert_allclose(got, q, atol=1e-8)
