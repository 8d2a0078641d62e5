"""A run bag as per-step arrays (:class:`Run`, read by :func:`load_run`) and its metrics.

Pure Python and numpy (no rclpy), so a bag recorded on a real exoskeleton can be analysed on any
machine. :func:`load_run` reads a rosbag2 bag written by :mod:`exo_afoftsmc.bags.writer` (or by
``ros2 bag record``) into a :class:`Run`: one row per control step k, the state x(k) from
``/joint_states``, the reference sample x_d(k), the commanded torque u(k) answering that state,
and, when the controller published them, its internals (e1, e2, s, u_eq, u_sw, u, frac, P).
Joints are matched by name in every message, never by position.

JointStates are decoded in batches by :func:`exo_afoftsmc.bags.joint_states.decode_joint_states`;
the other messages by :mod:`exo_afoftsmc.analysis.messages`. When the bag has the reference's
session topic ``/exo_reference/mode``, :attr:`Run.modes` lists the transitions
(:mod:`exo_afoftsmc.analysis.transitions`); :mod:`exo_afoftsmc.analysis.modes` cuts the run by
mode.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from exo_afoftsmc.analysis.messages import (
    COMMAND_TOPIC, DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC, FLOAT64_ARRAY, GROUP_COMMAND_TOPIC,
    INTERNALS_TOPIC, JOINT_STATE, MODE_TOPIC, REFERENCE_TOPIC, STATE_TOPIC, TRAJECTORY,
    controller_status, sample_reference, trajectory_sampler)
from exo_afoftsmc.analysis.streams import (align, group_commands, internals_by_group,
                                           joint_columns, median_step_ns, stamp_gaps, unique)
from exo_afoftsmc.analysis.transitions import (ModeChange, distinct_changes, mode_changes,
                                               mode_warnings)
from exo_afoftsmc.bags.reader import BagMessage, METADATA_FILE, bag_info, read_raw
from exo_afoftsmc.bags.joint_states import JointStateBlock, decode_joint_states
from exo_afoftsmc.base.errors import BagError, ExoError, InputError
from exo_afoftsmc.control.metrics import JointMetrics, joint_metrics

__all__ = ["SIDECAR_FILE", "Run", "load_run", "run_labels", "run_metrics"]

#: Run metadata beside the bag, overlaid on the bag's own custom_data.
SIDECAR_FILE = "run.yaml"


@dataclass
class Run:
    """One analysed run: per-step arrays over the N steps that have a state, a command and a
    reference, plus where they came from.

    Rows are steps k (stamps ``stamp_ns``, ``t`` in s from the first analysed step), columns
    the ``joints`` in that order. ``u_cmd`` is the torque commanded in answer to state k;
    ``u_applied`` the torque the plant reports having applied over step k (the effort of the
    state stamped k+1; NaN where that state is missing). ``signals`` holds every internals group
    (e1, e2, s, u_eq, u_sw, u, frac, P ...) aligned to the steps (NaN where missing); ``s`` and
    ``P`` are shortcuts (None without internals). ``counts`` has message and stamp bookkeeping
    (duplicates, gaps, missing_steps, off_grid, unanswered, no_reference ...). ``modes`` are the
    session's mode transitions sorted by stamp (empty when the bag has no :data:`MODE_TOPIC`).
    """

    bag: Path
    controller: str
    joints: tuple[str, ...]
    dt: float
    stamp_ns: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_d: np.ndarray
    dq_d: np.ndarray
    u_cmd: np.ndarray
    u_applied: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    case: str | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict[str, str] = field(default_factory=dict)
    reference_source: str = ""
    command_source: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    modes: tuple[ModeChange, ...] = ()

    @property
    def name(self) -> str:
        """The bag directory's name."""
        return self.bag.name

    @property
    def t(self) -> np.ndarray:
        """Time of each step from the first analysed step [s]."""
        if self.stamp_ns.size == 0:
            return np.empty(0)
        return (self.stamp_ns - self.stamp_ns[0]) * 1e-9

    @property
    def steps(self) -> int:
        return int(self.stamp_ns.size)

    @property
    def duration(self) -> float:
        """N·T [s]."""
        return self.steps * self.dt

    @property
    def e1(self) -> np.ndarray:
        """Tracking error q_d − q [rad]."""
        return self.q_d - self.q

    @property
    def s(self) -> np.ndarray | None:
        return self.signals.get("s")

    @property
    def P(self) -> np.ndarray | None:  # noqa: N802 (the paper's symbol)
        return self.signals.get("P")


