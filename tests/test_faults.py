"""Runs that survive faults and reproduce exactly: resume, reproduce, guards, concurrency."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mbrl_cli.pipeline.checkpoint import latest_checkpoint, load_checkpoint
from mbrl_cli.tracking import TrackingStore
from mbrl_cli.tracking.compare import metric_differences, run_tree_metrics
from tests.conftest import TINY, mounted_tmpfs, running_runs

# three loop passes with a checkpoint after each collect, so a kill lands mid-run
RESUMABLE = [*TINY, "loop.env_steps=500", "collect.steps=100", "checkpoint.every=100"]


def _mbrl(*args: str, uri: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    command = [sys.executable, "-m", "mbrl_cli", *args, "--tracking-uri", uri]
    return subprocess.Popen(command, env=env, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, **kwargs)  # fmt: skip


def _finish(process: subprocess.Popen, timeout: float = 300) -> str:
    out, err = process.communicate(timeout=timeout)
    assert process.returncode == 0, err[-2000:]
    return out.strip().splitlines()[-1]


def test_sigkill_then_resume_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    reference = _finish(_mbrl("run", "quickstart", *RESUMABLE, uri=uri))
    victim = _mbrl("run", "quickstart", *RESUMABLE, uri=uri)
    checkpoints = tmp_path / "checkpoints"
    deadline = time.monotonic() + 240
    while not list(checkpoints.glob("*/ckpt-000002")):
        assert victim.poll() is None, victim.stderr.read()[-2000:] if victim.stderr else ""
        assert time.monotonic() < deadline
        time.sleep(0.1)
    time.sleep(1.0)  # into the next stage, so metrics beyond the checkpoint are in the store
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    (killed,) = [p.name for p in checkpoints.iterdir()]
    store = TrackingStore(uri)
    assert store.run_status(killed) == "RUNNING"
    resumed = _finish(_mbrl("run", "--resume", killed, uri=uri))
    assert resumed == killed  # the same MLflow run goes on
    assert store.run_status(killed) == "FINISHED"
    assert store.get_run(killed).tags["mbrl.resumed_from"].startswith("ckpt-")
    # every metric's whole history equal: nothing logged twice, nothing missing
    assert (
        metric_differences(run_tree_metrics(store, reference), run_tree_metrics(store, killed))
        == []
    )
    assert not (checkpoints / killed).exists()  # a finished run keeps no checkpoint
    again = _mbrl("run", "--resume", killed, uri=uri)
    again.communicate(timeout=120)
    assert again.returncode == 2  # nothing left to resume


def test_reproduce_reports_identical_metrics(cli, client) -> None:
    # two evaluation episodes side by side (quickstart's evaluate.batched): batched
    # planning is as reproducible as one episode at a time, and its timing is no metric
    # to compare
    first = json.loads(
        cli(
            "run", "quickstart", *TINY, "evaluate.episodes=2", "--json", "--experiment", "repro"
        ).stdout
    )
    result = cli("reproduce", first["run_id"], "--json")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["identical"] and summary["reproduces"] == first["run_id"]
    assert summary["run_id"] != first["run_id"]
    assert "identical" in result.stderr
    tags = client.get_run(summary["run_id"]).data.tags
    assert tags["mbrl.reproduces"] == first["run_id"]


def test_reproduce_lists_what_differs(cli, monkeypatch) -> None:
    first = json.loads(cli("run", "quickstart", *TINY, "--json", "--experiment", "repro").stdout)
    from mbrl_cli.pipeline import engine

    real = engine.seed_everything
    monkeypatch.setattr(engine, "seed_everything", lambda seed: real(seed + 1))
    result = cli("reproduce", first["run_id"])
    assert result.exit_code == 1
    assert "differ" in result.stderr
    assert "logged on" not in result.stderr  # the same CPU


def test_reproduce_warns_that_the_run_was_logged_on_another_cpu(cli, monkeypatch) -> None:
    """Floats round differently between CPUs: a re-run elsewhere says so before it compares."""
    from mbrl_cli.pipeline import provenance

    first = json.loads(cli("run", "quickstart", *TINY, "--json", "--experiment", "repro").stdout)
    logged_on = provenance.cpu_name()
    monkeypatch.setattr(provenance, "cpu_name", lambda: "Another CPU 9000")
    result = cli("reproduce", first["run_id"])
    said = " ".join(result.stderr.split())  # the console wraps long lines
    assert f"logged on {logged_on}, this is Another CPU 9000" in said
    assert result.exit_code == 0  # only the name differs here: the numbers still equal


def test_one_seed_gives_bitwise_identical_metric_histories(cli, tracking_uri) -> None:
    runs = [json.loads(cli("run", "quickstart", *TINY, "seed=3", "--json").stdout)["run_id"]
            for _ in range(2)]  # fmt: skip
    store = TrackingStore(tracking_uri)
    first, second = (run_tree_metrics(store, r) for r in runs)
    assert metric_differences(first, second) == []
    assert set(first) == {"pipeline", "collect", "fit-model", "evaluate"}
    other = json.loads(cli("run", "quickstart", *TINY, "seed=4", "--json").stdout)["run_id"]
    assert metric_differences(first, run_tree_metrics(store, other)) != []


def test_nan_loss_fails_the_run_and_keeps_a_loadable_checkpoint(cli, client, tracking_uri) -> None:
    result = cli(
        "run", "pendulum-tdmpc", "collect.seed_steps=200", "loop.env_steps=400",
        "collect.steps=100", "evaluate.episodes=1", "model.updates=20", "model.lr=1.0",
        "model.grad_clip=1e9", "plan.samples=32", "plan.iterations=1", "checkpoint.every=100",
        "--experiment", "nan-guard",
    )  # fmt: skip
    assert result.exit_code == 1
    assert "model loss is nan at update" in result.stderr and "model.lr" in result.stderr
    experiment = client.get_experiment_by_name("nan-guard")
    runs = client.search_runs([experiment.experiment_id])
    assert {r.info.status for r in runs} == {"FAILED"}
    parent = next(r for r in runs if r.data.tags.get("mbrl.kind") == "pipeline")
    folder = latest_checkpoint(Path(parent.data.tags["mbrl.checkpoint_dir"]))
    assert folder is not None
    restored = load_checkpoint(folder, "cpu")
    assert restored.state.env_steps == 200 and len(restored.state.artifacts["dataset"]) > 0


def test_a_kill_while_writing_a_checkpoint_leaves_the_last_one(tmp_path, monkeypatch) -> None:
    from mbrl_cli.data import Episodes
    from mbrl_cli.loop.state import LoopState
    from mbrl_cli.pipeline import checkpoint
    from mbrl_cli.pipeline.checkpoint import Position, write_checkpoint
    from tests.systems import linear_episodes

    state = LoopState.fresh(0)
    state.produce("dataset", linear_episodes(2, 10), "collect")
    state.env_steps = 10
    write_checkpoint(tmp_path, state, Position(1), metric_counts={}, last_metrics={})
    state.env_steps = 20

    def power_cut(*args) -> None:
        raise OSError(errno.EIO, "power cut")

    monkeypatch.setattr(checkpoint.os, "rename", power_cut)
    with pytest.raises(OSError):
        write_checkpoint(tmp_path, state, Position(2), metric_counts={}, last_metrics={})
    restored = load_checkpoint(latest_checkpoint(tmp_path), "cpu")
    assert restored.state.env_steps == 10 and restored.position == Position(1)
    assert isinstance(restored.state.artifacts["dataset"], Episodes)


def test_a_checkpoint_renamed_but_never_pointed_at_is_replaced(tmp_path) -> None:
    """A writer killed between renaming ckpt-N into place and moving LATEST to it leaves a
    folder nothing points at; the resumed run's checkpoint N takes its place."""
    from mbrl_cli.loop.state import LoopState
    from mbrl_cli.pipeline.checkpoint import Position, write_checkpoint
    from tests.systems import linear_episodes

    state = LoopState.fresh(0)
    state.produce("dataset", linear_episodes(2, 10), "collect")
    state.env_steps = 10
    write_checkpoint(tmp_path, state, Position(1), metric_counts={}, last_metrics={})
    orphan = tmp_path / "ckpt-000002"
    orphan.mkdir()
    (orphan / "half.bin").write_bytes(b"left by a killed writer")
    state.env_steps = 20
    written = write_checkpoint(tmp_path, state, Position(2), metric_counts={}, last_metrics={})
    assert written.folder == orphan and not (orphan / "half.bin").exists()
    assert load_checkpoint(latest_checkpoint(tmp_path), "cpu").state.env_steps == 20


