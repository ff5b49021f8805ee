"""Work that runs beside the loop in worker processes: in-loop evaluations.

An evaluation only reads a snapshot of the model, and nothing the loop does next depends
on its result, so it can run while the loop collects and fits the next pass. Jobs go to
spawned processes (a fork would copy the MLflow and OpenMP threads of this one) as
plain bytes, never shared tensors: the optimizer goes on updating the live weights in
place. Results come back in submission order and are handed to each job's callback in
the loop's own thread, at the points the loop polls.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from mbrl_cli.processes import die_with_parent


def _start_worker(threads: int, parent: int) -> None:
    """In the worker: its share of the cores, freed memory kept as in the loop; Ctrl-C is
    the parent's to handle; it dies with the parent (Linux), so no orphan goes on
    evaluating."""
    import torch

    from mbrl_cli.allocator import keep_freed_memory

    torch.set_num_threads(threads)
    keep_freed_memory()  # as the loop's process does: its plans' temporaries reuse pages
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)


class BackgroundFailed(RuntimeError):
    """A background job raised, or its worker process died."""


@dataclass
class _Job:
    key: Any  # what the loop knows the job by (an evaluation's real-step count)
    future: Future
    on_done: Callable[[Any], None]


class BackgroundWork:
    """`workers` worker processes with `threads` intra-op threads each, started at the
    first job; a job goes to whichever is free."""

    def __init__(self, threads: int, workers: int = 1) -> None:
        self.threads = threads
        self.workers = workers
        self._executor: ProcessPoolExecutor | None = None
        self._jobs: list[_Job] = []

    def submit(self, key: Any, fn: Callable[[Any], Any], job: Any,
               on_done: Callable[[Any], None]) -> None:  # fmt: skip
        """Runs `fn(job)` in the worker (`fn` importable, `job` picklable); `on_done` gets
        the result in this process when a poll or wait finds it finished."""
        if self._executor is None:
            self._executor = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_start_worker,
                initargs=(self.threads, os.getpid()),
            )
        self._jobs.append(_Job(key, self._executor.submit(fn, job), on_done))

    @property
    def pending(self) -> list[Any]:
        return [job.key for job in self._jobs]

    def poll(self) -> None:
        """Hands over the results that are ready, oldest first."""
        while self._jobs and self._jobs[0].future.done():
            self._finish(self._jobs.pop(0))

    def wait(self, keep: Callable[[Any], bool] = lambda key: False) -> None:
        """Waits for every job but those `keep` says may stay in flight."""
        while any(not keep(job.key) for job in self._jobs):
            self._finish(self._jobs.pop(0))

    def _finish(self, job: _Job) -> None:
        try:
            result = job.future.result()
        except BrokenProcessPool as exc:
            raise BackgroundFailed(f"the background worker died ({exc})") from None
        job.on_done(result)

    def close(self) -> None:
        """Drops what is in flight and stops the worker (a failed or stopped run)."""
        self._jobs = []
        if self._executor is not None:
            processes = list((self._executor._processes or {}).values())
            self._executor.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                with contextlib.suppress(Exception):
                    process.kill()
            self._executor = None
