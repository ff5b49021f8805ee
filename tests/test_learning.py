"""The online pipelines really learn (tiny budgets here; full figures in benchmarks/)."""

from __future__ import annotations

import json

from tests.conftest import running_runs


def test_quickstart_learns_pendulum_and_beats_random(cli, client) -> None:
    result = cli("run", "quickstart", "evaluate.episodes=3", "--json", "--experiment", "learn")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    learned = summary["metrics"]["final/eval_return_mean"]

    random = cli(
        "evaluate", "quickstart", "evaluate.episodes=3", "evaluate.policy=random", "--json"
    )
    baseline = json.loads(random.stdout)["metrics"]["eval/return_mean"]
    assert baseline < -900  # a random policy never swings the pendulum up
    assert learned > -400 and learned > baseline + 500

    parent = client.get_run(summary["run_id"])
    assert parent.data.metrics["final/real_steps"] == 600
    children = client.search_runs(
        [parent.info.experiment_id], f"tags.mlflow.parentRunId = '{summary['run_id']}'"
    )
    stages = {c.data.tags["mbrl.stage"]: c for c in children}
    assert set(stages) == {"collect", "fit-model", "evaluate"}
    history = client.get_metric_history(stages["collect"].info.run_id, "collect/return_mean")
    assert [m.step for m in history] == [200, 400, 600]  # steps are real env steps
    # Collection plans one step at a time (its latency); the evaluation's three episodes
    # run side by side, one batched plan per step.
    assert stages["collect"].data.metrics["plan/ms_per_action"] > 0
    evaluated = stages["evaluate"].data.metrics
    assert evaluated["plan/ms_per_step"] > 0 and "plan/ms_per_action" not in evaluated
    assert evaluated["plan/episodes_per_step"] == 3
    assert running_runs(client) == []
