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
from tests.conftest import TINY, _free_port, client_beside, wait_for_http, wait_for_runs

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
    client = client_beside(tracking_uri)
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
