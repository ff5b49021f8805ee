"""A model kind is a class behind the world-model interface and one registry line: a kind
defined here, in the tests, is fitted, dreamed with and planned on by the same stages."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from mbrl_cli.models import MODEL_KINDS
from mbrl_cli.models.interface import WorldModel
from tests.conftest import TINY


class LinearWorldModel(WorldModel):
    """The latent is the observation; next latent and reward are linear in (z, a)."""

    kind = "linear"
    sequence_length = 1

    def __init__(self, cfg, spec) -> None:
        super().__init__()
        self.latent_dim = spec.obs_shape[0]
        self.action_dim = spec.action_dim
        self.net = nn.Linear(self.latent_dim + self.action_dim, self.latent_dim + 1)

    def initial_latent(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.float()

    def imagine_step(self, latent, action):
        out = self.net(torch.cat([latent, action], -1))
        return latent + out[:, :-1], out[:, -1]

    def loss(self, batch):
        obs, actions = batch["obs"].float(), batch["actions"].float()
        nxt, reward = self.imagine_step(obs[:, 0], actions[:, 0])
        dynamics = ((nxt - obs[:, 1]) ** 2).mean()
        reward_loss = ((reward - batch["rewards"][:, 0].float()) ** 2).mean()
        return dynamics + reward_loss, {"dynamics_loss": float(dynamics.detach())}


@pytest.fixture()
def linear_kind(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(MODEL_KINDS, "linear", LinearWorldModel)


def test_a_kind_defined_outside_the_package_is_fitted_and_planned_on(
    cli, client, linear_kind
) -> None:
    result = cli("run", "pendulum-pets", *TINY, "model.kind=linear", "model.updates=30",
                 "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    parent = client.get_run(json.loads(result.stdout)["run_id"])
    assert parent.data.params["model.kind"] == "linear"
    children = client.search_runs(
        [parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'"
    )
    stages = {c.data.tags["mbrl.stage"]: c for c in children}
    assert stages["fit-model"].data.metrics["model/updates"] == 30
    assert "model/dynamics_loss" in stages["fit-model"].data.metrics
    assert stages["evaluate"].data.metrics["plan/ms_per_action"] > 0


def test_a_kind_defined_outside_the_package_dreams(cli, client, linear_kind) -> None:
    result = cli("run", "pendulum-diagnostics", "collect.steps=400", "model.kind=linear",
                 "model.updates=20", "dream.horizon=5", "dream.parallel=64",
                 "dream.start_states=8", "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    parent = client.get_run(json.loads(result.stdout)["run_id"])
    children = client.search_runs(
        [parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'"
    )
    dream = next(c for c in children if c.data.tags["mbrl.stage"] == "dream")
    errors = client.get_metric_history(dream.info.run_id, "dream/open_loop_error")
    assert sorted(int(m.step) for m in errors) == [1, 2, 3, 4, 5]


def test_an_unknown_model_kind_is_refused_naming_the_known_ones(cli) -> None:
    result = cli("run", "quickstart", "model.kind=cubic")
    assert result.exit_code == 2
    assert "model.kind: unknown kind 'cubic' (known: mlp, rssm, tdmpc)" in result.output


def test_config_show_refuses_an_unknown_model_kind(cli) -> None:
    result = cli("config", "show", "quickstart", "model.kind=cubic", store=False)
    assert result.exit_code == 2 and "model.kind: unknown kind 'cubic'" in result.output
