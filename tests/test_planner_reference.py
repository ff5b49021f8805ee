"""The planner's decisions on a fixed seed equal those recorded from the reference
implementation (commit 617820f): a refactor or a speed-up of the planner must keep plans
the same computation. `python -m tests.test_planner_reference` re-records them, which
is only right when a change means to alter the plans."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mbrl_cli.config.schema import PlanConfig
from mbrl_cli.planning import Planner, TrajectoryScorer
from tests.systems import KnownModel

REFERENCE = Path(__file__).with_name("data") / "planner_reference.json"
GOAL = torch.tensor([0.3, -0.2])
STARTS = torch.tensor([[0.0, 0.0], [0.5, -0.4]])

CASES = {
    "mppi-mean-prior-value": dict(method="mppi", mppi_action="mean", policy_samples=8),
    "mppi-elite-prior-value": dict(method="mppi", mppi_action="elite", policy_samples=8),
    "mppi-mean-no-prior": dict(method="mppi", mppi_action="mean", policy_samples=0),
    "cem-prior-value": dict(method="cem", policy_samples=8, momentum=0.1),
    "cem-no-value": dict(method="cem", policy_samples=0, use_value=False),
}


def _reward(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    return -((x - GOAL) ** 2).sum(-1) - 0.1 * (u**2).sum(-1) + 0.2 * torch.sin(3 * x[..., 0])


def _value(x: torch.Tensor) -> torch.Tensor:
    return -2.0 * ((x - GOAL) ** 2).sum(-1)


def _prior(z: torch.Tensor) -> torch.Tensor:
    return torch.tanh(GOAL - z + 0.1 * torch.randn(z.shape))


def _planner(case: dict, score_chosen: bool = True) -> Planner:
    settings = dict(horizon=4, iterations=3, samples=24, elites=6, temperature=0.5,
                    discount=0.9, use_value=True, min_std=0.05, max_std=2.0)  # fmt: skip
    cfg = PlanConfig(**{**settings, **case})
    model = KnownModel(2, _reward, _value)
    scorer = TrajectoryScorer(model, cfg.discount, model.value, cfg.use_value)
    return Planner(cfg, scorer, _prior, 2, score_chosen=score_chosen)


def decisions() -> dict[str, list]:
    """Three warm-started decisions per case, for a batch of two starts and for one start
    (recorded, with its imagined paths), each as plain numbers."""
    out: dict[str, list] = {}
    for name, case in CASES.items():
        torch.manual_seed(0)
        planner = _planner(case)
        steps = []
        for step in range(3):
            plans = planner.plan_batch(STARTS + 0.1 * step)
            steps.append([[p.actions.tolist(), p.imagined_return, p.imagined_rewards,
                           p.model_evaluations] for p in plans])  # fmt: skip
        torch.manual_seed(1)
        planner = _planner(case)
        planner.plan(STARTS[1])
        recorded = planner.plan(STARTS[1], record=True)
        steps.append([recorded.actions.tolist(), recorded.imagined_return,
                      recorded.chosen_latents.tolist(),
                      recorded.candidate_latents[:5].tolist()])  # fmt: skip
        torch.manual_seed(2)
        unscored = _planner(case, score_chosen=False).plan_batch(STARTS)
        steps.append([[p.actions.tolist(), p.unscored] for p in unscored])
        out[name] = steps
    return out


def _close(a, b, where: str) -> None:
    if isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-5, abs=1e-6, nan_ok=True), where
    else:
        assert a == b, where


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_planner_decides_as_the_reference_implementation_did(case: str) -> None:
    expected = json.loads(REFERENCE.read_text())[case]
    _close(expected, decisions()[case], case)


if __name__ == "__main__":
    REFERENCE.write_text(json.dumps(decisions(), indent=None) + "\n")
    print(f"wrote {REFERENCE}")
