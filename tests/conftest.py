"""Shared fixtures: one sqlite MLflow store per test session (a fresh one costs ~7 s)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import pytest  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

# quickstart's own pipeline (seed data, fit, plan-evaluate) at a tiny size
TINY = ["collect.seed_steps=200", "loop.env_steps=200", "evaluate.episodes=1", "plan.samples=64",
        "plan.elites=8", "plan.iterations=2", "model.mlp.max_epochs=3"]  # fmt: skip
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


def running_runs(client) -> list:
    experiments = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(experiments, filter_string="attributes.status = 'RUNNING'")
