"""Torch's threads come from the cores this process may use, shared with the other mbrl
runs on the machine; OMP_NUM_THREADS decides when set; doctor says when cores are shared."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from mbrl_cli import threads
from mbrl_cli.doctor import check_cores


@pytest.fixture()
def another_run(tmp_path: Path):
    """A process whose command line is that of `mbrl run ...` (it only sleeps)."""
    script = tmp_path / "mbrl"
    script.write_text("#!/bin/sh\nsleep 30\n")
    script.chmod(0o755)
    process = subprocess.Popen([str(script), "run", "quickstart"])
    deadline = time.time() + 10
    while process.pid not in threads.other_mbrl_runs() and time.time() < deadline:
        time.sleep(0.05)
    yield process
    process.kill()
    process.wait()


def test_omp_num_threads_decides_when_set(monkeypatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    plan = threads.plan_threads()
    assert (plan.threads, plan.source) == (3, "OMP_NUM_THREADS")


def test_runs_sharing_the_cores_each_get_their_share(monkeypatch, another_run) -> None:
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
    others = threads.other_mbrl_runs()  # the other test worker may start and end runs too
    assert another_run.pid in others
    monkeypatch.setattr(threads, "other_mbrl_runs", lambda: others)
    # never below one thread, however many runs share the cores (a busy machine)
    assert threads.plan_threads().threads == max(1, 4 // (len(others) + 1))
    monkeypatch.setattr(threads, "other_mbrl_runs", lambda: [])
    assert threads.plan_threads().threads == 4


def test_only_computing_mbrl_commands_count() -> None:
    assert threads._is_computing_mbrl(["/venv/bin/python3", "/venv/bin/mbrl", "run", "x"])
    assert threads._is_computing_mbrl(["python", "-m", "mbrl_cli", "fit-model", "x"])
    assert not threads._is_computing_mbrl(["/venv/bin/python3", "/venv/bin/mbrl", "ui"])
    assert not threads._is_computing_mbrl(["/venv/bin/python3", "/venv/bin/mbrl", "sweep", "x"])
    assert not threads._is_computing_mbrl(["python", "train.py", "run"])


def test_doctor_says_when_other_runs_share_the_cores(another_run) -> None:
    check = check_cores()
    assert check.warning and "oversubscribed" in check.detail
    assert check.ok  # a busy machine is nothing to repair: doctor still passes
    assert str(another_run.pid) in check.detail
