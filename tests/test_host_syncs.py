"""GPU-ready hot loops: what planning, dreaming and actor updates read back to the host
does not grow with the horizon (no `.item()`, `.tolist()`, `.cpu()` per imagined step)."""

from __future__ import annotations

import pytest
import torch

from mbrl_cli.actor_critic.dreamer import ActorCritic
from mbrl_cli.config.schema import ActorConfig, PlanConfig
from mbrl_cli.planning import Planner, TrajectoryScorer
from mbrl_cli.stages.dream import open_loop_errors
from tests.systems import KnownModel

READS = ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__")


@pytest.fixture()
def host_reads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every call of a tensor method that waits for the device, by name."""
    seen: list[str] = []
    for name in READS:
        original = getattr(torch.Tensor, name)

        def counted(self, *args, _original=original, _name=name, **kwargs):
            seen.append(_name)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, counted)
    return seen


def _model() -> KnownModel:
    return KnownModel(2, lambda x, u: -(x**2).sum(-1), lambda x: -(x**2).sum(-1))


def _count(host_reads: list[str], work) -> int:
    host_reads.clear()
    work()
    return len(host_reads)


@pytest.mark.parametrize("method", ["mppi", "cem"])
def test_a_plan_reads_back_the_same_whatever_its_horizon(host_reads, method) -> None:
    def plan(horizon: int):
        cfg = PlanConfig(method=method, horizon=horizon, samples=32, elites=4,
                         policy_samples=0, discount=0.9)  # fmt: skip
        model = _model()
        planner = Planner(cfg, TrajectoryScorer(model, 0.9, model.value, True), None, 2)
        return lambda: planner.plan_batch(torch.zeros(3, 2))

    assert _count(host_reads, plan(2)) == _count(host_reads, plan(12))


def test_a_dream_reads_back_once_whatever_its_horizon(host_reads) -> None:
    model = _model()
    batch = {"obs": torch.rand(4, 21, 2), "actions": torch.rand(4, 20, 2),
             "rewards": torch.rand(4, 20)}  # fmt: skip
    short = _count(host_reads, lambda: open_loop_errors(model, batch, 1, 3, False))
    assert short == _count(host_reads, lambda: open_loop_errors(model, batch, 1, 18, False))


def test_an_actor_update_reads_back_the_same_whatever_its_horizon(host_reads) -> None:
    def update(horizon: int):
        agent = ActorCritic(ActorConfig(horizon=horizon, hidden=16), 2, 2, torch.device("cpu"))
        return lambda: agent.update(_model(), torch.rand(8, 2))

    assert _count(host_reads, update(3)) == _count(host_reads, update(15))
