"""MLflow-native records: the dataset is an input of the runs that collected and used it,
the world model is a logged model that loads back by its models:/ URI, pipeline runs carry
system metrics unless switched off."""

from __future__ import annotations

import json

import pytest
from mlflow.exceptions import MlflowException

from mbrl_cli.tracking import store
from tests.conftest import TINY


def test_dataset_inputs_logged_model_and_system_metrics(cli, client, monkeypatch) -> None:
    # a tiny run in a warm process lasts ~0.6 s: the monitor samples well within it
    monkeypatch.setenv("MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL", "0.1")
    result = cli("run", "quickstart", *TINY, "--json", "--experiment", "native-records")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    children = {
        r.data.tags["mbrl.stage"]: r
        for r in client.search_runs(
            [client.get_run(summary["run_id"]).info.experiment_id],
            f"tags.`mlflow.parentRunId` = '{summary['run_id']}'",
        )
    }
    # the dataset: an input of collect ("collected") and fit-model ("training"), one digest
    inputs = {}
    for stage in ("collect", "fit-model"):
        [entry] = client.get_run(children[stage].info.run_id).inputs.dataset_inputs
        inputs[stage] = (entry.dataset.digest, [t.value for t in entry.tags])
        assert json.loads(entry.dataset.profile)["transitions"] == 200
    assert inputs["collect"][0] == inputs["fit-model"][0]
    assert inputs["collect"][1] == ["collected"] and inputs["fit-model"][1] == ["training"]
    # the world model: a logged model of the fit-model run, READY
    model_uri = summary["artifacts"]["model:logged"]
    model = client.get_logged_model(model_uri.removeprefix("models:/"))
    assert model.source_run_id == children["fit-model"].info.run_id
    assert model.model_type == "mbrl-world-model" and str(model.status).endswith("READY")
    # params: the sections the runs read, not the whole schema (config.yaml has it all)
    params = client.get_run(summary["run_id"]).data.params
    assert {"plan.horizon", "model.mlp.ensemble", "collect.steps", "env.id", "seed"} <= set(params)
    assert not [k for k in params if k.startswith(("actor.", "dream.", "model.tdmpc."))]
    fit_params = children["fit-model"].data.params
    assert "model.lr" in fit_params and not [k for k in fit_params if k.startswith("plan.")]
    # system metrics on the pipeline run
    metrics = client.get_run(summary["run_id"]).data.metrics
    assert "system/cpu_utilization_percentage" in metrics
    assert "system/system_memory_usage_megabytes" in metrics
    # and the logged model loads back by its URI as well as by runs:/
    for given in (model_uri, summary["artifacts"]["model"]):
        loaded = cli("evaluate", "quickstart", *TINY, "evaluate.policy=planner", "--model", given)
        assert loaded.exit_code == 0, loaded.stderr


def test_system_metrics_switch_off(cli, client, monkeypatch) -> None:
    monkeypatch.setenv("MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL", "1")
    result = cli("run", "quickstart", *TINY, "system_metrics=false", "collect.policy=random",
                 "evaluate.policy=random", "--json")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    metrics = client.get_run(json.loads(result.stdout)["run_id"]).data.metrics
    assert not [k for k in metrics if k.startswith("system/")]


def test_a_lost_race_to_insert_a_shared_dataset_is_retried_a_few_times(monkeypatch) -> None:
    """Two sweep trials logging the dataset they share at once: the server's insert of the
    loser fails on the unique key (seen on a busy machine); its retry links the winner's."""
    monkeypatch.setattr(store, "LOCK_BACKOFF_S", (0.0, 0.0))
    race = MlflowException(
        "BAD_REQUEST: (sqlite3.IntegrityError) UNIQUE constraint failed: "
        "datasets.experiment_id, datasets.name, datasets.digest"
    )
    calls: list[str] = []

    class Client:
        def __init__(self, losses: int) -> None:
            self.losses = losses

        def log_inputs(self, run_id: str, datasets: list) -> str:
            calls.append(run_id)
            if len(calls) <= self.losses:
                raise race
            return "linked"

    assert store._RetryingClient(Client(losses=1)).log_inputs("run", datasets=[]) == "linked"
    assert len(calls) == 2
    calls.clear()
    with pytest.raises(MlflowException, match="UNIQUE constraint"):  # a real duplicate
        store._RetryingClient(Client(losses=100)).log_inputs("run", datasets=[])
    assert len(calls) == store.RACE_RETRIES

    class Missing:
        def log_inputs(self, run_id: str, datasets: list) -> None:
            calls.append(run_id)
            raise MlflowException("RESOURCE_DOES_NOT_EXIST: run 'run' not found")

    calls.clear()
    with pytest.raises(MlflowException, match="not found"):  # any other error: no retry
        store._RetryingClient(Missing()).log_inputs("run", datasets=[])
    assert len(calls) == 1
