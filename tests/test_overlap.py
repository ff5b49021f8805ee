"""In-loop evaluations overlapped with training (`evaluate.overlap`): a worker process on a
snapshot of the model, its results logged at the real-step counts they measure."""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import pytest

from mbrl_cli.loop.background import BackgroundWork
from mbrl_cli.threads import split_for_overlap
from mbrl_cli.tracking import TrackingStore
from mbrl_cli.tracking.compare import metric_differences, run_tree_metrics
from tests.conftest import TINY
from tests.test_faults import _finish, _mbrl

# four passes of a TD-MPC loop, an evaluation after each fit, a checkpoint after each pass
TDMPC = [*TINY, "loop.env_steps=400", "collect.steps=100", "evaluate.every=100",
         "model.updates=10", "model.hidden=64", "checkpoint.every=100"]  # fmt: skip


def test_background_work_hands_results_back_in_order_and_keeps_what_it_is_told() -> None:
    work = BackgroundWork(threads=1)
    got: list[float] = []
    try:
        for key, value in enumerate([4.0, 9.0, 16.0]):
            work.submit(key, math.sqrt, value, got.append)
        work.wait(keep=lambda key: key == 2)
        assert got == [2.0, 3.0] and work.pending in ([2], [])
        work.wait()
        assert got == [2.0, 3.0, 4.0] and work.pending == []
        work.submit("bad", math.sqrt, -1.0, got.append)
        with pytest.raises(ValueError, match="math domain error"):
            work.wait()
    finally:
        work.close()


def _pid_after(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def test_two_workers_take_two_jobs_at_once_and_results_still_come_back_in_order() -> None:
    work = BackgroundWork(threads=1, workers=2)
    got: list[tuple[str, int]] = []
    try:
        for key in ("first", "second"):
            work.submit(key, _pid_after, 1.0, lambda pid, key=key: got.append((key, pid)))
        work.wait()
    finally:
        work.close()
    assert [key for key, _ in got] == ["first", "second"]
    assert got[0][1] != got[1][1] != os.getpid()  # each on a worker of its own


def test_the_threads_split_gives_two_single_threaded_workers_only_on_two_threads() -> None:
    assert split_for_overlap(2) == (1, 1, 2)  # 2 cores: both evaluate while the loop waits
    assert split_for_overlap(1) == (1, 1, 2)  # forced on one core: single-threaded all
    assert split_for_overlap(3) == (2, 1, 1)  # a loop of 2 OpenMP threads: no third process
    assert split_for_overlap(8) == (4, 4, 1)


def test_overlapped_evaluations_log_what_in_process_ones_do_and_resume_when_killed(
    tmp_path: Path,
) -> None:
    """One thread each (the loop's and the worker's), so the float sums are the same: every
    metric history equal, evaluations included, and the time parts still add up. A run
    killed right after a checkpoint that names the evaluation still running on the model it
    holds measures it again on resume and logs it once."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    inline = _finish(_mbrl("run", "pendulum-tdmpc", *TDMPC, "evaluate.overlap=false", uri=uri))
    overlap = [*TDMPC, "evaluate.overlap=true"]
    victim = _mbrl("run", "pendulum-tdmpc", *overlap, uri=uri)
    checkpoints = tmp_path / "checkpoints"
    deadline = time.monotonic() + 240
    while not (found := list(checkpoints.glob("*/ckpt-000002/state.json"))):
        assert victim.poll() is None, victim.stderr.read()[-2000:] if victim.stderr else ""
        assert time.monotonic() < deadline
        time.sleep(0.05)
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    state = json.loads(found[0].read_text())
    assert state["pending_evaluations"] == [state["env_steps"] - 100]  # after that pass's fit
    killed = found[0].parent.parent.name
    assert _finish(_mbrl("run", "--resume", killed, uri=uri)) == killed
    store = TrackingStore(uri)
    assert store.run_status(killed) == "FINISHED"
    assert (
        metric_differences(run_tree_metrics(store, inline), run_tree_metrics(store, killed)) == []
    )
    run = store.get_run(killed)
    assert run.tags["mbrl.eval_overlap"] == (
        "on: 1 thread(s) for the loop, 2 worker(s) of 1 for evaluations"
    )
    assert "mbrl.eval_overlap" not in store.get_run(inline).tags
    history = store.metric_history(killed, "eval/return_mean")
    assert [point.step for point in history] == [200, 300, 400]
    steps = [point.step for point in store.metric_history(inline, "eval/return_mean")]
    assert steps == [200, 300, 400]


def test_overlap_and_device_take_auto_on_the_command_line(cli) -> None:
    """Decided when the run starts (from the machine), not derived from the task."""
    result = cli("config", "show", "pendulum-tdmpc", "evaluate.overlap=auto", "device=auto",
                 store=False)  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "overlap: auto" in result.output
    refused = cli("config", "show", "pendulum-tdmpc", "evaluate.overlap=sometimes", store=False)
    assert refused.exit_code == 2 and "evaluate.overlap" in refused.output
