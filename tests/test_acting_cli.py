"""plan, train-actor and evaluate --actor as commands, chained through run URIs."""

from __future__ import annotations

import json

import pytest

TINY_MODEL = ["model.kind=mlp", "model.hidden=32", "model.layers=2", "model.mlp.max_epochs=2"]
TINY_PLAN = ["plan.samples=32", "plan.elites=4", "plan.iterations=2", "plan.horizon=5",
             "plan.policy_samples=0"]  # fmt: skip


@pytest.fixture(scope="module")
def reacher_model(tracking_uri):
    from typer.testing import CliRunner

    from mbrl_cli.cli import app

    runner = CliRunner()
    store = ["--tracking-uri", tracking_uri, "--json"]
    data = json.loads(runner.invoke(app, ["collect", "quickstart", "env.id=Reacher-v5",
                                          "collect.policy=random", "collect.steps=300",
                                          *store]).stdout)  # fmt: skip
    fitted = runner.invoke(app, ["fit-model", "quickstart", "env.id=Reacher-v5", *TINY_MODEL,
                                 "--dataset", data["artifacts"]["dataset"], *store])  # fmt: skip
    return data["artifacts"]["dataset"], json.loads(fitted.stdout)["artifacts"]["model"]


def test_plan_acts_by_planning_and_draws_the_goal_picture(cli, client, reacher_model) -> None:
    _, model_uri = reacher_model
    result = cli("plan", "quickstart", "env.id=Reacher-v5", *TINY_MODEL, *TINY_PLAN,
                 "plan.use_value=false", "--model", model_uri, "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    run = client.get_run(json.loads(result.stdout)["run_id"])
    for key in ("plan/ms_per_action", "plan/imagined_return", "plan/real_return",
                "plan/model_evaluations_per_action", "plan/return_mean"):  # fmt: skip
        assert key in run.data.metrics, key
    # every candidate is scored in batched calls: samples x horizon x iterations (+ the mean)
    assert run.data.metrics["plan/model_evaluations_per_action"] == 2 * 32 * 5 + 5
    plots = [a.path for a in client.list_artifacts(run.info.run_id, "plots")]
    assert plots == ["plots/plan_paths.png"]


def test_value_on_without_a_value_is_exit_2(cli, reacher_model) -> None:
    _, model_uri = reacher_model
    result = cli("plan", "quickstart", "env.id=Reacher-v5", *TINY_MODEL, "plan.use_value=true",
                 "--model", model_uri)  # fmt: skip
    assert result.exit_code == 2
    assert "plan.use_value" in result.stderr


def test_train_actor_then_evaluate_the_actor_alone(cli, client, reacher_model) -> None:
    data_uri, model_uri = reacher_model
    trained = cli("train-actor", "quickstart", "env.id=Reacher-v5", *TINY_MODEL,
                  "actor.updates=5", "actor.hidden=32", "actor.horizon=5",
                  "--model", model_uri, "--dataset", data_uri, "--json")  # fmt: skip
    assert trained.exit_code == 0, trained.output
    summary = json.loads(trained.stdout)
    metrics = client.get_run(summary["run_id"]).data.metrics
    assert "actor/imagined_return" in metrics and "actor/critic_loss" in metrics
    evaluated = cli("evaluate", "quickstart", "env.id=Reacher-v5", "evaluate.episodes=2",
                    "--actor", summary["artifacts"]["actor"], "--json")  # fmt: skip
    assert evaluated.exit_code == 0, evaluated.output
    run = client.get_run(json.loads(evaluated.stdout)["run_id"])
    assert run.data.params["evaluate.policy"] == "actor"
    assert "eval/return_mean" in run.data.metrics
    # quickstart runs its episodes side by side; the actor's mean action is deterministic,
    # so one at a time gives the same returns (each action went to its own episode)
    assert run.data.params["evaluate.batched"] == "true"
    alone = cli("evaluate", "quickstart", "env.id=Reacher-v5", "evaluate.episodes=2",
                "evaluate.batched=false", "--actor", summary["artifacts"]["actor"],
                "--json")  # fmt: skip
    alone_metrics = json.loads(alone.stdout)["metrics"]
    for key in ("eval/return_mean", "eval/return_std"):
        assert alone_metrics[key] == pytest.approx(run.data.metrics[key], rel=1e-4, abs=1e-4)
    # the actor's critic serves as the planner's value
    planned = cli("plan", "quickstart", "env.id=Reacher-v5", *TINY_MODEL, *TINY_PLAN,
                  "plan.use_value=true", "--model", model_uri, "--actor",
                  summary["artifacts"]["actor"])  # fmt: skip
    assert planned.exit_code == 0, planned.output
