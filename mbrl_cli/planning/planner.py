"""MPPI and CEM over action sequences, scored by imagined returns in latent space.

The planner sees the world model only through a `TrajectoryScorer`: every candidate
is rolled forward in one batched model call per horizon step (no Python loop over
samples), and scored by its discounted predicted rewards, plus gamma^H V(z_H) when the
value is on (or, `value_at=every_step`, by the mean of its n-step estimates, each
ending on Q(z_k, a_k)). MPPI (TD-MPC2) refits a Gaussian to the elites weighted by
exp(temperature * (score - max)) and acts on its mean (or on one elite drawn with those
weights); CEM refits it to the elites' plain mean and std and acts on the best sequence.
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
    unscored: bool = False  # its scores are NaN, for the caller to score (score_chosen=False)


class TrajectoryScorer:
    """Imagined return of many action sequences from one latent, in batched model calls."""

    def __init__(self, model: WorldModel, discount: float, value: ValueFn | None,
                 use_value: bool, particles: int = 1, value_at: str = "end") -> None:  # fmt: skip
        if use_value and value is None:
            raise ValueError("use_value needs a model with a value or a critic")
        if value_at == "every_step" and not (use_value and model.has_action_value):
            raise ValueError(
                f"value_at=every_step needs use_value and a model with Q(z, a) (tdmpc), "
                f"not the {model.kind} model"
            )
        self.model = model
        self.discount = discount
        self.value = value if use_value else None
        self.particles = particles
        self.every_step = value_at == "every_step"

    def __call__(self, latent: Tensor, actions: Tensor, keep_latents: bool = False) -> Scored:
        """latent [D], actions [H, N, A] -> scores [N] (and latents [N, H+1, D])."""
        scored = self.score_batch(latent[None], actions[:, None], keep_latents)
        latents = scored.latents[0] if scored.latents is not None else None
        return Scored(scored.total[0], scored.rewards[0], latents)

    def score_batch(self, latents: Tensor, actions: Tensor, keep_latents: bool = False) -> Scored:
        """latents [B, D], actions [H, B, N, A] -> scores [B, N]: the N sequences of each
        of B starts, all in one model call per horizon step."""
        horizon, batch, count = actions.shape[:3]
        copies = self.particles
        if copies > 1:  # particle-major rows: an ensemble's blocks of rows are its members
            latents, actions = latents.repeat(copies, 1), actions.repeat(1, copies, 1, 1)
        flat_actions = actions.reshape(horizon, copies * batch * count, -1)
        scored = self._rollout(latents, count, horizon, lambda t, z: flat_actions[t], keep_latents)
        if copies == 1:
            return scored
        kept = None if scored.latents is None else scored.latents[:batch]
        return Scored(scored.total.view(copies, batch, count).mean(0),
                      scored.rewards.view(copies, batch, count).mean(0), kept)  # fmt: skip

    def score_starts(self, latents: Tensor, actions: Tensor) -> Scored:
        """One sequence from each of M latents [M, D], actions [H, M, A] -> scores [M]:
        decisions made at different steps, scored in one rollout."""
        scored = self.score_batch(latents, actions[:, :, None])
        return Scored(scored.total[:, 0], scored.rewards[:, 0], None)

    def score_policy(self, latents: Tensor, count: int, horizon: int, policy: PriorFn,
                     beside: Tensor | None = None) -> tuple[Tensor, Scored]:  # fmt: skip
        """`count` rollouts of a policy from each of B latents, scored on the way (scoring
        them afterwards would repeat the same model calls). The fixed sequences `beside`
        [H, B, N, A] ride along in the same calls: a rollout of 24 rows costs a CPU
        almost what one of 128 does. Returns the policy's sequences [H, B, count, A] and
        the scores [B, count + N], the policy's rows first."""
        if self.particles > 1:
            raise ValueError("the policy prior's rollouts take one particle (plan.particles=1)")
        batch = latents.shape[0]
        fixed = 0 if beside is None else beside.shape[2]
        actions: list[Tensor] = []

        def act(t: int, z: Tensor) -> Tensor:
            if not fixed:
                actions.append(policy(z))
                return actions[-1]
            rows = z.view(batch, count + fixed, -1)[:, :count].reshape(batch * count, -1)
            actions.append(policy(rows))
            both = torch.cat([actions[-1].view(batch, count, -1), beside[t]], dim=1)
            return both.reshape(batch * (count + fixed), -1)

        scored = self._rollout(latents, count + fixed, horizon, act)
        return torch.stack(actions).reshape(horizon, batch, count, -1), scored

    def _rollout(self, latents: Tensor, count: int, horizon: int,
                 action_at: Callable[[int, Tensor], Tensor], keep_latents: bool = False
                 ) -> Scored:  # fmt: skip
        batch = latents.shape[0]
        z = latents[:, None].expand(batch, count, -1).reshape(batch * count, -1)
        rewards = torch.zeros(batch * count, device=latents.device)
        alive = torch.ones(batch * count, device=latents.device)
        path = [z] if keep_latents else None
        ends = self.model.has_continue  # skip the all-ones product for models without the head
        steps: list[tuple[Tensor, Tensor, Tensor, Tensor]] = []  # z_k, a_k, R_<k, alive_k
        for t in range(horizon):
            action = action_at(t, z)
            if self.every_step:
                steps.append((z, action, rewards, alive))
            z, reward = self.model.imagine_step(z, action)
            rewards = rewards + (self.discount**t) * (alive * reward if ends else reward)
            if ends:
                alive = alive * self.model.continue_prob(z)
            if path is not None:
                path.append(z)
        total = rewards
        if self.value is not None:
            total = rewards + (self.discount**horizon) * alive * self.value(z)
            if self.every_step:
                total = self._mean_of_estimates(steps, total)
        kept = None
        if path is not None:
            kept = torch.stack(path, 1).reshape(batch, count, horizon + 1, -1)
        return Scored(total.reshape(batch, count), rewards.reshape(batch, count), kept)

    def _mean_of_estimates(
        self, steps: list[tuple[Tensor, Tensor, Tensor, Tensor]], end: Tensor
    ) -> Tensor:
        """The mean of the n-step estimates R_<k + gamma^k Q(z_k, a_k), k < H, and the end's
        estimate: the Q of every step in one batched call. Where a learned value lags or
        the model drifts, the short estimates (Q(z_0, a_0) is at the real state) keep a
        plan from being chosen for what its far steps alone promise."""
        latents, actions, before, alive = (torch.stack(part) for part in zip(*steps, strict=True))
        horizon, rows = before.shape
        q = self.model.action_value(latents.flatten(0, 1), actions.flatten(0, 1))
        powers = torch.arange(horizon, device=end.device, dtype=end.dtype)
        discounts = (self.discount**powers)[:, None]
        q = q.view(horizon, rows)
        estimates = before + discounts * (alive * q if self.model.has_continue else q)
        return (estimates.sum(0) + end) / (horizon + 1)


