"""Builds the behaviour policy a stage's config names, from what the loop state holds."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from mbrl_cli.config.schema import PlanConfig
from mbrl_cli.errors import UserError
from mbrl_cli.loop.context import StageContext
from mbrl_cli.policies import Policy, RandomPolicy

# The config sections a policy's actions depend on (an actor's live in its artifact).
POLICY_SECTIONS: dict[str, tuple[str, ...]] = {"random": (), "planner": ("plan",), "actor": ()}


def build_policy(
    ctx: StageContext, name: str, rng: np.random.Generator, *, noise: float = 0.0
) -> Policy:
    return make_policy(name, rng, stage=ctx.stage, plan=ctx.config.plan,
                       action_dim=ctx.spec.action_dim, artifacts=ctx.state.artifacts,
                       noise=noise)  # fmt: skip


def make_policy(
    name: str,
    rng: np.random.Generator,
    *,
    stage: str,
    plan: PlanConfig,
    action_dim: int,
    artifacts: Mapping[str, Any],
    noise: float = 0.0,
) -> Policy:
    """The policy `name` over these artifacts (what a background evaluation holds)."""
    if name == "random":
        return RandomPolicy(action_dim, rng)
    if name == "planner":
        from mbrl_cli.policies.latent import PlanningPolicy

        model = artifacts.get("model")
        if model is None:
            raise UserError(f"{stage}: the planner needs a model (--model)")
        actor = artifacts.get("actor")
        try:
            return PlanningPolicy(model.model, plan, actor, rng, noise)
        except ValueError as exc:
            raise UserError(f"plan: {exc}") from None
    if name == "actor":
        from mbrl_cli.policies.latent import ActorPolicy

        actor = artifacts.get("actor")
        if actor is None:
            raise UserError(f"{stage}: the actor policy needs an actor (--actor)")
        return ActorPolicy(actor, rng, noise)
    raise UserError(f"{stage}.policy: unknown policy '{name}'")


def policy_metrics(policy: Policy) -> dict[str, float]:
    """What a learned policy reports about its own acting (planning cost, foresight)."""
    report = getattr(policy, "metrics", None)
    return report() if report is not None else {}
