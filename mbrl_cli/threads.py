"""How many intra-op threads torch gets: the cores this process may use, shared with the
other mbrl runs on the machine. Two runs that each take every core make the OpenMP
threads of both spin against each other, and planning slows 5-10x; one thread each
runs side by side. OMP_NUM_THREADS, when set (a sweep sets it per trial), decides. An
online loop with overlapped evaluations splits its threads with `split_for_overlap`."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

# Command words of the mbrl processes that compute (a sweep's parent and `mbrl ui` wait).
COMPUTING_COMMANDS = ("run", "collect", "fit-model", "dream", "train-actor", "plan",
                      "evaluate", "reproduce")  # fmt: skip


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask: a container's or taskset's)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _is_computing_mbrl(argv: list[str]) -> bool:
    names = [Path(a).name for a in argv[:3]]
    is_mbrl = "mbrl" in names or "mbrl_cli" in argv[:3]
    return is_mbrl and any(word in COMPUTING_COMMANDS for word in argv[1:4])


def other_mbrl_runs() -> list[int]:
    """Pids of the other mbrl processes on this machine that compute (not this one, not
    its parent: a sweep's trial does not count the sweep)."""
    mine = {os.getpid(), os.getppid()}
    found = []
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if int(entry.name) not in mine and _is_computing_mbrl(argv):
            found.append(int(entry.name))
    return found


@dataclass(frozen=True)
class ThreadPlan:
    threads: int
    cores: int
    others: int  # other computing mbrl processes seen
    source: str  # "OMP_NUM_THREADS" or "cores"


def plan_threads() -> ThreadPlan:
    cores = usable_cores()
    given = os.environ.get("OMP_NUM_THREADS", "").strip()
    if given.isdigit() and int(given) > 0:
        return ThreadPlan(int(given), cores, 0, "OMP_NUM_THREADS")
    others = len(other_mbrl_runs())
    return ThreadPlan(max(1, cores // (others + 1)), cores, others, "cores")


def configure_threads(threads: int | None = None) -> int:
    """Sets torch's intra-op threads (from `plan_threads` unless given); returns them."""
    import torch

    count = threads or plan_threads().threads
    torch.set_num_threads(count)
    return count


def split_for_overlap(threads: int) -> tuple[int, int, int]:
    """(loop threads, threads per evaluation worker, workers): half each. Where the loop
    and the evaluations have one thread each (2 cores), two single-threaded workers take
    the evaluations: one of 5 planned episodes is more work than a pass of the loop, and
    while the loop waits for it, the second worker evaluates on the loop's core.
    Single-threaded processes share a core without OpenMP threads spinning against each
    other; a multi-threaded loop or worker would spin, so more threads keep one worker.
    An evaluation runs on one worker at that thread count, whichever it is."""
    worker = max(1, threads // 2)
    loop = max(1, threads - worker)
    return loop, worker, 2 if worker == loop == 1 else 1
