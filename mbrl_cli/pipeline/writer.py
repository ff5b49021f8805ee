"""One writer per pipeline run: a process holds an exclusive lock on its run's checkpoint
folder for as long as it writes the run. A second `--resume` of a run that is still being
written is refused, naming the holder; the lock dies with its process (a SIGKILL, a lost
node's process), so a resume after a crash takes the run over at once.

The lock file also carries the one word a run may be unable to write anywhere else: when
the store cannot take a failure (a full disk holds the store too), the run's process notes
it here, in bytes the file already has, and the next mbrl command against the store marks
the runs FAILED (`settle_unrecorded_failures`)."""

from __future__ import annotations

import fcntl
import os
import socket
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

from mbrl_cli.errors import UserError

if TYPE_CHECKING:
    from mbrl_cli.tracking import TrackingStore

LOCK_NAME = "writer.lock"
NOTE_BYTES = 512  # the lock file's fixed size: a note overwrites bytes it already owns
UNRECORDED = "FAILED, unrecorded:"


def _fixed(text: str) -> str:
    return text[: NOTE_BYTES - 1].ljust(NOTE_BYTES - 1) + "\n"


class WriterLock:
    def __init__(self, folder: Path) -> None:
        self.path = folder / LOCK_NAME
        self._handle: IO[str] | None = None

    def acquire(self, run_id: str) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # read-write without append: a note must overwrite the holder line in place
        handle = os.fdopen(os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644), "r+")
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
        handle.write(_fixed(f"pid {os.getpid()} on {socket.gethostname()} since {time.ctime()}"))
        handle.flush()
        os.fsync(handle.fileno())
        self._handle = handle

    def note_unrecorded_failure(self, reason: str) -> bool:
        """The run failed and the store could not record it: say so where no new space is
        needed, for the next command to record. Whether the note was written."""
        if self._handle is None:
            return False
        try:
            self._handle.seek(0)
            self._handle.write(_fixed(f"{UNRECORDED} {' '.join(reason.split())}"))
            self._handle.flush()
            os.fsync(self._handle.fileno())
        except OSError:
            return False
        return True

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None


def settle_unrecorded_failures(store: TrackingStore) -> list[str]:
    """Marks FAILED the runs whose process noted a failure it could not record and has
    since ended; returns their ids. Runs on at every command's start: a glob, mostly."""
    settled = []
    for path in sorted((store.local_root / "checkpoints").glob(f"*/{LOCK_NAME}")):
        try:
            with path.open("r+") as handle:
                note = handle.read(NOTE_BYTES).strip()
                if not note.startswith(UNRECORDED):
                    continue
                try:
                    fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:  # its process still runs (and may yet record it)
                    continue
                reason = note.removeprefix(UNRECORDED).strip()
                store.fail_unfinished(path.parent.name, f"{reason} (recorded later)")
                handle.seek(0)
                handle.write(_fixed("failure recorded"))
                settled.append(path.parent.name)
        except (OSError, UserError):  # still no space, or a run of another store: next time
            continue
    return settled
