"""Shared fixtures: one sqlite MLflow store per test session (a fresh one costs ~7 s)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
# A fixed thread count: runs in one test session compute alike, whatever else is running;
# the test workers (pytest-xdist, -n in pyproject) share the cores rather than each taking all.
# The workers inherit the controller's environment: what the user set is remembered apart
# from what this file sets, or each worker would take every core.
_USER_THREADS = os.environ.setdefault(
    "MBRL_TESTS_USER_THREADS", os.environ.get("OMP_NUM_THREADS", "")
)
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
os.environ["OMP_NUM_THREADS"] = _USER_THREADS or str(
    max(1, len(os.sched_getaffinity(0)) // _WORKERS)
)
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import pytest  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

# quickstart's own pipeline (seed data, fit, plan-evaluate) at a tiny size
TINY = ["collect.seed_steps=200", "loop.env_steps=200", "evaluate.episodes=1", "plan.samples=64",
        "plan.elites=8", "plan.iterations=2", "plan.horizon=5",
        "model.mlp.max_epochs=3"]  # fmt: skip
RANDOM = ["collect.policy=random", "evaluate.policy=random"]


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", help="run slow learning checks")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: pass --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def tracking_uri(tmp_path_factory: pytest.TempPathFactory) -> str:
    return f"sqlite:///{tmp_path_factory.mktemp('store') / 'mlflow.db'}"


@pytest.fixture(scope="session")
def client(tracking_uri: str):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=tracking_uri)


@pytest.fixture()
def cli(tracking_uri: str):
    """Invokes `mbrl ARGS... --tracking-uri <session store>` in-process."""
    from mbrl_cli.cli import app

    runner = CliRunner()

    def invoke(*args: str, store: bool = True):
        full = [*args, "--tracking-uri", tracking_uri] if store else list(args)
        return runner.invoke(app, full, catch_exceptions=False)

    return invoke


def client_beside(tracking_uri: str):
    """A client on a store that a child process may be creating at this moment: two
    processes migrating one fresh sqlite file collide (duplicate column), so it goes
    through mbrl's store, which creates and migrates the file under a lock."""
    from mbrl_cli.tracking import TrackingStore

    return TrackingStore(tracking_uri).client


def running_runs(client) -> list:
    experiments = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(experiments, filter_string="attributes.status = 'RUNNING'")


def wait_for_runs(client, experiment_name: str, ready, process, timeout: float = 120.0):
    """Polls the store until `ready(runs)` holds; fails if `process` exits first."""
    deadline = time.time() + timeout
    while True:
        experiment = client.get_experiment_by_name(experiment_name)
        runs = client.search_runs([experiment.experiment_id]) if experiment else []
        if ready(runs):
            return experiment
        assert time.time() < deadline and process.poll() is None
        time.sleep(0.3)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture()
def mlflow_server(tmp_path: Path):
    port = _free_port()
    env = dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
            "--backend-store-uri",
            f"sqlite:///{tmp_path / 'server.db'}",
            "--artifacts-destination",
            str(tmp_path / "server-artifacts"),
        ],  # fmt: skip
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        if not wait_for_http(f"{url}/health", server):
            pytest.fail("mlflow server did not become healthy")
        yield url
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)


def wait_for_http(url: str, process: subprocess.Popen, timeout_s: float = 120) -> bool:
    """Polls until `url` answers 200; False if the process died or time ran out."""
    deadline = time.time() + timeout_s
    while time.time() < deadline and process.poll() is None:
        try:
            with urllib.request.urlopen(url, timeout=2) as reply:
                if reply.status == 200:
                    return True
        except OSError:
            pass
        time.sleep(0.5)
    return False


@contextlib.contextmanager
def mounted_tmpfs(folder: Path, options: str):
    """A tmpfs mounted at `folder` (root only: the test is skipped with the reason else)."""
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                             capture_output=True)  # fmt: skip
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs ({options}) here: {mounted.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)
