"""One writer per pipeline run: a process holds an exclusive lock on its run's checkpoint
folder for as long as it writes the run. A second `--resume` of a run that is still being
written is refused, naming the holder; the lock dies with its process (a SIGKILL, a lost
node's process), so a resume after a crash takes the run over at once.

With a tracking server the run may be resumed from any machine, which shares no lock file:
`RunLease` keeps the writer in a run tag, renewed while it writes; a lease whose holder
died on this machine is taken over at once, one held elsewhere once it expires.

The lock file also carries the one word a run may be unable to write anywhere else: when
the store cannot take a failure (a full disk holds the store too), the run's process notes
it here, in bytes the file already has, and the next mbrl command against the store marks
the runs FAILED (`settle_unrecorded_failures`)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import threading
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

from mbrl_cli.errors import UserError
from mbrl_cli.tracking import tags as tag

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

    def release(self, *, remove_if_empty: bool = False) -> None:
        """Unlocks; with `remove_if_empty`, the folder goes too when the lock is all it holds."""
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None
        if remove_if_empty and [p.name for p in self.path.parent.iterdir()] == [LOCK_NAME]:
            self.path.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                self.path.parent.rmdir()


LEASE_S = float(os.environ.get("MBRL_WRITER_LEASE_S", "45"))  # renewed every third of it


def _holder() -> str:
    return f"pid {os.getpid()} on {socket.gethostname()}"


def _holder_is_dead_here(holder: str) -> bool:
    """A holder on this machine whose process is gone (a SIGKILL, a lost Ray worker)."""
    words = holder.split()
    if len(words) != 4 or words[2] != "on" or words[3] != socket.gethostname():
        return False
    try:
        os.kill(int(words[1]), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, ValueError):
        return False
    return False


class RunLease:
    """The writer of a run in a tracking server: tag `mbrl.writer_lease` names the holder
    and when its lease ends; a thread renews it while the run is written."""

    def __init__(self, store: TrackingStore, run_id: str) -> None:
        self.store, self.run_id, self.me = store, run_id, _holder()
        self._stop = threading.Event()
        self._renewer: threading.Thread | None = None

    def _held(self) -> dict:
        """The lease as the tag has it; a tag that is not one (edited by hand) is none."""
        try:
            held = json.loads(self.store.run_tag(self.run_id, tag.WRITER_LEASE) or "{}")
            return {"holder": str(held["holder"]), "until": float(held["until"])}
        except (ValueError, KeyError, TypeError):
            return {}

    def acquire(self) -> None:
        held = self._held()
        if held:
            left = held["until"] - time.time()
            if held["holder"] != self.me and left > 0 and not _holder_is_dead_here(held["holder"]):
                raise UserError(
                    f"run {self.run_id} is being written by {held['holder']} (its lease, renewed "
                    f"while it runs, ends in {left:.0f} s): wait for it to end, or stop it, "
                    "before resuming it"
                )
        self._write()
        time.sleep(0.5)  # two takers at once: the last write wins, the other sees it and yields
        held = self._held()
        if held.get("holder") != self.me:
            raise UserError(f"run {self.run_id} was just taken by {held.get('holder')}: "
                            "it is being resumed elsewhere")  # fmt: skip
        self._renewer = threading.Thread(target=self._renew, daemon=True, name="mbrl-lease")
        self._renewer.start()

    def _write(self) -> None:
        lease = {"holder": self.me, "until": round(time.time() + LEASE_S, 1)}
        self.store.set_run_tag(self.run_id, tag.WRITER_LEASE, json.dumps(lease))

    def _renew(self) -> None:
        while not self._stop.wait(LEASE_S / 3):
            try:
                self._write()
            except Exception:  # the server is away a moment: the next renewal may reach it
                continue

    def release(self) -> None:
        self._stop.set()
        if self._renewer is not None:
            self._renewer.join(timeout=LEASE_S / 3 + 5)
            self._renewer = None
            with contextlib.suppress(Exception):  # the server is away: the lease just expires
                self.store.delete_run_tag(self.run_id, tag.WRITER_LEASE)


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
