"""The controllers of a Monte-Carlo study: variants ``LAW[+OPTION...]``.

The controllers are the three paper laws, or with ``--variants`` any list of variants (e.g.
``afoftsmc csmc afoftsmc+predict``): a law with the controller overrides of its options, from
the one table :data:`VARIANT_OPTIONS` (``+predict``: delay compensation over the draw's sensor
delay, …). A variant's name is its ``controller`` in every table; the default study (no
``--variants``) is ``afoftsmc csmc ftsmc``, unchanged. A variant that is its law in a draw
(``+predict`` without delay) is run once and its row copied
(:func:`~exo_afoftsmc.studies.monte_carlo.draw_runs.run_draw`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from exo_afoftsmc.control.sliding_mode import CONTROLLER_TYPES
from exo_afoftsmc.studies.monte_carlo.study import UsageError

#: A value in :data:`VARIANT_OPTIONS` that stands for the draw's sensor delay (whole periods);
#: an option holding it is off in a draw without delay (there is nothing to compensate).
FOLLOW_DELAY = "<the draw's sensor delay>"
#: A value that stands for the draw's plant ``torque_limit`` (the actuator's).
FOLLOW_LIMIT = "<the draw's plant torque_limit>"

#: The ``+OPTION`` vocabulary of ``--variants LAW[+OPTION...]``, the one place a variant's
#: parameters are defined: option -> (controller overrides, the laws it applies to (() =
#: every law), what it is). Options apply in the order given; two that set one parameter to
#: different values are refused, as is a ``-p controller:`` value for a parameter a variant sets.
VARIANT_OPTIONS: Mapping[str, tuple[Mapping[str, Any], tuple[str, ...], str]] = {
    "predict": ({"delay_compensation": "predict", "delay_steps": FOLLOW_DELAY}, (),
                "delay compensation (exo_afoftsmc/control/delay.py) over the study's delay: "
                "`delay_steps` = the draw's sensor delay; off in a draw without delay"),
    "predict1": ({"delay_compensation": "predict", "delay_steps": 1}, (),
                 "delay compensation over 1 period whatever the sensor delay"),
    "predict2": ({"delay_compensation": "predict", "delay_steps": 2}, (),
                 "delay compensation over 2 periods whatever the sensor delay"),
    "limit": ({"torque_limit": FOLLOW_LIMIT}, (),
              "the controller's own `torque_limit` (safety filter) at the draw's actuator limit, "
              "as the hardware configs have it: the law and its predictor know the torque the "
              "actuator applies"),
    "dob": ({"disturbance_observer": "dob"}, (),
            "disturbance observer (`disturbance_observer: dob`, default `dob_bandwidth`)"),
    "eps": ({"afoftsmc.epsilon_scale": 2.0}, ("afoftsmc",),
            "adaptive ε (`afoftsmc.epsilon_scale` 2, as bench/dob_robustness.py, default "
            "`afoftsmc.epsilon_window`; 0 = the paper's fixed ε)"),
}


@dataclass(frozen=True)
class Variant:
    """A controller of the study: a paper law and the options of :data:`VARIANT_OPTIONS`."""

    name: str
    law: str
    options: tuple[str, ...] = ()

    @property
    def parameters(self) -> tuple[str, ...]:
        """The controller parameters the variant's options set."""
        return tuple(dict.fromkeys(k for o in self.options for k in VARIANT_OPTIONS[o][0]))

    def overrides(self, params: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
        """The controller overrides of the variant in a draw ``params`` (its ``sensor`` delay
        and ``plant`` torque limit resolve :data:`FOLLOW_DELAY` / :data:`FOLLOW_LIMIT`)."""
        delay = int(params.get("sensor", {}).get("delay", 0))
        limit = params.get("plant", {}).get("torque_limit", [math.inf, math.inf])
        out: dict[str, Any] = {}
        for option in self.options:
            values = dict(VARIANT_OPTIONS[option][0])
            if FOLLOW_DELAY in values.values() and delay == 0:
                continue
            for k, v in values.items():
                if v == FOLLOW_DELAY:
                    values[k] = delay
                elif v == FOLLOW_LIMIT:
                    values[k] = [float(x) for x in limit]
            out.update(values)
        return out


def _variant_problem(name: str) -> str | None:
    law, *options = name.split("+")
    if law not in CONTROLLER_TYPES:
        return f"{name}: no law {law!r} (one of {', '.join(CONTROLLER_TYPES)})"
    unknown = [o for o in options if o not in VARIANT_OPTIONS]
    if unknown:
        return (f"{name}: unknown option{'s' if len(unknown) > 1 else ''} "
                + ", ".join(f"+{o}" if o else "'+' with nothing after it" for o in unknown)
                + " (known: " + ", ".join(f"+{o}" for o in VARIANT_OPTIONS) + ")")
    if len(set(options)) < len(options):
        return f"{name}: an option given twice"
    for o in options:
        laws = VARIANT_OPTIONS[o][1]
        if laws and law not in laws:
            return f"{name}: +{o} applies to {', '.join(laws)} only"
    seen: dict[str, tuple[str, Any]] = {}
    for o in options:
        for k, v in VARIANT_OPTIONS[o][0].items():
            if k in seen and seen[k][1] != v:
                return f"{name}: +{seen[k][0]} and +{o} both set {k}"
            seen[k] = (o, v)
    return None


def parse_variant(name: str) -> Variant:
    """``LAW[+OPTION...]`` -> :class:`Variant`; UsageError naming what is wrong."""
    problem = _variant_problem(name)
    if problem:
        raise UsageError(f"--variants: {problem}")
    law, *options = name.split("+")
    return Variant(name, law, tuple(options))


def parse_variants(names: Sequence[str]) -> tuple[str, ...]:
    """Check every name (UsageError naming every one that is not a variant, and duplicates);
    returns them in the order given."""
    problems = [p for p in (_variant_problem(n) for n in names) if p]
    duplicates = sorted({n for n in names if list(names).count(n) > 1})
    if duplicates:
        problems.append("given twice: " + ", ".join(duplicates))
    if problems:
        raise UsageError(f"--variants: {len(problems)} name{'s' if len(problems) > 1 else ''} "
                         "refused: " + "; ".join(problems))
    if not names:
        raise UsageError("--variants needs at least one LAW[+OPTION...]")
    return tuple(names)