class Planner:
    """Re-plans at every step; keeps the previous mean to warm-start the next one.

    It plans for a batch of B latents at once (episodes run side by side), each with its
    own sampling distribution and warm start; one latent is the batch of one, and draws
    the same random numbers as a batch of one.

    MPPI acts on its refitted mean, which no iteration scored, or on one elite drawn with
    its weights as TD-MPC2 does (`mppi_action=elite`), whose score is known. Scoring the
    mean is a rollout of one sequence, which costs a CPU a tenth of a TD-MPC plan in
    per-op costs alone; with `score_chosen=False` the plan leaves its scores NaN for the
    caller to score later, many decisions in one batched call (`score_starts`).
    """

    def __init__(self, cfg: PlanConfig, scorer: TrajectoryScorer, prior: PriorFn | None,
                 action_dim: int, generator: torch.Generator | None = None,
                 score_chosen: bool = True) -> None:  # fmt: skip
        self.cfg = cfg
        self.score_chosen = score_chosen
        self.scorer = scorer
        self.prior = prior if cfg.policy_samples > 0 else None
        self.action_dim = action_dim
        self.generator = generator
        self._previous_mean: Tensor | None = None  # [B, H, A]

    def reset(self) -> None:
        self._previous_mean = None

    def keep(self, rows: Tensor) -> None:
        """Carry on with these rows of the batch only (the others' episodes ended)."""
        if self._previous_mean is not None:
            self._previous_mean = self._previous_mean[rows]

    def _initial_mean(self, batch: int, device: torch.device) -> Tensor:
        mean = torch.zeros(batch, self.cfg.horizon, self.action_dim, device=device)
        previous = self._previous_mean
        if self.cfg.warm_start and previous is not None and previous.shape[0] == batch:
            mean[:, :-1] = previous[:, 1:]
        return mean

    @torch.no_grad()
    def plan(self, latent: Tensor, *, record: bool = False, iterations: int | None = None) -> Plan:
        """latent [D] -> the plan; `iterations` overrides the config (tests of warm start)."""
        return self.plan_batch(latent[None], record=record, iterations=iterations)[0]

    @torch.no_grad()
    def plan_batch(
        self, latents: Tensor, *, record: bool = False, iterations: int | None = None
    ) -> list[Plan]:
        """latents [B, D] -> one plan per row; `record` keeps imagined paths (B = 1 only)."""
        search = self._start(latents)
        iterations = iterations or self.cfg.iterations
        for iteration in range(iterations):
            fresh = self._sample(search)
            self._score(search, latents, fresh, first=iteration == 0)
            self._refit(search)
        self._previous_mean = search.mean
        choice = self._choose(search)
        record = record and latents.shape[0] == 1
        scored = self._score_choice(search, latents, choice, record)
        totals, rewards = choice.totals.tolist(), choice.rewards.tolist()
        plans = [
            Plan(choice.actions[b], totals[b], rewards[b], search.evaluations, iterations,
                 unscored=choice.unscored)
            for b in range(latents.shape[0])
        ]  # fmt: skip
        if record:
            assert scored is not None and scored.latents is not None
            plans[0].chosen_latents = scored.latents[0, 0]
            candidates = self.scorer.score_batch(latents, search.candidates[:, :, :64], True)
            plans[0].candidate_latents = candidates.latents[0]
        return plans

    # -- the steps of one decision ----------------------------------------------------
    def _start(self, latents: Tensor) -> _Search:
        """The first distribution: the warm-started mean and the widest std."""
        cfg = self.cfg
        batch = latents.shape[0]
        mean = self._initial_mean(batch, latents.device)  # [B, H, A]
        n_prior = 0 if self.prior is None else cfg.policy_samples
        n_sampled = max(cfg.samples - n_prior - 1, 1)
        return _Search(
            mean=mean,
            std=torch.full_like(mean, cfg.max_std),
            n_prior=n_prior,
            n_sampled=n_sampled,
            elites=min(cfg.elites, n_sampled + n_prior + 1),
            evaluations=n_prior * cfg.horizon,
            best_scores=torch.full((batch,), float("-inf"), device=latents.device),
            best_rewards=torch.zeros(batch, device=latents.device),
            best_actions=mean,
        )

    def _sample(self, search: _Search) -> Tensor:
        """Gaussian sequences around the mean, and the mean itself: with a warm start it is
        last step's plan, shifted, and usually close to the answer already (iCEM's
        retention). Returns [H, B, N, A], as the scorer takes them."""
        mean, std = search.mean, search.std
        noise = torch.randn(
            mean.shape[0], self.cfg.horizon, search.n_sampled, self.action_dim,
            device=mean.device, generator=self.generator,
        )  # fmt: skip
        sampled = (mean[:, :, None] + std[:, :, None] * noise).clamp(-1, 1)
        fresh = torch.cat([sampled, mean[:, :, None].clamp(-1, 1)], dim=2)
        return fresh.transpose(0, 1)

    def _score(self, search: _Search, latents: Tensor, fresh: Tensor, *, first: bool) -> None:
        """Scores this iteration's candidates. The prior's sequences stay the same through
        the iterations: drawn and scored once, by the first iteration's rollout."""
        search.evaluations += fresh.shape[2] * self.cfg.horizon * self.scorer.particles
        if self.prior is not None and first:
            prior, scored = self.scorer.score_policy(
                latents, search.n_prior, self.cfg.horizon, self.prior, beside=fresh
            )
            search.prior_actions = prior
            search.prior_totals = scored.total[:, : search.n_prior]
            search.prior_rewards = scored.rewards[:, : search.n_prior]
            search.scores, search.rewards = scored.total, scored.rewards  # [B, P + N]
        else:
            scored = self.scorer.score_batch(latents, fresh)
            search.scores, search.rewards = scored.total, scored.rewards  # [B, N]
            if search.prior_actions is not None:
                search.scores = torch.cat([search.prior_totals, search.scores], dim=1)
                search.rewards = torch.cat([search.prior_rewards, search.rewards], dim=1)
        if search.prior_actions is None:
            search.candidates = fresh
        else:
            search.candidates = torch.cat([search.prior_actions, fresh], dim=2)

    def _refit(self, search: _Search) -> None:
        """The elites' weighted (MPPI) or plain (CEM) mean and std become the new
        distribution; CEM also keeps the best sequence scored so far."""
        cfg = self.cfg
        rows = torch.arange(search.mean.shape[0], device=search.mean.device)
        search.top_scores, search.top = search.scores.topk(search.elites, dim=1)  # [B, E]
        elites = search.candidates[:, rows[:, None], search.top].transpose(0, 1)  # [B, H, E, A]
        search.elite_actions = elites
        if cfg.method == "mppi":
            shifted = search.top_scores - search.top_scores.max(1, keepdim=True).values
            search.weights = torch.softmax(cfg.temperature * shifted, 1)  # [B, E]
            weights = search.weights[:, None, :, None]
            new_mean = (weights * elites).sum(2)
            var = (weights * (elites - new_mean[:, :, None]) ** 2).sum(2)
        else:
            new_mean = elites.mean(2)
            var = elites.var(2, unbiased=False)
        search.mean = cfg.momentum * search.mean + (1 - cfg.momentum) * new_mean
        search.std = var.sqrt().clamp(cfg.min_std, cfg.max_std)
        if cfg.method == "cem":
            improved = search.top_scores[:, 0] > search.best_scores
            search.best_scores = torch.where(improved, search.top_scores[:, 0], search.best_scores)
            best_rewards = search.rewards[rows, search.top[:, 0]]
            search.best_rewards = torch.where(improved, best_rewards, search.best_rewards)
            search.best_actions = torch.where(
                improved[:, None, None], elites[:, :, 0], search.best_actions
            )

    def _choose(self, search: _Search) -> _Choice:
        """MPPI: its refitted mean (which no iteration scored) or one elite of the last
        iteration drawn with its weight; CEM: the best sequence it scored."""
        cfg = self.cfg
        if cfg.method == "cem":
            return _Choice(search.best_actions, search.best_scores, search.best_rewards)
        if cfg.mppi_action == "mean":
            unknown = torch.full_like(search.best_scores, float("nan"))
            return _Choice(search.mean, unknown, unknown, known=False)
        rows = torch.arange(search.mean.shape[0], device=search.mean.device)
        pick = torch.multinomial(search.weights, 1, generator=self.generator)[:, 0]
        rewards = search.rewards[rows, search.top[rows, pick]]
        return _Choice(search.elite_actions[rows, :, pick], search.top_scores[rows, pick], rewards)

    def _score_choice(
        self, search: _Search, latents: Tensor, choice: _Choice, record: bool
    ) -> Scored | None:
        """Scores a choice no iteration scored, now or (`score_chosen=False`) by the caller
        later, batched with other decisions; a record rolls the choice out for its path."""
        later = not choice.known and not self.score_chosen and not record
        if not choice.known or record:
            search.evaluations += self.cfg.horizon * self.scorer.particles  # now or later
        if later:
            choice.unscored = True
            return None
        if choice.known and not record:
            return None
        scored = self.scorer.score_batch(
            latents, choice.actions.transpose(0, 1)[:, :, None], record
        )
        if not choice.known:
            choice.totals, choice.rewards = scored.total[:, 0], scored.rewards[:, 0]
        return scored


