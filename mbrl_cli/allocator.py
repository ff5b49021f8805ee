"""How the process keeps the memory torch frees. glibc's malloc hands a freed block at the
top of the heap back to the OS, and serves blocks above its mmap threshold from fresh
mappings, so each plan step's multi-megabyte temporaries (a batched plan's Q layers:
[2, 7000, 256] floats, 14 MB) come back as new pages, zeroed by the kernel one page fault
at a time. An evaluation's batched plan on InvertedPendulum took 1.2M page faults in 25
plans, a fifth of its time. Keeping freed memory in the heap serves the next step's
temporaries from pages already mapped."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

# mallopt's parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD = 32 * 2**20  # glibc's largest: blocks up to 32 MiB come from the heap
TRIM_THRESHOLD = 2**30  # hand back only a free gigabyte at the heap's top
TOP_PAD = 256 * 2**20  # grow the heap in steps of this much beyond each request

_kept = False


def keep_freed_memory() -> bool:
    """Sets glibc's malloc to keep freed blocks for reuse (once per process); returns
    whether it could (False off glibc: macOS, musl). The numbers a run computes do not
    change, only where their memory comes from; the process's resident size stays at its
    peak rather than shrinking between steps."""
    global _kept
    if _kept:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settings = ((M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD),
                (M_TOP_PAD, TOP_PAD))  # fmt: skip
    _kept = all(mallopt(param, value) == 1 for param, value in settings)
    return _kept
