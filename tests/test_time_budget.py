"""Every run says where its wall time went, in parts that add up to it."""

from __future__ import annotations

import json

import pytest

from mbrl_cli.pipeline.budget import PARTS
from tests.conftest import TINY


def _parts(metrics: dict[str, float]) -> float:
    return sum(metrics[f"time/{part}_s"] for part in PARTS)


def test_a_pipeline_run_logs_its_time_budget_summing_to_the_wall_time(cli, client) -> None:
    result = cli("run", "quickstart", *TINY, "--json")
    assert result.exit_code == 0, result.output
    metrics = client.get_run(json.loads(result.stdout)["run_id"]).data.metrics
    wall = metrics["time/wall_s"]
    assert all(metrics[f"time/{part}_s"] >= 0 for part in PARTS)
    for part in ("collect", "fit", "evaluate", "tracking"):
        assert metrics[f"time/{part}_s"] > 0, part
    assert metrics["time/actor_s"] == 0  # quickstart trains no actor
    assert _parts(metrics) == pytest.approx(wall, rel=0.05)
    assert metrics["time/real_steps_per_s"] == pytest.approx(200 / wall, rel=1e-6)
    assert "time " in result.stderr and "fit " in result.stderr  # the share line


def test_a_stage_run_alone_logs_its_time_budget_too(cli, client) -> None:
    result = cli("collect", "quickstart", "collect.policy=random", "collect.steps=300", "--json")
    assert result.exit_code == 0, result.output
    metrics = client.get_run(json.loads(result.stdout)["run_id"]).data.metrics
    assert metrics["time/collect_s"] > 0 and metrics["time/fit_s"] == 0
    assert _parts(metrics) == pytest.approx(metrics["time/wall_s"], rel=0.05)
