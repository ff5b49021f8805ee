"""MPPI and CEM over action sequences, scored by imagined returns in latent space.

The planner sees the world model only through a `TrajectoryScorer`: every candidate
is rolled forward in one batched model call per horizon step (no Python loop over
samples), and scored by its discounted predicted rewards, plus gamma^H V(z_H) when the
value is on. MPPI (TD-MPC2) refits a Gaussian to the elites weighted by
exp(temperature * (score - max)); CEM refits it to the elites' plain mean and std.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from mbrl_cli.config.schema import PlanConfig
from mbrl_cli.models.interface import WorldModel

ValueFn = Callable[[Tensor], Tensor]
PriorFn = Callable[[Tensor], Tensor]


@dataclass
class Scored:
    total: Tensor  # [N] discounted predicted rewards (+ gamma^H V(z_H) with the value on)
    rewards: Tensor  # [N] the reward part alone
    latents: Tensor | None  # [N, H+1, D] when kept


@dataclass
class Plan:
    actions: Tensor  # [H, A], the sequence whose first action is taken
    imagined_return: float  # its predicted score
    imagined_rewards: float  # the predicted discounted reward sum over the horizon
    model_evaluations: int  # imagined transitions spent on this decision
    iterations: int
    chosen_latents: Tensor | None = None  # [H+1, D] (when recorded)
    candidate_latents: Tensor | None = None  # [N, H+1, D] of the last iteration


class TrajectoryScorer:
    """Imagined return of many action sequences from one latent, in batched model calls."""

    def __init__(
        self, model: WorldModel, discount: float, value: ValueFn | None, use_value: bool
    ) -> None:
        if use_value and value is None:
            raise ValueError("use_value needs a model with a value or a critic")
        self.model = model
        self.discount = discount
        self.value = value if use_value else None

    def __call__(self, latent: Tensor, actions: Tensor, keep_latents: bool = False) -> Scored:
        """latent [D], actions [H, N, A] -> scores [N] (and latents [N, H+1, D])."""
        horizon, count = actions.shape[:2]
        z = latent.expand(count, -1)
        rewards = torch.zeros(count, device=latent.device)
        alive = torch.ones(count, device=latent.device)
        path = [z] if keep_latents else None
        ends = self.model.has_continue  # skip the all-ones product for models without the head
        for t in range(horizon):
            z, reward = self.model.imagine_step(z, actions[t])
            rewards = rewards + (self.discount**t) * (alive * reward if ends else reward)
            if ends:
                alive = alive * self.model.continue_prob(z)
            if path is not None:
                path.append(z)
        total = rewards
        if self.value is not None:
            total = rewards + (self.discount**horizon) * alive * self.value(z)
        return Scored(total, rewards, torch.stack(path, 1) if path is not None else None)


class Planner:
    """Re-plans at every step; keeps the previous mean to warm-start the next one."""

    def __init__(self, cfg: PlanConfig, scorer: TrajectoryScorer, prior: PriorFn | None,
                 action_dim: int, generator: torch.Generator | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self.scorer = scorer
        self.prior = prior if cfg.policy_samples > 0 else None
        self.action_dim = action_dim
        self.generator = generator
        self._previous_mean: Tensor | None = None

    def reset(self) -> None:
        self._previous_mean = None

    def _prior_sequences(self, latent: Tensor) -> Tensor:
        """Action sequences from rolling the policy prior through the model: [H, Np, A]."""
        z = latent.expand(self.cfg.policy_samples, -1)
        actions = []
        for _ in range(self.cfg.horizon):
            action = self.prior(z)
            actions.append(action)
            z, _ = self.scorer.model.imagine_step(z, action)
        return torch.stack(actions)

    def _initial_mean(self, device: torch.device) -> Tensor:
        mean = torch.zeros(self.cfg.horizon, self.action_dim, device=device)
        if self.cfg.warm_start and self._previous_mean is not None:
            mean[:-1] = self._previous_mean[1:]
        return mean

    @torch.no_grad()
    def plan(self, latent: Tensor, *, record: bool = False, iterations: int | None = None) -> Plan:
        """latent [D] -> the plan; `iterations` overrides the config (tests of warm start)."""
        cfg = self.cfg
        device = latent.device
        iterations = iterations or cfg.iterations
        mean = self._initial_mean(device)
        std = torch.full_like(mean, cfg.max_std)
        prior = self._prior_sequences(latent) if self.prior is not None else None
        n_prior = 0 if prior is None else prior.shape[1]
        n_sampled = max(cfg.samples - n_prior - 1, 1)
        elites = min(cfg.elites, n_sampled + n_prior + 1)
        evaluations = n_prior * cfg.horizon
        # The prior's sequences stay the same through the iterations: scored once.
        prior_scores = None
        if prior is not None:
            prior_scores = self.scorer(latent, prior).total
            evaluations += n_prior * cfg.horizon
        best_score = torch.tensor(float("-inf"))
        best_actions = mean
        for _ in range(iterations):
            noise = torch.randn(
                cfg.horizon, n_sampled, self.action_dim, device=device, generator=self.generator
            )
            sampled = (mean[:, None] + std[:, None] * noise).clamp(-1, 1)
            # The current mean is a candidate too: with a warm start it is last step's
            # plan, shifted, and usually close to the answer already (iCEM's retention).
            fresh = torch.cat([sampled, mean[:, None].clamp(-1, 1)], dim=1)
            scores = self.scorer(latent, fresh).total
            evaluations += fresh.shape[1] * cfg.horizon
            actions = fresh
            if prior is not None:
                actions = torch.cat([prior, fresh], dim=1)
                scores = torch.cat([prior_scores, scores])
            top_scores, top = scores.topk(elites)
            elite_actions = actions[:, top]  # [H, E, A]
            if cfg.method == "mppi":
                weights = torch.softmax(cfg.temperature * (top_scores - top_scores.max()), 0)
                new_mean = (weights[None, :, None] * elite_actions).sum(1)
                var = (weights[None, :, None] * (elite_actions - new_mean[:, None]) ** 2).sum(1)
            else:
                new_mean = elite_actions.mean(1)
                var = elite_actions.var(1, unbiased=False)
            mean = cfg.momentum * mean + (1 - cfg.momentum) * new_mean
            std = var.sqrt().clamp(cfg.min_std, cfg.max_std)
            if top_scores[0] > best_score:
                best_score, best_actions = top_scores[0], elite_actions[:, 0]
        self._previous_mean = mean
        chosen = mean if cfg.method == "mppi" else best_actions
        scored = self.scorer(latent, chosen[:, None], keep_latents=record)
        evaluations += cfg.horizon
        plan = Plan(
            chosen, float(scored.total[0]), float(scored.rewards[0]), evaluations, iterations
        )
        if record:
            plan.chosen_latents = scored.latents[0]
            plan.candidate_latents = self.scorer(latent, actions[:, :64], keep_latents=True).latents
        return plan
