"""A therapy session: stand, start walking, change cadence, ROM and step height while walking,
stop, with every transition continuous in q, dq and ddq (pure numpy, no ROS).

Modes (:data:`MODES`) and their legal transitions::

    standing --start--> starting --(ramp done)--> walking --stop--> stopping --(stopped)--> standing
                        starting --stop--> stopping
    any mode --e-stop or controller fault--> standing, the reference frozen where it was

The reference, per joint (hip, knee), is a blend of a hold pose H and the gait G:

    q(t) = H + w(t) (G(t) - H),     G(t) = A(t) + B(t) f(phi(t)),
    phi(t) = phi_s + integral of c(tau) / T0 dtau,

with f the fitted cycle as a function of its phase (:meth:`GaitReference.shape`, period T0 of the
data), c the cadence factor, r the ROM factor and h the step-height factor; hip: A = m (1 - r),
B = r; knee: A = m + r (f_min - m) - h r f_min, B = h r (m the cycle mean, f_min the most extended
knee angle), i.e. exactly :class:`GaitReference` with ``cadence_scale`` c, ``rom_scale`` r and
``step_height_scale`` h whenever they are constant. Every one of w, c, r and h moves only along
quintic smoothstep ramps s(u) = 10u^3 - 15u^4 + 6u^5 (zero first and second derivative at both
ends), and a ramp of a factor starts only once the previous one of the same factor has ended:
q, dq and ddq are therefore continuous at every transition and every change. The phase is
integrated (the integral of the smoothstep is analytic), so a cadence change does not jump the
phase. Starting: w 0 -> 1 over ``start_steps`` steps (half cycles) from the start; the phase
restarts at ``start_phase``. Stopping: the gait goes on to the next of ``stop_phases`` (0 = right
heel strike: the current cycle is finished), then w 1 -> 0 over ``stop_steps`` steps into the
standing posture. An e-stop is the one discontinuity: the reference holds the position it had
(zero velocity) from that instant.

A session is a pure function of its configuration and of the list of commands received: each
command takes effect ``command_lead`` after its request time (an e-stop at once), and the whole
timeline is rebuilt from that list, so what was decided before a command's effective time never
changes, and a scripted session (:func:`~exo_reference.session_script.parse_script`) is
deterministic. A start, stop or e-stop received while a script runs ends the script (the operator
has taken over); an e-stop also cancels commands still waiting for their effective time.

The channels w, c, r, h and the integrated phase are in :mod:`exo_reference.session_timeline`,
the script's grammar in :mod:`exo_reference.session_script`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from exo_afoftsmc.base import validation
from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.base.signals import RefSample
from exo_reference.gait import CYCLE_GRID, GaitConfig, GaitReference
from exo_reference.session_script import FACTORS, ScriptItem, ScriptRun, parse_script
from exo_reference.session_timeline import Timeline

MODES: tuple[str, ...] = ("standing", "starting", "walking", "stopping")
COMMANDS: tuple[str, ...] = ("start", "stop", "estop", *FACTORS)
_UNBOUNDED = 1e6
#: A phase this close to a stop phase is on it [cycles] (a walk of N cycles ends on one).
_PHASE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class SessionConfig:
    """How a session moves between standing and walking.

    ``standing`` (hip, knee) [rad] is the standing posture; ``start_steps`` / ``stop_steps`` the
    length of the ramp into and out of the gait, in steps (half gait cycles, at the cadence of
    the moment); ``stop_phases`` the gait phases in [0, 1) at which a stop may begin (0 = right
    heel strike, 0.5 about the left one); ``change_time`` [s] the ramp of a live cadence, ROM
    or step-height change; ``command_lead`` [s] how long after its request a command takes
    effect (the reference reaches the controller that much ahead); ``script`` what to do
    unattended (:func:`~exo_reference.session_script.parse_script`, a string or parsed
    items)."""

    standing: tuple[float, float] = (0.0, 0.0)
    start_steps: float = 2.0
    stop_steps: float = 2.0
    stop_phases: tuple[float, ...] = (0.0,)
    change_time: float = 1.0
    command_lead: float = 0.1
    script: tuple[ScriptItem, ...] | str = ()

    def __post_init__(self) -> None:
        standing = validation.per_joint("session.standing", self.standing)
        object.__setattr__(self, "standing", (float(standing[0]), float(standing[1])))
        for name in ("start_steps", "stop_steps", "change_time"):
            object.__setattr__(self, name, validation.positive(f"session.{name}", getattr(self, name)))
        object.__setattr__(self, "command_lead",
                           validation.non_negative("session.command_lead", self.command_lead))
        phases = tuple(float(validation.finite("session.stop_phases", p)) for p in self.stop_phases)
        if not phases or any(not 0.0 <= p < 1.0 for p in phases):
            raise ParameterError("session.stop_phases", "one or more phases in [0, 1)",
                                 self.stop_phases)
        object.__setattr__(self, "stop_phases", tuple(sorted(set(phases))))
        script = parse_script(self.script) if isinstance(self.script, str) else tuple(self.script)
        object.__setattr__(self, "script", script)


@dataclass(frozen=True)
class Transition:
    """A mode change at gait time ``t`` [s]; ``forced`` for an e-stop or a controller fault.
    ``cadence``, ``rom``, ``step_height`` are the factors' values at ``t``."""

    t: float
    mode: str
    previous: str
    reason: str
    forced: bool = False
    cadence: float = 1.0
    rom: float = 1.0
    step_height: float = 1.0