def _read_yaml_mapping(path: Path, warnings: list[str]) -> dict[str, Any]:
    try:
        loaded = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        warnings.append(f"{path.name} unreadable, ignored ({exc})")
        return {}
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        warnings.append(f"{path.name} is not a mapping, ignored")
        return {}
    return loaded


def _bag_metadata(root: Path, warnings: list[str]) -> dict[str, Any]:
    """custom_data of metadata.yaml, overlaid with the sidecar run.yaml when present."""
    merged: dict[str, Any] = {}
    meta_path = root / METADATA_FILE
    if meta_path.is_file():
        info = _read_yaml_mapping(meta_path, warnings).get("rosbag2_bagfile_information")
        custom = info.get("custom_data") if isinstance(info, dict) else None
        if isinstance(custom, dict):
            merged.update(custom)
    sidecar = root / SIDECAR_FILE
    if sidecar.is_file():
        merged.update(_read_yaml_mapping(sidecar, warnings))
    return merged


def _case_name(metadata: Mapping[str, Any]) -> str | None:
    case = metadata.get("case")
    if isinstance(case, dict):
        case = case.get("name")
    return None if case in (None, "") else str(case)


def _joints_from_internals(blocks: Sequence[JointStateBlock]) -> list[str]:
    joints: list[str] = []
    for block in blocks:
        for name in block.names:
            if name.startswith("u/") and name[2:] not in joints:
                joints.append(name[2:])
    return joints


def _collect(bag: Path, topics: Sequence[str]) -> dict[str, list[BagMessage]]:
    out: dict[str, list[BagMessage]] = {t: [] for t in topics}
    for message in read_raw(bag, topics):
        out[message.topic].append(message)
    return out


def _require_type(info: Mapping[str, Any], topic: str, msgtype: str) -> None:
    found = info["topics"][topic]["type"]
    if found != msgtype:
        raise BagError(topic, f"has type {found}, expected {msgtype}")


def _rebase_error(bag: Path, exc: ExoError) -> BagError:
    """The error as a BagError naming the bag (``where`` kept in the text when it differs)."""
    where = getattr(exc, "where", getattr(exc, "source", None))
    problem = getattr(exc, "problem", None)
    if problem is not None and where in (str(bag), str(bag.resolve())):
        return BagError(bag, problem)
    return BagError(bag, str(exc))


def load_run(bag: str | Path, joints: Sequence[str] | None = None,
             dt: float | None = None) -> Run:
    """Reads a run bag into a :class:`Run`.

    ``joints``: the joint names to analyse, in this order (default: the names of the
    controller's effort command, else of its internals' ``u`` group). ``dt``: control period
    [s] (default: ``dt`` of the bag's metadata, else the median state stamp step).
    The reference is the controller's own q_d/dq_d from its internals, else (or where they are
    missing) the recorded trajectory sampled per step with
    :class:`exo_reference.trajectory.TrajectorySampler`. Raises :class:`BagError` naming the bag
    when it is missing, unreadable, has no usable ``/joint_states`` or no commands.
    """
    path = Path(bag)
    try:
        return _load(path, joints, dt)
    except ExoError as exc:
        raise _rebase_error(path, exc) from None


