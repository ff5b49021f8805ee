"""Sweeps (local and Ray executors), failed and interrupted trials, compare, ui."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.artifacts import download_artifacts
from mlflow.tracking import MlflowClient

from mbrl_cli.sweep.grid import parse_grid, split_values
from mbrl_cli.tracking.tags import REUSED_FROM as REUSED_TAG
from tests.conftest import TINY, _free_port, wait_for_http, wait_for_runs

GRID = ["plan.horizon=2,3", "plan.method=mppi,cem", "seed=0"]
SWEPT = [w for w in TINY if not w.startswith("plan.horizon=")]  # the grid sets the horizon


def _sweep_children(client: MlflowClient, sweep_id: str) -> list:
    parent = client.get_run(sweep_id)
    return client.search_runs(
        [parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{sweep_id}'"
    )


def test_grid_words_split_at_top_level_commas_only() -> None:
    assert split_values("1,2,3") == ["1", "2", "3"]
    assert split_values("[1,2],[3,4]") == ["[1,2]", "[3,4]"]
    assert split_values("{a: 1, b: 2}") == ["{a: 1, b: 2}"]
    axes = parse_grid(["plan.horizon=1,5", "env.id=Pendulum-v1"])
    assert [a.values for a in axes] == [("1", "5"), ("Pendulum-v1",)]


def _check_sweep(client: MlflowClient, sweep_id: str, artifacts_uri: str | None = None) -> None:
    parent = client.get_run(sweep_id)
    assert parent.info.status == "FINISHED" and parent.data.tags["mbrl.kind"] == "sweep"
    children = _sweep_children(client, sweep_id)
    assert len(children) == 4 and {c.info.status for c in children} == {"FINISHED"}
    cells = {(c.data.params["plan.horizon"], c.data.params["plan.method"]) for c in children}
    assert cells == {("2", "mppi"), ("2", "cem"), ("3", "mppi"), ("3", "cem")}
    for child in children:
        assert child.data.tags["mbrl.sweep_id"] == sweep_id
        cell = json.loads(child.data.tags["mbrl.sweep_cell"])
        assert cell == {"plan.horizon": child.data.params["plan.horizon"],
                        "plan.method": child.data.params["plan.method"]}  # fmt: skip
        assert child.data.params["seed"] == "0"
        assert "final/eval_return_mean" in child.data.metrics
    names = {a.path for a in client.list_artifacts(sweep_id)}
    assert {"summary.csv", "summary.png"} <= names
    local = download_artifacts(run_id=sweep_id, artifact_path="summary.csv",
                               tracking_uri=artifacts_uri)  # fmt: skip
    rows = list(csv.DictReader(Path(local).read_text().splitlines()))
    assert len(rows) == 4 and all(r["finished"] == "1" for r in rows)
    assert {"final/eval_return_mean_ci_low", "final/eval_return_mean_ci_high"} <= set(rows[0])


def test_local_sweep_records_a_parent_four_children_and_a_summary(
    cli, client, tracking_uri, tmp_path
) -> None:
    result = cli("sweep", "quickstart", *SWEPT, *GRID, "--workers", "2", "--json",
                 "--experiment", "sweep-local")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["trials"] == 4 and summary["failed"] == 0
    _check_sweep(client, summary["run_id"], tracking_uri)
    assert "95% CI" in result.stderr
    names = {c.info.run_name for c in _sweep_children(client, summary["run_id"])}
    assert names == {f"horizon={h} method={m}" for h in (2, 3) for m in ("mppi", "cem")}

    compared = cli("compare", summary["run_id"], "--out", str(tmp_path / "cmp"))
    assert compared.exit_code == 0, compared.stderr
    assert "config differences" in compared.stderr and "plan.method" in compared.stderr
    assert (tmp_path / "cmp" / "compare.png").is_file()
    rows = list(csv.DictReader((tmp_path / "cmp" / "compare.csv").read_text().splitlines()))
    assert len(rows) == 4 and set(rows[0]) >= {"plan.horizon", "plan.method"}

    # --json: the same cells on stdout; without --out, a folder per comparison
    with contextlib.chdir(tmp_path):
        as_json = cli("compare", summary["run_id"][:8], "--json")
        two_trials = cli("compare", *_child_ids(client, summary)[:2])
    assert as_json.exit_code == 0 and two_trials.exit_code == 0, as_json.stderr

    found = json.loads(as_json.stdout)
    assert len(found["runs"]) == 4 and found["differing_keys"] == ["plan.horizon", "plan.method"]
    assert [c["finished"] for c in found["cells"]] == [1, 1, 1, 1]
    folders = {Path(f).parent.name for f in found["files"]}
    assert folders == {summary["run_id"][:8]}
    assert len(list((tmp_path / "runs" / "compare").iterdir())) == 2  # nothing overwritten


def _child_ids(client, summary: dict) -> list[str]:
    return [c.info.run_id for c in _sweep_children(client, summary["run_id"])]


def test_failed_trials_are_recorded_and_counted_in_the_exit_status(cli, client) -> None:
    # plan.horizon=0 is invalid; evaluate.policy=actor has no actor to act from
    grid = ["plan.horizon=3,0", "evaluate.policy=random,actor"]
    result = cli("sweep", "quickstart", *SWEPT, *grid, "--json", "--experiment", "sweep-fail")
    assert result.exit_code == 3, result.stderr
    summary = json.loads(result.stdout)
    children = _sweep_children(client, summary["run_id"])
    by_cell = {(c.data.params["plan.horizon"], c.data.params["evaluate.policy"]): c
               for c in children}  # fmt: skip
    assert by_cell["3", "random"].info.status == "FINISHED"
    for cell in (("0", "random"), ("3", "actor"), ("0", "actor")):
        assert by_cell[cell].info.status == "FAILED"
    assert "plan.horizon" in by_cell["0", "random"].data.tags["mbrl.error"]
    assert "evaluate.policy=actor" in by_cell["3", "actor"].data.tags["mbrl.error"]
    assert "3 of 4 trials did not finish" in result.stderr


def test_ray_sweep_logs_to_a_real_mlflow_server(mlflow_server: str, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    done = subprocess.run(
        [sys.executable, "-m", "mbrl_cli", "sweep", "quickstart", *SWEPT, *GRID,
         "--executor", "ray", "--workers", "2", "--tracking-uri", mlflow_server, "--json"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
        env=dict(os.environ, RAY_ENABLE_UV_RUN_RUNTIME_ENV="0"),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout)
    assert "ray executor" in done.stderr
    _check_sweep(MlflowClient(mlflow_server), summary["run_id"], mlflow_server)


def test_ray_with_a_remote_cluster_refuses_a_sqlite_store(cli) -> None:
    pytest.importorskip("ray")
    result = cli("sweep", "quickstart", "seed=0,1", "--executor", "ray",
                 "--ray-address", "ray://10.0.0.1:10001")  # fmt: skip
    assert result.exit_code == 2
    assert "http://" in result.stderr


def test_offline_sweep_reuses_one_fitted_model(cli, client) -> None:
    small = ["collect.steps=300", "model.updates=20", "model.hidden=32", "evaluate.episodes=1",
             "plan.samples=32", "plan.iterations=1"]  # fmt: skip
    grid = ["plan.horizon=2,3", "plan.use_value=true,false"]
    result = cli("sweep", "pendulum-offline", *small, *grid, "--json", "--experiment", "offline")
    assert result.exit_code == 0, result.stderr
    trials = _sweep_children(client, json.loads(result.stdout)["run_id"])
    assert len(trials) == 4
    fits = []
    for trial in trials:
        (fit,) = client.search_runs(
            [trial.info.experiment_id],
            f"tags.`mlflow.parentRunId` = '{trial.info.run_id}' "
            "and tags.`mbrl.stage` = 'fit-model'",
        )
        fits.append(fit)
    # one model fitted (by the first trial, or earlier in this store) serves all four
    sources = {f.data.tags.get(REUSED_TAG, f.info.run_id) for f in fits}
    assert len(sources) == 1
    assert sum(REUSED_TAG in f.data.tags for f in fits) >= 3


def test_ctrl_c_stops_a_sweep_and_marks_unfinished_trials_killed(tmp_path: Path) -> None:
    tracking_uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    longer = [w for w in TINY if not w.startswith("loop.env_steps")] + ["loop.env_steps=2000"]
    sweep = subprocess.Popen(
        [sys.executable, "-m", "mbrl_cli", "sweep", "quickstart", *longer,
         "seed=0,1,2", "--workers", "1", "--tracking-uri", tracking_uri,
         "--experiment", "sweep-interrupt"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    client = MlflowClient(tracking_uri)
    started = lambda runs: any(r.data.tags.get("mbrl.sweep_trial") == "0" for r in runs)  # noqa: E731
    experiment = wait_for_runs(client, "sweep-interrupt", started, sweep)
    time.sleep(2)
    sweep.send_signal(signal.SIGINT)
    sweep.communicate(timeout=120)
    assert sweep.returncode == 130
    runs = client.search_runs([experiment.experiment_id])
    trials = [r for r in runs if "mbrl.sweep_trial" in r.data.tags
              and r.data.tags.get("mbrl.kind") == "pipeline"]  # fmt: skip
    assert sorted(r.data.tags["mbrl.sweep_trial"] for r in trials) == ["0", "1", "2"]
    assert {r.info.status for r in trials} == {"KILLED"}
    assert not [r for r in runs if r.info.status == "RUNNING"]


def test_ui_serves_the_store_on_loopback(tmp_path: Path) -> None:
    port = _free_port()
    ui = subprocess.Popen([sys.executable, "-m", "mbrl_cli", "ui", "--port", str(port)],
                          cwd=tmp_path, stdout=subprocess.PIPE, text=True,
                          start_new_session=True)  # fmt: skip
    try:
        url = ui.stdout.readline().strip()
        assert url == f"http://127.0.0.1:{port}"
        assert wait_for_http(url, ui)
    finally:
        os.killpg(ui.pid, signal.SIGTERM)
        ui.wait(timeout=30)


# three loop passes with a checkpoint after each collect, so a kill lands mid-trial
RESUMABLE = [*(w for w in TINY if not w.startswith("loop.env_steps=")), "loop.env_steps=500",
             "collect.steps=100", "checkpoint.every=100"]  # fmt: skip


def _wait_for_trial_checkpoint(client: MlflowClient, experiment: str, process) -> str:
    """The run id of the first trial past its second checkpoint."""
    checkpointed = lambda runs: any(  # noqa: E731
        r.data.tags.get("mbrl.last_checkpoint", "").startswith("ckpt-000002") for r in runs
    )
    found = wait_for_runs(client, experiment, checkpointed, process, timeout=300)
    runs = client.search_runs([found.experiment_id], "tags.`mbrl.last_checkpoint` LIKE 'ckpt-%'")
    return next(r.info.run_id for r in runs if "mbrl.sweep_trial" in r.data.tags)


def _trial_process(sweep_trial: str):
    """The `mbrl run` process of the trial tagged `mbrl.sweep_trial=<sweep_trial>`."""
    import psutil

    for process in psutil.process_iter(["cmdline"]):
        cmdline = process.info["cmdline"] or []
        if "mbrl_cli" in cmdline and "run" in cmdline and sweep_trial in cmdline:
            return process
    raise AssertionError(f"no process for {sweep_trial}")


def test_a_trial_whose_process_dies_is_retried_from_its_last_checkpoint(tmp_path: Path) -> None:
    """The OOM killer (a SIGKILL) takes a trial: the sweep resumes its run from its last
    checkpoint, the trial finishes as if never stopped, and the summary counts the retry."""
    tracking_uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "mbrl_cli", "sweep", "quickstart", *RESUMABLE, "seed=0",
         "--tracking-uri", tracking_uri, "--experiment", "retry", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    client = MlflowClient(tracking_uri)
    run_id = _wait_for_trial_checkpoint(client, "retry", sweep)
    _trial_process("mbrl.sweep_trial=0").kill()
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

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0},
                      enable_token_auth=False)  # fmt: skip
    try:
        nodes = [cluster.add_node(num_cpus=2) for _ in range(2)]
        cluster.wait_for_nodes()
        env = dict(os.environ, RAY_ENABLE_UV_RUN_RUNTIME_ENV="0")
        sweep = subprocess.Popen(
            [sys.executable, "-m", "mbrl_cli", "sweep", "quickstart", *RESUMABLE, "seed=0",
             "--executor", "ray", "--ray-address", cluster.address, "--workers", "1",
             "--tracking-uri", mlflow_server, "--experiment", "lost-node", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env,
        )  # fmt: skip
        client = MlflowClient(mlflow_server)
        run_id = _wait_for_trial_checkpoint(client, "lost-node", sweep)
        ancestors = {p.pid for p in _trial_process("mbrl.sweep_trial=0").parents()}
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
        [sys.executable, "-m", "mbrl_cli", "run", "quickstart", *RESUMABLE, "seed=0",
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