def test_a_tampered_pipeline_checkpoint_is_refused(tmp_path) -> None:
    from mbrl_cli.errors import UserError
    from mbrl_cli.loop.state import LoopState
    from mbrl_cli.pipeline.checkpoint import Position, write_checkpoint
    from tests.systems import linear_episodes

    state = LoopState.fresh(0)
    state.produce("dataset", linear_episodes(2, 10), "collect")
    written = write_checkpoint(tmp_path, state, Position(), metric_counts={}, last_metrics={})
    (chunk,) = (tmp_path / "chunks").glob("*.npz")
    chunk.write_bytes(chunk.read_bytes()[:-10])
    with pytest.raises(UserError, match="digest"):
        load_checkpoint(written.folder, "cpu")


def test_a_second_checkpoint_writes_only_the_new_episodes(tmp_path) -> None:
    """The replay is copied append-only: a checkpoint adds one chunk with the episodes new
    since the last one, leaves the older chunks as they were, and a resumed run goes on
    appending to the same chunks."""
    import numpy as np

    from mbrl_cli.loop.state import LoopState
    from mbrl_cli.pipeline.checkpoint import Position, write_checkpoint
    from tests.systems import linear_episodes

    state = LoopState.fresh(0)
    replay = linear_episodes(2, 10)
    state.produce("dataset", replay, "collect")
    first = write_checkpoint(tmp_path, state, Position(1), metric_counts={}, last_metrics={})
    (old_chunk,) = (tmp_path / "chunks").glob("*.npz")
    before = old_chunk.stat()
    replay.extend(linear_episodes(3, 10, seed=1))
    second = write_checkpoint(tmp_path, state, Position(2), metric_counts={}, last_metrics={})
    new_chunks = [p for p in second.new_files if p.parent.name == "chunks"]
    assert len(new_chunks) == 1 and new_chunks[0] != old_chunk
    assert old_chunk in first.new_files and old_chunk not in second.new_files
    assert old_chunk.stat().st_mtime_ns == before.st_mtime_ns  # not rewritten
    restored = load_checkpoint(second.folder, "cpu").state.artifacts["dataset"]
    assert len(restored) == 5
    assert all(np.array_equal(a["observations"], b["observations"])
               for a, b in zip(restored, replay, strict=True))  # fmt: skip
    restored.extend(linear_episodes(1, 10, seed=2))  # the resumed run collects on
    state.artifacts["dataset"] = restored
    third = write_checkpoint(tmp_path, state, Position(3), metric_counts={}, last_metrics={})
    assert len([p for p in third.new_files if p.parent.name == "chunks"]) == 1
    assert len(list((tmp_path / "chunks").glob("*.npz"))) == 3
    assert len(load_checkpoint(third.folder, "cpu").state.artifacts["dataset"]) == 6