def _load(path: Path, joints_arg: Sequence[str] | None, dt_arg: float | None) -> Run:
    info = bag_info(path)
    root = Path(info["path"])
    present = info["topics"]
    warnings: list[str] = []
    if not info["complete"]:
        warnings.append("bag is incomplete (cut short); read up to its last complete chunk")
    if STATE_TOPIC not in present or present[STATE_TOPIC]["count"] == 0:
        raise BagError(path, f"no {STATE_TOPIC} messages in the bag")
    _require_type(info, STATE_TOPIC, JOINT_STATE)
    has_cmd = COMMAND_TOPIC in present and present[COMMAND_TOPIC]["count"] > 0
    has_group = GROUP_COMMAND_TOPIC in present and present[GROUP_COMMAND_TOPIC]["count"] > 0
    if not (has_cmd or has_group):
        raise BagError(path, f"no effort commands in the bag (neither {COMMAND_TOPIC} "
                             f"nor {GROUP_COMMAND_TOPIC} has messages)")
    for topic, msgtype in ((COMMAND_TOPIC, JOINT_STATE), (GROUP_COMMAND_TOPIC, FLOAT64_ARRAY),
                           (INTERNALS_TOPIC, JOINT_STATE), (REFERENCE_TOPIC, TRAJECTORY),
                           (DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY), (MODE_TOPIC, DIAGNOSTIC_ARRAY)):
        if topic in present:
            _require_type(info, topic, msgtype)
    wanted = [STATE_TOPIC]
    wanted += [COMMAND_TOPIC] if has_cmd else [GROUP_COMMAND_TOPIC]
    wanted += [t for t in (INTERNALS_TOPIC, REFERENCE_TOPIC, DIAGNOSTICS_TOPIC, MODE_TOPIC)
               if t in present]
    messages = _collect(path, wanted)

    state_blocks = decode_joint_states([m.data for m in messages[STATE_TOPIC]], STATE_TOPIC)
    cmd_blocks = (decode_joint_states([m.data for m in messages[COMMAND_TOPIC]], COMMAND_TOPIC)
                  if has_cmd else [])
    internal_blocks = (decode_joint_states([m.data for m in messages[INTERNALS_TOPIC]],
                                           INTERNALS_TOPIC)
                       if messages.get(INTERNALS_TOPIC) else [])

    if joints_arg:
        joints = list(joints_arg)
    elif cmd_blocks:
        joints = list(cmd_blocks[0].names)
    else:
        joints = _joints_from_internals(internal_blocks)
    if not joints:
        raise InputError(str(path), "cannot tell the joint names (no JointState command, no "
                                    "internals): give them with --joints")
    if len(set(joints)) != len(joints):
        raise InputError(str(path), f"joint names repeat: {joints}")

    positions = joint_columns(state_blocks, joints, "position")
    if len(positions) == 0:
        seen = sorted({n for b in state_blocks for n in b.names})
        raise BagError(STATE_TOPIC, f"no message names all joints {joints} (names seen: {seen})")
    velocities = joint_columns(state_blocks, joints, "velocity")
    efforts = joint_columns(state_blocks, joints, "effort")
    states = unique(positions)
    dq = align(states.stamp_ns, unique(velocities))
    counts: dict[str, int] = {"state_messages": len(messages[STATE_TOPIC]),
                              "state_duplicates": states.duplicates,
                              "state_out_of_order": states.out_of_order,
                              "state_foreign": positions.skipped}

    metadata = _bag_metadata(root, warnings)
    if dt_arg is not None:
        step_ns = int(round(dt_arg * 1e9))
    elif _finite_positive(metadata.get("dt")):
        step_ns = int(round(float(metadata["dt"]) * 1e9))
    else:
        step_ns = median_step_ns(states.stamp_ns)
    if step_ns <= 0:
        raise InputError(str(path), f"control period must be positive, got {step_ns} ns")
    counts.update(stamp_gaps(states.stamp_ns, step_ns))

    if has_cmd:
        commands = joint_columns(cmd_blocks, joints, "effort")
        command_source = COMMAND_TOPIC
        counts["command_messages"] = len(messages[COMMAND_TOPIC])
    else:
        log_ns = np.fromiter((m.t_ns for m in messages[STATE_TOPIC]), np.int64)
        stamp_by_message = np.empty(log_ns.size, np.int64)
        for block in state_blocks:
            stamp_by_message[block.index] = block.stamp_ns
        commands = group_commands(messages[GROUP_COMMAND_TOPIC], log_ns, stamp_by_message,
                                   len(joints))
        command_source = GROUP_COMMAND_TOPIC
        counts["command_messages"] = len(messages[GROUP_COMMAND_TOPIC])
        warnings.append(f"torques from {GROUP_COMMAND_TOPIC} (no stamps): matched to the last "
                        "state logged before each")
    if len(commands) == 0:
        raise BagError(command_source, f"no command carries a torque for every joint {joints}")
    unique_cmd = unique(commands)
    counts["command_duplicates"] = unique_cmd.duplicates
    u_cmd = align(states.stamp_ns, unique_cmd)

    signals_by_group, counts["internals_messages"] = internals_by_group(internal_blocks, joints)
    signals = {g: align(states.stamp_ns, u) for g, u in signals_by_group.items()}

    q_d = signals.get("q_d", np.full_like(states.values, np.nan))
    dq_d = signals.get("dq_d", np.full_like(states.values, np.nan))
    sources = ["internals"] if np.isfinite(q_d).all(axis=1).any() else []
    lacking = ~(np.isfinite(q_d).all(axis=1) & np.isfinite(dq_d).all(axis=1))
    if lacking.any() and messages.get(REFERENCE_TOPIC):
        try:
            sampler = trajectory_sampler([m.data for m in messages[REFERENCE_TOPIC]], joints,
                                          step_ns * 1e-9)
        except InputError as exc:
            warnings.append(f"reference trajectory not usable: {exc}")
        else:
            tq, tdq = sample_reference(sampler, states.stamp_ns[lacking], len(joints))
            q_d, dq_d = q_d.copy(), dq_d.copy()
            q_d[lacking], dq_d[lacking] = tq, tdq
            sources.append("trajectory")

    effort_at = unique(efforts)
    u_applied = align(states.stamp_ns + step_ns, effort_at)

    has_q = np.isfinite(states.values).all(axis=1)
    has_u = np.isfinite(u_cmd).all(axis=1)
    has_ref = np.isfinite(q_d).all(axis=1)
    keep = has_q & has_u & has_ref
    counts["unanswered"] = int(np.count_nonzero(has_q & ~has_u))
    counts["no_reference"] = int(np.count_nonzero(has_q & has_u & ~has_ref))
    counts["steps"] = int(np.count_nonzero(keep))
    if not keep.any():
        raise BagError(path, "no step has a state, a command and a reference together "
                             f"({counts['unanswered']} states unanswered, "
                             f"{counts['no_reference']} without reference)")

    diagnostics = controller_status([m.data for m in messages.get(DIAGNOSTICS_TOPIC, [])])
    controller = _controller_name(diagnostics, metadata, signals, warnings)
    kept_ns = states.stamp_ns[keep]
    modes: list[ModeChange] = []
    if messages.get(MODE_TOPIC):
        found, foreign = mode_changes([m.data for m in messages[MODE_TOPIC]], int(kept_ns[0]))
        modes = distinct_changes(found)
        counts.update(mode_messages=len(messages[MODE_TOPIC]),
                      mode_duplicates=len(found) - len(modes))
        warnings += mode_warnings(modes, foreign, int(kept_ns[-1]))
    for key, label in (("state_duplicates", "duplicate states (same stamp) dropped"),
                       ("gaps", "gaps in the state stamps"),
                       ("off_grid", "state stamps off the k·T grid"),
                       ("unanswered", "states without a command left out"),
                       ("no_reference", "states without a reference left out")):
        if counts.get(key):
            warnings.append(f"{counts[key]} {label}")

    return Run(
        bag=root, controller=controller, joints=tuple(joints), dt=step_ns * 1e-9,
        stamp_ns=kept_ns, q=states.values[keep], dq=dq[keep],
        q_d=q_d[keep], dq_d=dq_d[keep], u_cmd=u_cmd[keep], u_applied=u_applied[keep],
        signals={g: v[keep] for g, v in signals.items()}, case=_case_name(metadata),
        metadata=metadata, diagnostics=diagnostics, reference_source="+".join(sources),
        command_source=command_source, counts=counts, warnings=warnings, modes=tuple(modes))


