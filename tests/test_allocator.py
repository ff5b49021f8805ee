"""Freed memory kept for reuse: a plan's temporaries stop costing page faults."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mbrl_cli import allocator

# Plan-sized temporaries ([2, 3000, 256] floats, 6 MB: a batched plan's Q layers are
# [2, 7000, 256]), made and freed layer by layer as a plan step makes them.
FAULTS_OF_A_PLAN_LOOP = """
import resource, sys, torch
if sys.argv[1] == "keep":
    from mbrl_cli.allocator import keep_freed_memory
    assert keep_freed_memory()
x, w = torch.randn(2, 3000, 256), torch.randn(2, 256, 256)
def step():
    h = x
    for _ in range(3):
        h = torch.nn.functional.layer_norm(torch.nn.functional.silu(torch.bmm(h, w)), (256,))
for _ in range(5):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _page_faults(mode: str) -> int:
    done = subprocess.run([sys.executable, "-c", FAULTS_OF_A_PLAN_LOOP, mode],
                          capture_output=True, text=True, check=True)  # fmt: skip
    return int(done.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_kept_memory_serves_the_next_steps_temporaries_without_page_faults() -> None:
    kept = _page_faults("keep")
    returned = _page_faults("default")
    assert kept <= 100, kept  # the warm-up's pages serve every later step
    assert returned > 1000, returned  # glibc as it comes: fresh pages step after step


def test_it_says_no_where_there_is_no_glibc(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(allocator, "_kept", False)
    monkeypatch.setattr(allocator.sys, "platform", "darwin")
    assert allocator.keep_freed_memory() is False
