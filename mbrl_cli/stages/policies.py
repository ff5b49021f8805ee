"""Builds the behaviour policy a stage's config names, from what the loop state holds."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mbrl_cli.config.schema import RunConfig
from mbrl_cli.errors import UserError
from mbrl_cli.pipeline.context import StageContext
from mbrl_cli.policies import Policy, RandomPolicy

# Which artifact each learned policy acts from, and which stage makes it.
NEEDS = {"planner": "model", "actor": "actor"}
MADE_BY = {"fit-model": "model", "train-actor": "actor"}
# The config sections a policy's actions depend on (an actor's live in its artifact).
POLICY_SECTIONS: dict[str, tuple[str, ...]] = {"random": (), "planner": ("plan",), "actor": ()}


def check_acting(config: RunConfig, stages: Iterable[str], inputs: Iterable[str]) -> None:
    """Before any run opens: every policy a stage will use has what it acts from."""
    stages = list(stages)
    available = set(inputs) | {MADE_BY[s] for s in stages if s in MADE_BY}
    wanted = []
    if "collect" in stages:
        wanted.append(("collect.policy", config.collect.policy))
    if "evaluate" in stages:
        wanted.append(("evaluate.policy", config.evaluate.policy))
    if "dream" in stages and config.dream.policy == "actor":
        wanted.append(("dream.policy", "actor"))
    for address, name in wanted:
        need = NEEDS.get(name)
        if need is not None and need not in available:
            raise UserError(f"{address}={name} needs a {need} (--{need} or a stage that makes one)")
    planning = "plan" in stages or "planner" in (config.collect.policy, config.evaluate.policy)
    needs_critic = config.model.kind != "tdmpc" and "actor" not in available
    if planning and config.plan.use_value and needs_critic:
        raise UserError(
            "plan.use_value=true needs a value: model.kind=tdmpc, or a critic from "
            "train-actor (or --actor); else set plan.use_value=false"
        )


def build_policy(
    ctx: StageContext, name: str, rng: np.random.Generator, *, noise: float = 0.0
) -> Policy:
    if name == "random":
        return RandomPolicy(ctx.spec.action_dim, rng)
    if name == "planner":
        from mbrl_cli.policies.latent import PlanningPolicy

        model = ctx.state.artifacts.get("model")
        if model is None:
            raise UserError(f"{ctx.stage}: the planner needs a model (--model)")
        actor = ctx.state.artifacts.get("actor")
        try:
            return PlanningPolicy(model.model, ctx.config.plan, actor, rng, noise)
        except ValueError as exc:
            raise UserError(f"plan.use_value: {exc}") from None
    if name == "actor":
        from mbrl_cli.policies.latent import ActorPolicy

        actor = ctx.state.artifacts.get("actor")
        if actor is None:
            raise UserError(f"{ctx.stage}: the actor policy needs an actor (--actor)")
        return ActorPolicy(actor)
    raise UserError(f"{ctx.stage}.policy: unknown policy '{name}'")


def policy_metrics(policy: Policy) -> dict[str, float]:
    """What a learned policy reports about its own acting (planning cost, foresight)."""
    report = getattr(policy, "metrics", None)
    return report() if report is not None else {}