def _finite_positive(value: Any) -> bool:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(number) and number > 0


def _controller_name(diagnostics: Mapping[str, str], metadata: Mapping[str, Any],
                     signals: Mapping[str, np.ndarray], warnings: list[str]) -> str:
    """From the controller's diagnostics, else the metadata, else the internals' groups."""
    reported = diagnostics.get("controller_type")
    declared = metadata.get("controller", metadata.get("controller_type"))
    if reported and declared and str(declared).lower() != reported.lower():
        warnings.append(f"metadata says controller '{declared}', its diagnostics '{reported}'")
    if reported:
        return reported.lower()
    if declared:
        return str(declared).lower()
    if "P" in signals or "frac" in signals:
        return "afoftsmc"
    return "unknown"


def run_metrics(run: Run, error_band: float = 0.01, sliding_band: float = 0.01
                ) -> list[JointMetrics]:
    """Metrics per joint (in ``run.joints`` order) over the run's N steps.

    Error e1 = q_d − q, torque = the commanded u; ``error_band`` [rad] for the settle time,
    ``sliding_band`` for the share of steps with |s| inside it (NaN without internals; a step
    whose s is missing counts as outside).
    """
    if run.steps == 0:
        raise InputError(str(run.bag), "the run has no steps")
    return joint_metrics(run.t, run.e1, run.u_cmd, run.s, error_band, sliding_band)


def run_labels(runs: Sequence[Run]) -> list[str]:
    """A distinct legend label per run: the controller, then the case, then the bag name."""
    labels = [r.controller for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{r.controller} ({r.case})" if r.case else r.controller for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{label} [{r.name}]" for label, r in zip(labels, runs)]
    return labels
