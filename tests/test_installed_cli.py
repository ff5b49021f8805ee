"""The installed `mbrl` command in a subprocess, against the default store and a server."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from mlflow.tracking import MlflowClient

from tests.conftest import TINY

MBRL = shutil.which("mbrl", path=str(Path(sys.executable).parent)) or shutil.which("mbrl")


def _mbrl(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    assert MBRL, "the mbrl command is not installed"
    return subprocess.run(
        [MBRL, *args], cwd=cwd, capture_output=True, text=True, timeout=300, env=env
    )


def test_installed_command_uses_the_default_store_under_runs(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    done = _mbrl("run", "quickstart", *TINY, "--json", cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)  # stdout is exactly one JSON object
    assert (tmp_path / "runs" / "mlflow.db").is_file()
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'runs' / 'mlflow.db'}")
    run = client.get_run(summary["run_id"])
    assert run.info.status == "FINISHED"
    assert run.info.artifact_uri.startswith((tmp_path / "runs").resolve().as_uri())


def test_installed_command_prints_the_run_id_alone(tmp_path: Path) -> None:
    done = _mbrl("collect", "quickstart", "collect.policy=random", "collect.steps=50", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.strip()) == 32 and "\n" not in done.stdout.strip()


def test_quickstart_against_a_real_mlflow_server(tmp_path: Path, mlflow_server: str) -> None:
    done = _mbrl(
        "run", "quickstart", *TINY, "--json", "--tracking-uri", mlflow_server, cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    client = MlflowClient(tracking_uri=mlflow_server)
    parent = client.get_run(summary["run_id"])
    assert parent.info.status == "FINISHED"
    assert parent.data.params["env.id"] == "Pendulum-v1"
    children = client.search_runs(
        [parent.info.experiment_id],
        filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'",
    )
    assert len(children) == 3
    evaluate = next(c for c in children if c.data.tags["mbrl.stage"] == "evaluate")
    assert "eval/return_mean" in evaluate.data.metrics
    assert [a.path for a in client.list_artifacts(parent.info.run_id)] == ["config.yaml"]
    assert not (tmp_path / "runs").exists()  # nothing written to the default store


def test_a_non_editable_install_finds_presets_and_pipelines(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[1]
    wheels, site = tmp_path / "wheels", tmp_path / "site"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(root), "--no-deps", "-q", "-w", str(wheels)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = next(wheels.glob("mbrl_cli-*.whl"))  # the distribution mbrl-cli
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site),
         str(wheel)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert installed.returncode == 0, installed.stderr[-2000:]
    probe = (
        "import mbrl_cli, sys; from mbrl_cli.config import list_presets;"
        "from mbrl_cli.envs.derive import resolve_task_config;"
        "from mbrl_cli.pipeline.spec import load_pipeline;"
        "assert mbrl_cli.__file__.startswith(sys.argv[1]), mbrl_cli.__file__;"
        "names = [p.name for p in list_presets()]; assert 'quickstart' in names, names;"
        "load_pipeline(resolve_task_config('quickstart')[0].pipeline); print(len(names))"
    )
    env = dict(os.environ, PYTHONPATH=str(site))
    done = subprocess.run([sys.executable, "-c", probe, str(site)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