@dataclass
class _Search:
    """One decision's search: the sampling distribution, the last iteration's candidates
    and scores, their elites, and (CEM) the best sequence scored so far."""

    mean: Tensor  # [B, H, A]
    std: Tensor  # [B, H, A]
    n_prior: int
    n_sampled: int
    elites: int
    evaluations: int
    best_scores: Tensor  # [B]
    best_rewards: Tensor  # [B]
    best_actions: Tensor  # [B, H, A]
    prior_actions: Tensor | None = None  # [H, B, P, A], drawn and scored once
    prior_totals: Tensor | None = None  # [B, P]
    prior_rewards: Tensor | None = None  # [B, P]
    candidates: Tensor | None = None  # [H, B, N, A], the prior's first
    scores: Tensor | None = None  # [B, N]
    rewards: Tensor | None = None  # [B, N]
    top_scores: Tensor | None = None  # [B, E]
    top: Tensor | None = None  # [B, E], indices into the candidates
    elite_actions: Tensor | None = None  # [B, H, E, A]
    weights: Tensor | None = None  # [B, E], MPPI's


@dataclass
class _Choice:
    actions: Tensor  # [B, H, A]
    totals: Tensor  # [B]
    rewards: Tensor  # [B]
    known: bool = True  # whether an iteration scored it
    unscored: bool = False  # left NaN for the caller to score
