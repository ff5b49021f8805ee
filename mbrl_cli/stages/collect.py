"""collect: run a behaviour policy in the real env and grow the episodes dataset."""

from __future__ import annotations

import time

from mbrl_cli.data import Episodes
from mbrl_cli.loop.context import StageContext
from mbrl_cli.policies.factory import POLICY_SECTIONS, build_policy, policy_metrics
from mbrl_cli.policies.rollout import collect_pass
from mbrl_cli.stages.registry import register_stage


@register_stage(
    "collect",
    inputs=("dataset", "model", "actor"),
    summary_metrics=("collect/return_mean", "plan/ms_per_action"),
    reads=lambda c: ("collect", *POLICY_SECTIONS[c.collect.policy]),
    time_part="collect",
)
def collect(ctx: StageContext) -> None:
    """Gather real transitions with a behaviour policy (random seed data with seed_phase)."""
    cfg = ctx.config.collect
    seed_phase = bool(ctx.args.get("seed_phase", False))
    budget = cfg.seed_steps if seed_phase else cfg.steps
    if budget == 0:
        return
    name = "random" if seed_phase else cfg.policy
    policy = build_policy(ctx, name, ctx.state.rng, noise=cfg.exploration_noise)
    started = time.perf_counter()
    with ctx.progress("collect", total=budget, unit="steps") as bar:
        new, spent, ctx.state.open_episode = collect_pass(
            ctx.env("train"), policy, budget, ctx.state.rng, ctx.state.open_episode,
            on_step=bar.advance,
        )  # fmt: skip
    elapsed = time.perf_counter() - started
    dataset = ctx.state.artifacts.get("dataset")
    if dataset is None:
        dataset = Episodes()
    dataset.extend(new)
    ctx.state.env_steps += spent
    ctx.produce("dataset", dataset)
    returns = new.returns()
    ctx.log.metrics(
        {
            "collect/return_mean": float(returns.mean()),
            "collect/episodes": float(len(new)),
            "collect/env_steps_per_s": spent / max(elapsed, 1e-9),
            "collect/dataset_transitions": float(dataset.num_transitions),
            **policy_metrics(policy),
        }
    )