def test_disk_full_while_writing_an_artifact_fails_cleanly(cli, client, monkeypatch) -> None:
    from mbrl_cli.models.checkpoint import ModelCheckpoint

    def full(self, directory) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ModelCheckpoint, "save", full)
    result = cli("run", "quickstart", *TINY, "--experiment", "disk-full")
    assert result.exit_code == 1
    assert "writing artifact 'model' failed (No space left on device)" in result.stderr
    experiment = client.get_experiment_by_name("disk-full")
    runs = client.search_runs([experiment.experiment_id])
    assert {r.info.status for r in runs} == {"FAILED"}
    collect = next(r for r in runs if r.data.tags.get("mbrl.stage") == "collect")
    monkeypatch.undo()
    from mlflow.artifacts import download_artifacts

    from mbrl_cli.data import Episodes

    local = download_artifacts(run_id=collect.info.run_id, artifact_path="dataset",
                               tracking_uri=client._tracking_client.tracking_uri)  # fmt: skip
    assert len(Episodes.load(Path(local))) > 0  # logged before the failure, still whole


def test_four_concurrent_runs_into_one_sqlite_store_lose_nothing(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'fresh' / 'mlflow.db'}"  # a store none of them has created
    processes = [
        _mbrl("run", "quickstart", *TINY, "collect.policy=random", "evaluate.policy=random",
              f"seed={seed}", "--json", uri=uri)
        for seed in range(4)
    ]  # fmt: skip
    summaries = [json.loads(_finish(p)) for p in processes]
    store = TrackingStore(uri)
    trees = [run_tree_metrics(store, s["run_id"]) for s in summaries]
    for summary, tree in zip(summaries, trees, strict=True):
        assert store.run_status(summary["run_id"]) == "FINISHED"
        assert set(tree) == {"pipeline", "collect", "fit-model", "evaluate"}
        assert "final/eval_return_mean" in tree["pipeline"]
    # the same pipeline logs the same number of values per metric whatever its seed
    counts = [{(w, k): len(v) for w, run in t.items() for k, v in run.items()} for t in trees]
    assert all(c == counts[0] for c in counts)
    assert running_runs(store.client) == []


