"""The ``exo_replay`` process: its names, exit codes, and how SIGINT/SIGTERM stop it.

Shared by the command line (:mod:`exo_afoftsmc.bags.replay`), playback
(:mod:`exo_afoftsmc.bags.player`) and the controller check
(:mod:`exo_afoftsmc.bags.controller_check`).
"""
from __future__ import annotations

import signal
import threading
from types import FrameType

from exo_afoftsmc.base.errors import ExoError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAIL", "EXIT_INTERRUPTED", "EXIT_PASS", "Interrupted",
           "NODE_NAME", "POLL_S", "PROG", "ReplayError", "check_interrupted", "ignore_signals",
           "install_signals"]

PROG = "exo_replay"
NODE_NAME = "exo_replay"
EXIT_PASS, EXIT_FAIL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
POLL_S = 0.02


class ReplayError(ExoError):
    """Playback or the controller check could not complete (not the user's input)."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived: stop, clean up, report what was done."""


#: Set by the first SIGINT/SIGTERM. The handler also raises :class:`Interrupted` where the program
#: is, but Python drops an exception raised while a generator is being finalised (a bag reader
#: closing at the end of a window), so playback checks this between messages as well.
_SIGNALLED = threading.Event()


def _raise_interrupted(_signum: int, _frame: FrameType | None) -> None:
    _SIGNALLED.set()
    raise Interrupted()


def check_interrupted() -> None:
    """Raises :class:`Interrupted` if a SIGINT/SIGTERM has arrived."""
    if _SIGNALLED.is_set():
        raise Interrupted()


def install_signals() -> None:
    """SIGINT and SIGTERM raise :class:`Interrupted` from now on."""
    signal.signal(signal.SIGINT, _raise_interrupted)
    signal.signal(signal.SIGTERM, _raise_interrupted)


def ignore_signals() -> None:
    """While cleaning up, a second Ctrl-C must not leave a process behind."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
