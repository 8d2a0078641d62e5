"""Stopping a child process so that none is ever left behind."""
from __future__ import annotations

import signal
import subprocess


def stop_process(popen: subprocess.Popen, timeout: float, signalled: bool = False) -> int:
    """SIGINT (unless ``signalled``: it was sent already), then SIGKILL once ``timeout`` [s] has
    passed; returns the exit code (negative: the signal that ended it)."""
    if popen.poll() is None:
        if not signalled:
            popen.send_signal(signal.SIGINT)
        try:
            popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            popen.kill()
            popen.wait()
    return popen.returncode