def test_doctor_passes_here_and_names_a_fix_when_rendering_fails(cli, monkeypatch) -> None:
    result = cli("doctor")
    assert result.exit_code == 0, result.stderr
    for check in ("torch", "mujoco render", "gymnasium-robotics", "tracking store", "determinism"):
        assert check in result.stderr
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    result = cli("doctor")
    assert result.exit_code == 1
    assert "FAIL" in result.stderr and "apt-get install" in result.stderr


def test_a_run_being_written_cannot_be_resumed_by_a_second_process(tmp_path: Path) -> None:
    """One writer per run: a resume while the run's own process is alive is refused,
    naming it; once that process is gone (SIGKILL), a resume takes the run over."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    long = [*RESUMABLE, "loop.env_steps=20000"]  # still running when the resume comes
    started: list[subprocess.Popen] = []
    try:
        writer = _mbrl("run", "quickstart", *long, uri=uri)
        started.append(writer)
        checkpoints = tmp_path / "checkpoints"
        deadline = time.monotonic() + 240
        while not list(checkpoints.glob("*/ckpt-000001")):
            assert writer.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        (run_id,) = [p.name for p in checkpoints.iterdir()]
        second = _mbrl("run", "--resume", run_id, uri=uri)
        started.append(second)
        _, err = second.communicate(timeout=120)
        assert second.returncode == 2
        assert f"run {run_id} is being written by pid {writer.pid}" in err
        assert "Traceback" not in err
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        takeover = _mbrl("run", "--resume", run_id, uri=uri)
        started.append(takeover)
        store = TrackingStore(uri)
        while "mbrl.resumed_from" not in store.get_run(run_id).tags:  # it holds the run now
            assert takeover.poll() is None and time.monotonic() < deadline + 120
            time.sleep(0.2)
    finally:
        for process in started:  # none may outlive the test
            if process.poll() is None:
                process.kill()
                process.wait()


@pytest.fixture()
def small_disk(tmp_path: Path):
    with mounted_tmpfs(tmp_path / "small-disk", "size=3m") as folder:
        yield folder


def test_a_full_disk_fails_the_run_in_one_line_and_keeps_the_last_checkpoint(small_disk) -> None:
    """The store, its artifacts and the checkpoints share a 3 MB disk that fills up: the
    command exits 1 naming what was being written, with no traceback; the last checkpoint
    written whole still loads; what was logged before stays readable."""
    uri = f"sqlite:///{small_disk / 'mlflow.db'}"
    process = _mbrl("run", "quickstart", *TINY, "loop.env_steps=600", "collect.steps=200",
                    "checkpoint.every=100", uri=uri)  # fmt: skip
    _, err = process.communicate(timeout=300)
    assert process.returncode == 1, err[-2000:]
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: run ") and "writing " in last and "failed" in last
    (folder,) = (small_disk / "checkpoints").iterdir()
    assert not list(folder.glob(".ckpt-*"))  # no half-written checkpoint left behind
    restored = load_checkpoint(latest_checkpoint(folder), "cpu")
    assert restored.state.env_steps > 0
    # space again: the next command marks whatever the full disk left RUNNING as FAILED
    subprocess.run(["mount", "-o", "remount,size=32m", str(small_disk)], check=True)
    listed = _mbrl("runs", uri=uri)
    listed.communicate(timeout=120)
    assert listed.returncode == 0
    store = TrackingStore(uri)
    stages = {run.stage: run for run in store.child_runs(folder.name)}
    assert "collect/return_mean" in stages["collect"].metrics  # logged before the disk filled
    assert {run.status for run in [store.get_run(folder.name), *stages.values()]} == {"FAILED"}
    store.close()


def test_scratch_folders_of_killed_processes_are_removed_by_the_next_store(tracking_uri) -> None:
    import tempfile

    dead = subprocess.Popen(["true"])  # a pid whose process is gone
    dead.wait()
    left = Path(tempfile.gettempdir()) / f"mbrl-{dead.pid}-leftover"
    alive = Path(tempfile.gettempdir()) / f"mbrl-{os.getpid()}-in-use"
    left.mkdir(exist_ok=True)
    alive.mkdir(exist_ok=True)
    TrackingStore(tracking_uri).close()
    assert not left.exists() and alive.exists()
    alive.rmdir()


def test_a_failure_the_store_could_not_take_is_recorded_by_the_next_command(
    cli, client, monkeypatch
) -> None:
    """A full disk can hold the store too: the failing run notes its failure in its lock
    file, and the next mbrl command against the store marks the runs FAILED."""
    from mbrl_cli.stages import STAGES
    from mbrl_cli.tracking.store import RunLog

    def disk_full(ctx) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def store_full(self, status: str = "FINISHED") -> None:
        raise OSError("database or disk is full")

    monkeypatch.setitem(STAGES, "evaluate", STAGES["evaluate"].__class__(
        "evaluate", disk_full, "fills the disk"))  # fmt: skip
    monkeypatch.setattr(RunLog, "finish", store_full)
    result = cli("run", "quickstart", *TINY, "--experiment", "unrecorded")
    assert result.exit_code == 1
    assert "marks them FAILED" in " ".join(result.stderr.split())
    experiment = client.get_experiment_by_name("unrecorded")
    assert {r.info.status for r in client.search_runs([experiment.experiment_id])} == {"RUNNING"}
    monkeypatch.undo()  # space again
    result = cli("runs", "--limit", "1")
    assert result.exit_code == 0 and "marked FAILED" in result.stderr
    runs = client.search_runs([experiment.experiment_id])
    assert {r.info.status for r in runs} == {"FAILED"}
    root = next(r for r in runs if "mlflow.parentRunId" not in r.data.tags)
    assert "No space left on device" in root.data.tags["mbrl.error"]
    assert "marked FAILED" not in cli("runs", "--limit", "1").stderr  # once


def test_a_new_store_is_a_copy_of_the_migrated_schema_with_its_own_default_experiment(
    tmp_path, monkeypatch
) -> None:
    """MLflow migrates a new sqlite file step by step (seconds); mbrl migrates one template
    per machine and copies it. The copy is a full store: its default experiment is its own."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("MBRL_CACHE_DIR", str(cache))
    stores = [TrackingStore(f"sqlite:///{tmp_path / name / 'mlflow.db'}") for name in "ab"]
    (template,) = cache.glob("mlflow-*.db")
    for store, name in zip(stores, "ab", strict=True):
        default = store.client.get_experiment("0")
        assert default.name == "Default" and str(template.parent) not in default.artifact_location
        run = store.start_run(store.experiment_id(f"exp-{name}"), "run")
        run.log_metrics({"x": 1.0}, step=0)
        run.finish()
        assert store.get_run(run.run_id).metrics == {"x": 1.0}
        store.close()
    # a cache that cannot be written: the store is migrated in place, as MLflow does it
    monkeypatch.setenv("MBRL_CACHE_DIR", str(template))  # a file, not a folder
    store = TrackingStore(f"sqlite:///{tmp_path / 'c' / 'mlflow.db'}")
    assert store.client.get_experiment("0").name == "Default"
    store.close()
