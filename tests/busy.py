"""A busy loop for the tests that starve a core (conftest's --slow-host, test_sitl's CPU starvation): a child that
dies with the process that started it, even when that one is killed without running its exit handlers (a
SIGKILLed pytest left its loop at 100 % of a core for minutes, skewing whatever ran next)."""

from __future__ import annotations

import ctypes
import signal
import subprocess
import sys

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def busy_loop(argv: tuple[str, ...] = ("-c", "while True: pass")) -> subprocess.Popen:
    """``python -c 'while True: pass'`` (or ``argv``), killed by the kernel when this process ends."""
    return subprocess.Popen([sys.executable, *argv], preexec_fn=_die_with_parent)  # noqa: PLW1509 - prctl only
