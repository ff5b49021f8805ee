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
    """The running latents of the current episodes (one row per episode)."""

    def __init__(self, model: WorldModel) -> None:
        self.model = model
        self.latent: Tensor | None = None  # [B, D]
        self.last_action: Tensor | None = None  # [B, A]

    def reset(self) -> None:
        self.latent = self.last_action = None

    def see(self, obs: np.ndarray) -> Tensor:
        return self.see_batch(obs[None])[0]

    @torch.no_grad()
    def see_batch(self, obs: np.ndarray) -> Tensor:
        """obs [B, ...] -> latents [B, D]."""
        x = torch.as_tensor(obs, device=self.model.device)
        if self.latent is None or self.last_action is None:
            self.latent = self.model.initial_latent(x)
        else:
            self.latent = self.model.filter_latent(self.latent, self.last_action, x)
        return self.latent

    def acted(self, action: np.ndarray) -> None:
        """The action [A] (or actions [B, A]) just taken, for the next filter step."""
        action = np.atleast_2d(action)
        self.last_action = torch.as_tensor(action, device=self.model.device, dtype=torch.float32)

    def keep(self, rows: np.ndarray) -> None:
        index = torch.as_tensor(rows, device=self.model.device, dtype=torch.long)
        if self.latent is not None:
            self.latent = self.latent[index]
        if self.last_action is not None:
            self.last_action = self.last_action[index]


class _ExplorationNoise:
    def __init__(self, std: float, rng: np.random.Generator) -> None:
        self.std = std
        self.rng = rng

    def __call__(self, action: np.ndarray, explore: bool) -> np.ndarray:
        if explore and self.std > 0:
            action = action + self.rng.normal(0.0, self.std, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


PENDING_ROWS = 1024  # unscored chosen plans scored together: one rollout of this many rows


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
            value = lambda z: actor.agent.value(model, z)  # noqa: E731
        if model.has_policy_prior:
            prior = model.policy_prior
        elif actor is not None:
            prior = lambda z: actor.agent.act(model, z)[0]  # noqa: E731
        scorer = TrajectoryScorer(
            model, cfg.discount, value, cfg.use_value, cfg.particles, cfg.value_at
        )
        # Decisions are not held up by scoring MPPI's chosen plan: `_score_pending` scores
        # them together before anyone reads the imagined returns (the model is the same).
        self.planner = Planner(cfg, scorer, prior, model.action_dim, score_chosen=False)
        self._pending: list[tuple[int, Tensor, Tensor]] = []  # (index, latent, actions)
        self.tracker = LatentTracker(model)
        self.noise = _ExplorationNoise(exploration_noise, rng)
        self.record = False
        self.recorded: list[Plan] = []
        self._seconds: list[float] = []  # one decision, one action: the latency
        self._batch_seconds: list[float] = []  # one batched decision for B episodes
        self._batch_sizes: list[int] = []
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
        self._note_imagined([plan], latent[None])
        if self.record:
            self.recorded.append(plan)
        return action

    def act_batch(self, obs: np.ndarray, *, explore: bool) -> np.ndarray:
        """One batched plan for episodes running side by side: obs [B, ...] -> [B, A]."""
        started = time.perf_counter()
        latents = self.tracker.see_batch(obs)
        plans = self.planner.plan_batch(latents)
        first = torch.stack([plan.actions[0] for plan in plans]).cpu().numpy()
        actions = self.noise(first, explore)
        self.tracker.acted(actions)
        self._batch_seconds.append(time.perf_counter() - started)
        self._batch_sizes.append(len(plans))
        self._evaluations.extend(plan.model_evaluations for plan in plans)
        self._note_imagined(plans, latents)
        return actions

    def _note_imagined(self, plans: list[Plan], latents: Tensor) -> None:
        for plan, latent in zip(plans, latents, strict=True):
            if plan.unscored:
                self._pending.append((len(self._imagined), latent, plan.actions))
            self._imagined.append(plan.imagined_rewards)
        if len(self._pending) >= PENDING_ROWS:
            self._score_pending()

    @torch.no_grad()
    def _score_pending(self) -> None:
        """The chosen plans the planner left unscored, in one rollout from their starts."""
        if not self._pending:
            return
        index, latents, actions = zip(*self._pending, strict=True)
        scored = self.planner.scorer.score_starts(torch.stack(latents), torch.stack(actions, 1))
        for i, reward in zip(index, scored.rewards.tolist(), strict=True):
            self._imagined[i] = reward
        self._pending = []

    def keep(self, rows: np.ndarray) -> None:
        self.tracker.keep(rows)
        self.planner.keep(torch.as_tensor(rows, dtype=torch.long))

    def imagined_rewards(self) -> list[float]:
        """Predicted discounted reward sums of the chosen plans, one per action so far."""
        self._score_pending()
        return list(self._imagined)

    def metrics(self) -> dict[str, float]:
        """Planning cost and foresight, averaged since the last call. `ms_per_action` is
        the latency of one decision for one episode; a batched decision for B episodes
        side by side reports its own time (`ms_per_step`), not a share of it, which no
        single robot could plan in."""
        if not self._evaluations:
            return {}
        self._score_pending()
        out = {
            "plan/model_evaluations_per_action": float(np.mean(self._evaluations)),
            "plan/imagined_return": float(np.mean(self._imagined)),
        }
        if self._seconds:
            out["plan/ms_per_action"] = 1000 * float(np.mean(self._seconds))
        if self._batch_seconds:
            out["plan/ms_per_step"] = 1000 * float(np.mean(self._batch_seconds))
            out["plan/episodes_per_step"] = float(np.mean(self._batch_sizes))
        self._seconds, self._batch_seconds, self._batch_sizes = [], [], []
        self._evaluations, self._imagined = [], []
        return out


class ActorPolicy:
    """Runs the actor trained in imagination: one network pass per step. Collecting, it
    adds `exploration_noise` to its samples: its own std shrinks within a few fits, and a
    model that never sees other actions at the states the actor visits cannot tell it
    that moving would pay (docs/history.md)."""

    def __init__(
        self,
        checkpoint: ActorCheckpoint,
        rng: np.random.Generator,
        exploration_noise: float = 0.0,
    ) -> None:
        self.checkpoint = checkpoint
        self.tracker = LatentTracker(checkpoint.world.model)
        self.noise = _ExplorationNoise(exploration_noise, rng)

    def reset(self) -> None:
        self.tracker.model.eval()
        self.tracker.reset()

    @torch.no_grad()
    def act(self, obs: np.ndarray, info: dict[str, Any], *, explore: bool) -> np.ndarray:
        return self.act_batch(obs[None], explore=explore)[0]

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, *, explore: bool) -> np.ndarray:
        latents = self.tracker.see_batch(obs)
        actions, _ = self.checkpoint.agent.act(self.tracker.model, latents, sample=explore)
        actions_np = self.noise(actions.cpu().numpy(), explore)
        self.tracker.acted(actions_np)
        return actions_np

    def keep(self, rows: np.ndarray) -> None:
        self.tracker.keep(rows)

    def metrics(self) -> dict[str, float]:
        return {}
