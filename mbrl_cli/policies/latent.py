"""Policies that act through a world model's latent: a planner (MPC) or a trained actor.

Both keep the latent belief across an episode with the model's filter (an RSSM needs
its memory; memoryless kinds just encode), so the env loop only passes observations.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mbrl_cli.actor_critic.checkpoint import ActorCheckpoint
from mbrl_cli.config.schema import PlanConfig
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.planning import Plan, Planner, TrajectoryScorer


class LatentTracker:
    """The running latent of the current episode."""

    def __init__(self, model: WorldModel) -> None:
        self.model = model
        self.latent: Tensor | None = None
        self.last_action: Tensor | None = None

    def reset(self) -> None:
        self.latent = self.last_action = None

    @torch.no_grad()
    def see(self, obs: np.ndarray) -> Tensor:
        x = torch.as_tensor(obs, device=self.model.device)[None]
        if self.latent is None or self.last_action is None:
            self.latent = self.model.initial_latent(x)
        else:
            self.latent = self.model.filter_latent(self.latent, self.last_action, x)
        return self.latent[0]

    def acted(self, action: np.ndarray) -> None:
        self.last_action = torch.as_tensor(action, device=self.model.device, dtype=torch.float32)[
            None
        ]


class _ExplorationNoise:
    def __init__(self, std: float, rng: np.random.Generator) -> None:
        self.std = std
        self.rng = rng

    def __call__(self, action: np.ndarray, explore: bool) -> np.ndarray:
        if explore and self.std > 0:
            action = action + self.rng.normal(0.0, self.std, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


class PlanningPolicy:
    """Model-predictive control: plan afresh at every step, take the first action."""

    def __init__(
        self,
        model: WorldModel,
        cfg: PlanConfig,
        actor: ActorCheckpoint | None,
        rng: np.random.Generator,
        exploration_noise: float = 0.0,
    ) -> None:
        value = prior = None
        if model.has_value:
            value = model.value
        elif actor is not None:
            value = actor.agent.critic
        if model.has_policy_prior:
            prior = model.policy_prior
        elif actor is not None:
            prior = lambda z: actor.agent.actor(z)[0]  # noqa: E731
        scorer = TrajectoryScorer(model, cfg.discount, value, cfg.use_value)
        self.planner = Planner(cfg, scorer, prior, model.action_dim)
        self.tracker = LatentTracker(model)
        self.noise = _ExplorationNoise(exploration_noise, rng)
        self.record = False
        self.recorded: list[Plan] = []
        self._seconds: list[float] = []
        self._evaluations: list[int] = []
        self._imagined: list[float] = []

    def reset(self) -> None:
        self.tracker.model.eval()  # once per episode, not on every step
        self.tracker.reset()
        self.planner.reset()

    def act(self, obs: np.ndarray, info: dict[str, Any], *, explore: bool) -> np.ndarray:
        started = time.perf_counter()
        latent = self.tracker.see(obs)
        plan = self.planner.plan(latent, record=self.record)
        action = self.noise(plan.actions[0].cpu().numpy(), explore)
        self.tracker.acted(action)
        self._seconds.append(time.perf_counter() - started)
        self._evaluations.append(plan.model_evaluations)
        self._imagined.append(plan.imagined_rewards)
        if self.record:
            self.recorded.append(plan)
        return action

    def imagined_rewards(self) -> list[float]:
        """Predicted discounted reward sums of the chosen plans, one per action so far."""
        return list(self._imagined)

    def metrics(self) -> dict[str, float]:
        """Planning cost and foresight, averaged since the last call."""
        if not self._seconds:
            return {}
        out = {
            "plan/ms_per_action": 1000 * float(np.mean(self._seconds)),
            "plan/model_evaluations_per_action": float(np.mean(self._evaluations)),
            "plan/imagined_return": float(np.mean(self._imagined)),
        }
        self._seconds, self._evaluations, self._imagined = [], [], []
        return out


class ActorPolicy:
    """Runs the actor trained in imagination: one network pass per step."""

    def __init__(self, checkpoint: ActorCheckpoint) -> None:
        self.checkpoint = checkpoint
        self.tracker = LatentTracker(checkpoint.world.model)

    def reset(self) -> None:
        self.tracker.model.eval()
        self.tracker.reset()

    @torch.no_grad()
    def act(self, obs: np.ndarray, info: dict[str, Any], *, explore: bool) -> np.ndarray:
        latent = self.tracker.see(obs)[None]
        action, _ = self.checkpoint.agent.actor(latent, sample=explore)
        action_np = action[0].cpu().numpy().astype(np.float32)
        self.tracker.acted(action_np)
        return action_np

    def metrics(self) -> dict[str, float]:
        return {}
