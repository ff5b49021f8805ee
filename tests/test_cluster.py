"""Runs on a cluster: checkpoints that travel through the tracking server, one writer per
run across machines, and sweep trials retried when their process or node dies."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from mbrl_cli.tracking import TrackingStore
from mbrl_cli.tracking.compare import metric_differences, run_tree_metrics
from tests.conftest import TINY, client_beside, wait_for_runs
from tests.test_faults import RESUMABLE, _finish, _mbrl


def test_a_run_killed_on_one_machine_resumes_on_another_through_the_server(
    mlflow_server: str, tmp_path: Path
) -> None:
    """Checkpoints go to the tracking server's artifact store too: a second working
    directory with no checkpoint files of its own (another node) resumes the killed run
    from there, to the same metrics as a run never stopped."""
    from mlflow.tracking import MlflowClient

    node_a, node_b = tmp_path / "node-a", tmp_path / "node-b"
    node_a.mkdir()
    node_b.mkdir()
    args = ("run", "quickstart", *RESUMABLE, "--experiment", "moving")
    reference = _mbrl(*args, uri=mlflow_server, cwd=node_b)
    victim = _mbrl(*args, "--run-name", "victim", uri=mlflow_server, cwd=node_a)
    client = MlflowClient(mlflow_server)
    deadline = time.monotonic() + 240
    while True:
        assert victim.poll() is None, victim.stderr.read()[-2000:] if victim.stderr else ""
        assert time.monotonic() < deadline
        marked = [r for e in client.search_experiments() for r in client.search_runs(
            [e.experiment_id], "tags.`mbrl.last_checkpoint` LIKE 'ckpt-000002%' "
            "and attributes.run_name = 'victim'")]  # fmt: skip
        if marked:
            break
        time.sleep(0.2)
    killed = marked[0].info.run_id
    # another machine (no shared lock file) may not write it meanwhile: the lease says who does
    victim.send_signal(signal.SIGSTOP)  # alive, holding its lease, but not finishing meanwhile
    second = _mbrl("run", "--resume", killed, uri=mlflow_server, cwd=node_b)
    _, refused = second.communicate(timeout=120)
    assert second.returncode == 2 and "is being written by pid" in refused, refused[-2000:]
    assert "Downloading" not in refused  # no progress bars of MLflow's in the terminal
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    reference_id = _finish(reference)
    assert not list((node_b / "runs" / "checkpoints").glob(f"{killed}/ckpt-*"))  # none here
    assert _finish(_mbrl("run", "--resume", killed, uri=mlflow_server, cwd=node_b)) == killed
    store = TrackingStore(mlflow_server)
    assert store.run_status(killed) == "FINISHED"
    assert store.get_run(killed).tags["mbrl.resumed_from"].startswith("ckpt-")
    assert (
        metric_differences(run_tree_metrics(store, reference_id), run_tree_metrics(store, killed))
        == []
    )
    assert "checkpoint" not in {a.path for a in client.list_artifacts(killed)}  # done: removed


def test_a_writer_lease_is_taken_over_only_when_its_holder_is_gone(client) -> None:
    """Machines share no lock file: the lease tag decides. A live holder elsewhere keeps
    it; a dead holder on this machine, or a lease that ran out, is taken over."""
    import socket

    from mbrl_cli.errors import UserError
    from mbrl_cli.pipeline.writer import RunLease

    experiment = client.create_experiment("lease")
    run_id = client.create_run(experiment).info.run_id
    store = TrackingStore(client.tracking_uri)

    def held_by(holder: str, seconds_left: float) -> None:
        lease = {"holder": holder, "until": time.time() + seconds_left}
        client.set_tag(run_id, "mbrl.writer_lease", json.dumps(lease))

    held_by("pid 4242 on another-node", 60)
    with pytest.raises(UserError, match="being written by pid 4242 on another-node"):
        RunLease(store, run_id).acquire()
    dead = subprocess.Popen(["true"])
    dead.wait()
    for holder, left in [(f"pid {dead.pid} on {socket.gethostname()}", 60),
                         ("pid 4242 on another-node", -1), (None, 0)]:  # fmt: skip
        if holder is None:  # a tag edited by hand is no lease
            client.set_tag(run_id, "mbrl.writer_lease", "not a lease")
        else:
            held_by(holder, left)
        lease = RunLease(store, run_id)
        lease.acquire()
        assert (
            json.loads(client.get_run(run_id).data.tags["mbrl.writer_lease"])["holder"] == lease.me
        )
        lease.release()
        assert "mbrl.writer_lease" not in client.get_run(run_id).data.tags
    store.close()
    client.set_terminated(run_id)  # the session store's other tests expect no RUNNING run


# three loop passes with a checkpoint after each collect, so a kill lands mid-trial
SWEPT_RESUMABLE = [*(w for w in TINY if not w.startswith("loop.env_steps=")), "loop.env_steps=500",
             "collect.steps=100", "checkpoint.every=100"]  # fmt: skip


def _wait_for_trial_checkpoint(client: MlflowClient, experiment: str, process) -> str:
    """The run id of the first trial past its second checkpoint."""
    checkpointed = lambda runs: any(  # noqa: E731
        r.data.tags.get("mbrl.last_checkpoint", "").startswith("ckpt-000002") for r in runs
    )
    found = wait_for_runs(client, experiment, checkpointed, process, timeout=300)
    runs = client.search_runs([found.experiment_id], "tags.`mbrl.last_checkpoint` LIKE 'ckpt-%'")
    return next(r.info.run_id for r in runs if "mbrl.sweep_trial" in r.data.tags)


def _trial_process(client: MlflowClient, run_id: str):
    """The `mbrl run` process writing trial run `run_id`: a trial of this test's sweep (its
    parent run), not one of a sweep another test worker runs at the same moment."""
    import psutil

    sweep_run = client.get_run(run_id).data.tags["mlflow.parentRunId"]
    for process in psutil.process_iter(["cmdline"]):
        cmdline = process.info["cmdline"] or []
        if "mbrl_cli" in cmdline and "run" in cmdline and sweep_run in cmdline:
            return process
    raise AssertionError(f"no process writes trial {run_id}")


def test_a_trial_whose_process_dies_is_retried_from_its_last_checkpoint(tmp_path: Path) -> None:
    """The OOM killer (a SIGKILL) takes a trial: the sweep resumes its run from its last
    checkpoint, the trial finishes as if never stopped, and the summary counts the retry."""
    tracking_uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "mbrl_cli", "sweep", "quickstart", *SWEPT_RESUMABLE, "seed=0",
         "--tracking-uri", tracking_uri, "--experiment", "retry", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    client = client_beside(tracking_uri)
    run_id = _wait_for_trial_checkpoint(client, "retry", sweep)
    _trial_process(client, run_id).kill()
    out, err = sweep.communicate(timeout=300)
    assert sweep.returncode == 0, err[-3000:]
    assert "trial 0 lost" in err and "resuming run" in err
    summary = json.loads(out)
    assert summary["retries"] == 1 and summary["failed"] == 0
    trial = client.get_run(run_id)
    assert trial.info.status == "FINISHED"
    assert trial.data.tags["mbrl.resumed_from"].startswith("ckpt-")
    assert client.get_run(summary["run_id"]).data.metrics["sweep/trial_retries"] == 1


def test_a_ray_trial_whose_node_is_lost_resumes_on_another_node(
    mlflow_server: str, tmp_path: Path
) -> None:
    """A Ray cluster of two worker nodes on this machine (each trial in a folder of its own,
    as on its own disk) and a real tracking server: the node running a trial goes down
    mid-trial; the trial resumes from its last checkpoint on the other node and ends with
    the metrics of a run never stopped."""
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    from mbrl_cli.tracking import TrackingStore
    from mbrl_cli.tracking.compare import metric_differences, run_tree_metrics

    head = {"num_cpus": 0, "include_dashboard": False}  # trials go to the two worker nodes
    cluster = Cluster(initialize_head=True, head_node_args=head, enable_token_auth=False)
    try:
        nodes = [cluster.add_node(num_cpus=2) for _ in range(2)]
        cluster.wait_for_nodes()
        env = dict(os.environ, RAY_ENABLE_UV_RUN_RUNTIME_ENV="0")
        sweep = subprocess.Popen(
            [sys.executable, "-m", "mbrl_cli", "sweep", "quickstart", *SWEPT_RESUMABLE, "seed=0",
             "--executor", "ray", "--ray-address", cluster.address, "--workers", "1",
             "--tracking-uri", mlflow_server, "--experiment", "lost-node", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env,
        )  # fmt: skip
        client = MlflowClient(mlflow_server)
        run_id = _wait_for_trial_checkpoint(client, "lost-node", sweep)
        ancestors = {p.pid for p in _trial_process(client, run_id).parents()}
        (lost,) = [n for n in nodes if ancestors & {
            info.process.pid for infos in n.all_processes.values() for info in infos}]  # fmt: skip
        cluster.remove_node(lost, allow_graceful=False)
        out, err = sweep.communicate(timeout=400)
    finally:
        cluster.shutdown()
    assert sweep.returncode == 0, err[-3000:]
    assert "trial 0 lost" in err
    summary = json.loads(out)
    assert summary["retries"] == 1
    trial = client.get_run(run_id)
    assert trial.info.status == "FINISHED"
    assert trial.data.tags["mbrl.resumed_from"].startswith("ckpt-")
    reference = subprocess.run(
        [sys.executable, "-m", "mbrl_cli", "run", "quickstart", *SWEPT_RESUMABLE, "seed=0",
         "--tracking-uri", mlflow_server, "--experiment", "lost-node"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
        env=dict(os.environ, OMP_NUM_THREADS="2", MKL_NUM_THREADS="2"),  # as the trial had
    )  # fmt: skip
    assert reference.returncode == 0, reference.stderr[-2000:]
    store = TrackingStore(mlflow_server)
    reference_id = reference.stdout.strip().splitlines()[-1]
    assert (
        metric_differences(run_tree_metrics(store, reference_id), run_tree_metrics(store, run_id))
        == []
    )


def test_a_checkpoint_copy_that_failed_is_made_good_by_the_next(tmp_path: Path) -> None:
    """The server away during one upload: the next push sends the chunks the copy lacks,
    so the copy's LATEST never names a checkpoint whose replay is not all there."""
    from mbrl_cli.loop.state import LoopState
    from mbrl_cli.pipeline.checkpoint import Position, RunCopy, write_checkpoint
    from tests.systems import linear_episodes

    class FlakyRun:
        def __init__(self) -> None:
            self.there: set[str] = set()
            self.away = True

        def list_artifacts(self, folder: str) -> list[str]:
            return []

        def log_files(self, root: Path, files: list[Path], under: str) -> None:
            if self.away:
                raise ConnectionError("server away")
            self.there |= {f"{under}/{p.relative_to(root).as_posix()}" for p in files}

        def delete_artifacts(self, path: str) -> bool:
            self.there = {p for p in self.there if not p.startswith(path)}
            return True

    run, root = FlakyRun(), tmp_path / "ckpt"
    copy = RunCopy(run, root)  # type: ignore[arg-type]
    state = LoopState.fresh(0)
    replay = linear_episodes(2, 10)
    state.produce("dataset", replay, "collect")
    first = write_checkpoint(root, state, Position(1), metric_counts={}, last_metrics={})
    with pytest.raises(ConnectionError):
        copy.push(first)
    run.away = False
    replay.extend(linear_episodes(2, 10, seed=1))
    second = write_checkpoint(root, state, Position(2), metric_counts={}, last_metrics={})
    copy.push(second)
    chunks = {p.name for p in (root / "chunks").glob("*.npz")}
    assert len(chunks) == 2 and {f"checkpoint/chunks/{c}" for c in chunks} <= run.there
    assert "checkpoint/LATEST" in run.there and "checkpoint/ckpt-000002/state.json" in run.there
