"""One writer per pipeline run: a process holds an exclusive lock on its run's checkpoint
folder for as long as it writes the run. A second `--resume` of a run that is still being
written is refused, naming the holder; the lock dies with its process (a SIGKILL, a lost
node's process), so a resume after a crash takes the run over at once."""

from __future__ import annotations

import fcntl
import os
import socket
import time
from pathlib import Path
from typing import IO

from mbrl_cli.errors import UserError

LOCK_NAME = "writer.lock"


class WriterLock:
    def __init__(self, folder: Path) -> None:
        self.path = folder / LOCK_NAME
        self._handle: IO[str] | None = None

    def acquire(self, run_id: str) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = self.path.open("a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise UserError(
                f"run {run_id} is being written by {holder}: wait for it to end (or stop "
                "it) before resuming it"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {socket.gethostname()} since {time.ctime()}\n")
        handle.flush()
        self._handle = handle

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None