@dataclass(frozen=True)
class Decision:
    """The answer to a command: ``accepted``, why (or why not), and when it takes effect [s]."""

    command: str
    accepted: bool
    reason: str
    t: float


class Session:
    """A therapy session over a gait cycle (see the module docstring); the same step shape as
    :class:`GaitReference` (:meth:`sample`, :meth:`evaluate`), so it runs in the offline loop
    and in the reference node alike.

    ``gait`` gives the cycle; its ``cadence_scale``, ``rom_scale`` and ``step_height_scale``
    are the factors' initial values, its ``phase`` the phase walking starts at and its
    ``limit_lower``/``limit_upper`` the range every ROM and step-height change is checked
    against. ``gait.ramp_time`` must be 0 (the session ramps in itself)."""

    def __init__(self, gait: GaitConfig, config: SessionConfig = SessionConfig()) -> None:
        if gait.ramp_time != 0.0:
            raise ParameterError("gait.ramp_time", "0 in a session (it starts over session."
                                 "start_steps)", gait.ramp_time)
        self.config = config
        self.initial = {name: float(getattr(gait, field_)) for name, field_ in FACTORS.items()}
        self.start_phase = gait.phase
        GaitReference(gait)     # the file, its columns, units and the scaled range, checked
        wide = (-_UNBOUNDED, -_UNBOUNDED), (_UNBOUNDED, _UNBOUNDED)
        self.gait = GaitReference(replace(gait, cadence_scale=1.0, rom_scale=1.0,
                                          step_height_scale=1.0, phase=0.0,
                                          limit_lower=wide[0], limit_upper=wide[1]))
        self.dt = gait.dt
        self.period = self.gait.period
        self.lower = np.array(gait.limit_lower)
        self.upper = np.array(gait.limit_upper)
        cycle = self.gait.shape(CYCLE_GRID)
        self._cycle = cycle[:, 0:2]
        self._mean = np.array(self.gait.mean)
        self._knee_min = float(cycle[:, 1].min())
        standing = np.array(config.standing)
        if np.any(standing < self.lower) or np.any(standing > self.upper):
            raise ParameterError("session.standing", f"inside the range of motion "
                                 f"[{self.lower.tolist()}, {self.upper.tolist()}] rad",
                                 list(config.standing))
        problem = self._range_problem(self.initial["rom"], self.initial["step_height"])
        if problem:
            raise ParameterError("gait.rom_scale", f"a gait inside the range of motion ({problem})",
                                 (self.initial["rom"], self.initial["step_height"]))
        self._commands: list[tuple[float, int, str, float | None, str]] = []
        self._serial = 0
        self._timeline, self._script, _ = self._compile(self._commands)
        if self._script.note:
            raise ParameterError("session.script", self._script.note,
                                 "; ".join(map(str, config.script)))

    # ------------------------------------------------------------ queries
    @property
    def transitions(self) -> tuple[Transition, ...]:
        """Every mode change decided so far, in time order (future ones included)."""
        tl = self._timeline
        out, previous = [], ""
        for t, mode, reason, forced in tl.events:
            out.append(Transition(t, mode, previous, reason, forced, tl.cadence.value(t),
                                  tl.rom.value(t), tl.step_height.value(t)))
            previous = mode
        return tuple(out)

    def mode_at(self, t: float) -> str:
        return self._timeline.mode_at(t)

    @property
    def halted(self) -> bool:
        """True after an e-stop or a controller fault, until the next start."""
        return self._timeline.halted

    @property
    def script_cancelled(self) -> bool:
        """True when a live start, stop or e-stop ended the script before its last item."""
        return not self._script.active and not self._script.note

    @property
    def script_note(self) -> str:
        """Why the script stopped early ('' if it did not)."""
        return self._script.note

    def target(self, factor: str) -> float:
        """The value a live factor is at or ramping to."""
        return self._timeline.factor(factor).target

    # ------------------------------------------------------------ commands
    def request(self, command: str, t_now: float, value: float | None = None,
                reason: str = "") -> Decision:
        """Ask for a start, stop, e-stop or a factor change at gait time ``t_now`` [s]; it takes
        effect at ``t_now + command_lead`` (an e-stop at ``t_now``). Returns the decision; a
        refused command changes nothing."""
        return self.request_all([(command, value)], t_now, reason)[0]

    def request_all(self, commands: Sequence[tuple[str, float | None]], t_now: float,
                    reason: str = "") -> list[Decision]:
        """Several commands (command, value) at once: all are taken, or, if one is refused,
        none (the decisions say which and why)."""
        t_now = validation.finite("t_now", t_now)
        entries = []
        for command, value in commands:
            validation.one_of("command", command, COMMANDS)
            if command in FACTORS:
                value = validation.positive(command, value)
            t = t_now if command == "estop" else t_now + self.config.command_lead
            self._serial += 1
            entries.append((t, self._serial, command, value, reason or f"{command} requested"))
        first = min(e[0] for e in entries) if entries else t_now
        estop = any(e[2] == "estop" for e in entries)
        kept = [c for c in self._commands if not (estop and c[0] > first)]
        cancelled = len(self._commands) - len(kept)
        merged = sorted(kept + entries, key=lambda c: (c[0], c[1]))
        timeline, script, decisions = self._compile(merged, entries)
        if all(d.accepted for d in decisions):
            if cancelled:
                decisions = [replace(d, reason=f"{d.reason}; {cancelled} command(s) waiting for "
                                     "their time cancelled") for d in decisions]
            self._commands = merged
            self._timeline, self._script = timeline, script
        elif len(decisions) > 1:
            decisions = [d if not d.accepted else
                         replace(d, accepted=False, reason="not applied: another change of the "
                                 "same request was refused") for d in decisions]
        return decisions

    def _compile(self, commands: Sequence[tuple], watch: Sequence[tuple] = ()
                 ) -> tuple[Timeline, ScriptRun, list[Decision]]:
        tl = Timeline(self.initial, self.start_phase, self.config.standing, self.period)
        script = ScriptRun(self.config.script)
        decisions: dict[int, Decision] = {}
        pending = list(commands)
        while True:
            due = self._due(tl, script) if script.active and script.index < len(script.items) else math.inf
            if pending and pending[0][0] <= due:
                entry = pending.pop(0)
                t, _, command, value, reason = entry
                ok, why = self._apply(tl, command, t, value, reason)
                if ok and command in ("start", "stop", "estop") and script.active \
                        and script.index < len(script.items):
                    script.active = False
                if any(entry is w for w in watch):
                    decisions[entry[1]] = Decision(command, ok, why, t)
                continue
            if math.isinf(due):
                break
            self._run_item(tl, script, due)
        return tl, script, [decisions[w[1]] for w in watch]

    def _due(self, tl: Timeline, script: ScriptRun) -> float:
        kind = script.due[0]
        if kind == "time":
            due = script.due[1]
        elif kind == "standing":
            due = tl.standing_at() + script.due[1]
        else:
            due = tl.cadence.time_of_phase(script.due[1], script.due[2])
        return max(due, script.last)

    def _run_item(self, tl: Timeline, script: ScriptRun, t: float) -> None:
        item = script.items[script.index]
        script.last = t
        mode = tl.mode_at(t)
        settled = tl.next_event(t) is None
        if mode == "stopping" or (mode == "standing" and not settled):
            script.due = ("standing", 0.0)
            return
        ok, why = True, ""
        if item.action == "stand":
            if mode == "standing":
                script.due = ("time", t + item.amount)
            else:
                ok, why = self._stop(tl, t, f"script: {item}")
                script.due = ("standing", item.amount)
        elif item.action == "stop":
            if mode != "standing":
                ok, why = self._stop(tl, t, f"script: {item}")
                script.due = ("standing", 0.0)
            else:
                script.due = ("time", t)
        else:
            for key, value in item.settings:
                ok, why = self._set(tl, key, t, value)
                if not ok:
                    break
            if ok and mode == "standing":
                ok, why = self._start(tl, t, f"script: {item}")
                script.due = ("phase", self.start_phase + item.amount, t)
            elif ok:
                script.due = ("phase", tl.cadence.phase(t) + item.amount, t)
        if not ok:
            script.active = False
            script.note = f"script item {script.index + 1} '{item}' at t = {t:.3f} s refused: {why}"
            return
        script.index += 1

    def _apply(self, tl: Timeline, command: str, t: float, value: float | None,
               reason: str) -> tuple[bool, str]:
        if command == "start":
            return self._start(tl, t, reason)
        if command == "stop":
            return self._stop(tl, t, reason)
        if command == "estop":
            return self._estop(tl, t, reason)
        return self._set(tl, command, t, float(value))

    def _start(self, tl: Timeline, t: float, reason: str) -> tuple[bool, str]:
        mode = tl.mode_at(t)
        upcoming = tl.next_event(t)
        if mode != "standing" or upcoming is not None:
            return False, self._busy(mode, upcoming, "start")
        cadence = tl.cadence.target
        tl.cadence.add(t, cadence, cadence, 0.0, self.start_phase)
        for name in ("rom", "step_height"):
            channel = tl.factor(name)
            if channel.busy_until > t:
                channel.add(t, channel.target, channel.target, 0.0)
        length = self.config.start_steps * self.period / (2.0 * cadence)
        hold = tl.weight.extra[tl.weight.index(t)]
        tl.weight.add(t, 0.0, 1.0, length, hold)
        tl.add_event(t, "starting", reason)
        tl.add_event(t + length, "walking", "start ramp done")
        tl.halted = False
        return True, f"starting at t = {t:.3f} s, walking from t = {t + length:.3f} s"

    def _stop(self, tl: Timeline, t: float, reason: str) -> tuple[bool, str]:
        mode = tl.mode_at(t)
        upcoming = tl.next_event(t)
        if mode not in ("starting", "walking") or (upcoming is not None and upcoming[1] != "walking"):
            return False, self._busy(mode, upcoming, "stop")
        begin = max(t, tl.weight.busy_until)
        phase = tl.cadence.phase(begin)
        target = min(p + math.ceil(phase - p - _PHASE_TOLERANCE) for p in self.config.stop_phases)
        blend = max(begin, tl.cadence.time_of_phase(target, begin))
        cadence = tl.cadence.target
        length = self.config.stop_steps * self.period / (2.0 * cadence)
        tl.weight.add(blend, 1.0, 0.0, length, np.array(self.config.standing))
        tl.events = [e for e in tl.events if not (e[0] > t and e[1] == "walking")]
        tl.add_event(t, "stopping", reason)
        tl.add_event(blend + length, "standing", "stopped")
        return True, (f"stopping: into the standing posture from t = {blend:.3f} s (phase "
                      f"{target % 1.0:g}), standing at t = {blend + length:.3f} s")

    def _estop(self, tl: Timeline, t: float, reason: str) -> tuple[bool, str]:
        mode = tl.mode_at(t)
        if mode == "standing" and tl.next_event(t) is None and tl.weight.value(t) == 0.0:
            tl.halted = True
            return True, "already standing: the reference holds the standing posture"
        q = self._evaluate(tl, np.array([t]))[0][0]
        for channel in (tl.cadence, tl.rom, tl.step_height, tl.weight):
            channel.truncate_after(t)
        tl.weight.add(t, 0.0, 0.0, 0.0, q.copy())
        tl.events = [e for e in tl.events if e[0] <= t]
        tl.add_event(t, "standing", reason, forced=True)
        tl.halted = True
        return True, (f"{reason}: standing, the reference frozen at t = {t:.3f} s "
                      f"(hip {q[0]:.3f}, knee {q[1]:.3f} rad); a new start is needed")

    def _set(self, tl: Timeline, name: str, t: float, value: float) -> tuple[bool, str]:
        channel = tl.factor(name)
        mode = tl.mode_at(t)
        upcoming = tl.next_event(t)
        if name == "cadence" and (mode == "stopping" or (upcoming is not None and upcoming[1] == "standing")):
            return False, (f"the cadence is held while stopping (standing at t = "
                           f"{tl.standing_at():.3f} s); set it once standing")
        if name in ("rom", "step_height"):
            problem = self._range_problem(*self._factor_span(tl, name, t, value))
            if problem:
                return False, f"{name} {value:g} would leave the range of motion: {problem}"
        old = channel.target
        if value == old:
            return True, f"{name} is {value:g} already"
        phase = tl.cadence.phase(t) if name == "cadence" else None
        if mode == "standing" and upcoming is None:
            channel.add(t, value, value, 0.0, phase)
            return True, f"{name} {old:g} -> {value:g} (standing: from the next start)"
        begin = max(t, channel.busy_until)
        if name == "cadence":
            phase = tl.cadence.phase(begin)
        channel.add(begin, old, value, self.config.change_time, phase)
        return True, (f"{name} {old:g} -> {value:g} from t = {begin:.3f} s to "
                      f"{begin + self.config.change_time:.3f} s")

    @staticmethod
    def _busy(mode: str, upcoming: tuple | None, command: str) -> str:
        if mode == "stopping" or (upcoming is not None and upcoming[1] == "standing"):
            when = upcoming[0] if upcoming is not None else math.nan
            return f"cannot {command} while stopping (standing at t = {when:.3f} s)"
        if mode == "starting" and command == "start":
            return "already starting"
        if upcoming is not None:
            return f"cannot {command}: '{upcoming[1]}' is due at t = {upcoming[0]:.3f} s"
        return f"cannot {command} while {mode}"

    def _factor_span(self, tl: Timeline, name: str, t: float, value: float
                     ) -> tuple[tuple[float, float], tuple[float, float]]:
        spans = {}
        for key in ("rom", "step_height"):
            channel = tl.factor(key)
            k = channel.index(t)
            values = [channel.a[k], channel.b[k], channel.target] + ([value] if key == name else [])
            spans[key] = (min(values), max(values))
        return spans["rom"], spans["step_height"]

    def _range_problem(self, rom: float | tuple, step_height: float | tuple) -> str:
        """Why a gait with ROM and step height anywhere in these ranges leaves the limits ('' if
        it does not): the positions are bilinear in the two, so the corners bound them."""
        roms = rom if isinstance(rom, tuple) else (rom, rom)
        heights = step_height if isinstance(step_height, tuple) else (step_height, step_height)
        f, m, fmin = self._cycle, self._mean, self._knee_min
        for r in roms:
            for h in heights:
                hip = m[0] + r * (f[:, 0] - m[0])
                knee = m[1] + r * (fmin - m[1]) + h * r * (f[:, 1] - fmin)
                for j, (joint, q) in enumerate((("hip", hip), ("knee", knee))):
                    if q.min() < self.lower[j] or q.max() > self.upper[j]:
                        return (f"with rom {r:g} and step_height {h:g} the {joint} goes from "
                                f"{q.min():.3f} to {q.max():.3f} rad, outside [{self.lower[j]:.3f}, "
                                f"{self.upper[j]:.3f}] rad (gait.limit_lower/limit_upper)")
        return ""

    # ------------------------------------------------------------ the reference
    def _evaluate(self, tl: Timeline, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        phi, phi1, phi2 = tl.cadence.phases(t)
        r, r1, r2 = tl.rom.evaluate(t)[:3]
        h, h1, h2 = tl.step_height.evaluate(t)[:3]
        w, w1, w2, k = tl.weight.evaluate(t)[:4]
        hold = tl.weight.arrays()[4][k]
        f = self.gait.shape(phi)
        m, fmin = self._mean, self._knee_min
        p, p1, p2 = h * r, h1 * r + h * r1, h2 * r + 2.0 * h1 * r1 + h * r2
        a = np.stack((m[0] * (1.0 - r), m[1] + r * (fmin - m[1]) - p * fmin), axis=1)
        a1 = np.stack((-m[0] * r1, r1 * (fmin - m[1]) - p1 * fmin), axis=1)
        a2 = np.stack((-m[0] * r2, r2 * (fmin - m[1]) - p2 * fmin), axis=1)
        b, b1, b2 = (np.stack(pair, axis=1) for pair in ((r, p), (r1, p1), (r2, p2)))
        f0, fp, fpp = f[:, 0:2], f[:, 2:4], f[:, 4:6]
        v, acc = phi1[:, None], phi2[:, None]
        g = a + b * f0
        g1 = a1 + b1 * f0 + b * fp * v
        g2 = a2 + b2 * f0 + 2.0 * b1 * fp * v + b * (fpp * v * v + fp * acc)
        w, w1, w2 = w[:, None], w1[:, None], w2[:, None]
        gap = g - hold
        return hold + w * gap, w1 * gap + w * g1, w2 * gap + 2.0 * w1 * g1 + w * g2

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, dq, ddq, each (N, 2), at the gait times ``t`` (N,) [s]."""
        times = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        if not np.all(np.isfinite(times)):
            raise ParameterError("t", "finite numbers", t)
        return self._evaluate(self._timeline, times)

    def sample(self, t: float) -> RefSample:
        """Reference at t and t + dt (the per-step call of a discrete controller)."""
        t = validation.finite("t", t)
        q, dq, ddq = self._evaluate(self._timeline, np.array((t, t + self.dt)))
        return RefSample(t, q[0], dq[0], ddq[0], q[1], dq[1])


__all__ = ["COMMANDS", "Decision", "MODES", "Session", "SessionConfig", "Transition"]
