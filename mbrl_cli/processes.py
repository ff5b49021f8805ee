"""Child processes that end with the process that started them.

A sweep's trials and a run's evaluation worker each call `die_with_parent` first thing: when
their parent dies (a Ray worker lost with its node, a killed sweep, a SIGKILLed run), the
kernel sends them SIGKILL, so no orphan goes on writing a run that a retry resumes or
evaluating for a loop that is gone."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """SIGKILL this process when `parent_pid` dies (Linux; elsewhere a no-op)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent_pid:  # it died before the line above
            os.kill(os.getpid(), signal.SIGKILL)
