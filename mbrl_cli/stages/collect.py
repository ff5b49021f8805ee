"""collect: run a behaviour policy in the real env and grow the episodes dataset."""

from __future__ import annotations

import time

import numpy as np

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
        gathered = collect_pass(
            ctx.env("train"), policy, budget, ctx.state.rng, ctx.state.open_episode,
            on_step=bar.advance,
        )  # fmt: skip
    elapsed = time.perf_counter() - started
    ctx.state.open_episode = gathered.open_episode
    dataset = ctx.state.artifacts.get("dataset")
    if dataset is None:
        dataset = Episodes()
    dataset.extend(gathered.episodes)
    ctx.state.env_steps += gathered.env_steps
    ctx.produce("dataset", dataset)
    # Whole episodes only: a pass that ended none (a 1,000-step task, 200 steps a pass)
    # logs no return rather than the return of a piece of one.
    finished = gathered.finished_returns
    returns = {"collect/return_mean": float(np.mean(finished))} if finished else {}
    ctx.log.metrics(
        {
            **returns,
            "collect/episodes": float(len(finished)),
            "collect/env_steps_per_s": gathered.env_steps / max(elapsed, 1e-9),
            "collect/dataset_transitions": float(dataset.num_transitions),
            **policy_metrics(policy),
        }
    )
