"""The stage cache: matching stages are served from a FINISHED run's artifacts."""

from __future__ import annotations

import json

from mbrl_cli.tracking.tags import REUSED_FROM as REUSED_TAG

OFFLINE = ["collect.steps=300", "model.updates=20", "model.hidden=32", "evaluate.episodes=1",
           "plan.samples=32", "plan.iterations=1", "plan.horizon=3"]  # fmt: skip


def _stages(client, run_id: str) -> dict:
    parent = client.get_run(run_id)
    children = client.search_runs(
        [parent.info.experiment_id], f"tags.mlflow.parentRunId = '{run_id}'"
    )
    return {r.data.tags["mbrl.stage"]: r for r in children}


def test_reuse_serves_unchanged_stages_and_force_reruns(cli, tmp_path) -> None:
    """In a store of its own: another test's stages of the same config would be served."""
    from mlflow.tracking import MlflowClient

    own_store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(own_store)

    def run(*extra: str) -> dict:
        result = cli("run", "pendulum-offline", *OFFLINE, *extra, "--json",
                     "--experiment", "cache", "--tracking-uri", own_store, store=False)  # fmt: skip
        assert result.exit_code == 0, result.stderr
        return json.loads(result.stdout)

    first = run("--reuse")
    assert not any(REUSED_TAG in r.data.tags for r in _stages(client, first["run_id"]).values())
    second = run("--reuse")
    stages = _stages(client, second["run_id"])
    origin = _stages(client, first["run_id"])
    for stage in ("collect", "fit-model", "evaluate"):
        assert stages[stage].data.tags[REUSED_TAG] == origin[stage].info.run_id
    assert second["metrics"]["final/eval_return_mean"] == first["metrics"]["final/eval_return_mean"]
    assert second["artifacts"]["model"] == f"runs:/{origin['fit-model'].info.run_id}/model"

    # another horizon: the data and the model are the same, the evaluation is new
    third = run("--reuse", "plan.horizon=2")
    stages = _stages(client, third["run_id"])
    assert stages["fit-model"].data.tags[REUSED_TAG] == origin["fit-model"].info.run_id
    assert REUSED_TAG not in stages["evaluate"].data.tags

    forced = run("--force")
    assert not any(REUSED_TAG in r.data.tags for r in _stages(client, forced["run_id"]).values())
    assert forced["metrics"]["final/eval_return_mean"] == first["metrics"]["final/eval_return_mean"]


def test_a_single_stage_reuses_its_match(cli, client) -> None:
    collected = json.loads(cli("collect", "pendulum-offline", *OFFLINE, "--json").stdout)
    dataset = collected["artifacts"]["dataset"]
    fits = [
        json.loads(cli("fit-model", "pendulum-offline", *OFFLINE, "--dataset", dataset,
                       "--reuse", "--json").stdout)
        for _ in range(2)
    ]  # fmt: skip
    second = client.get_run(fits[1]["run_id"])
    assert second.data.tags[REUSED_TAG] == fits[0]["run_id"]
    assert fits[1]["artifacts"]["model"] == fits[0]["artifacts"]["model"]
