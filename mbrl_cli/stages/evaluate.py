"""evaluate: real returns of a policy over fixed evaluation seeds, optionally a GIF."""

from __future__ import annotations

import numpy as np

from mbrl_cli.loop.context import StageContext
from mbrl_cli.loop.state import Evaluation
from mbrl_cli.policies.factory import POLICY_SECTIONS, build_policy, policy_metrics
from mbrl_cli.policies.rollout import run_episode, run_episodes_side_by_side
from mbrl_cli.stages.registry import register_stage
from mbrl_cli.video import save_gif


def _due(ctx: StageContext) -> bool:
    if ctx.in_loop and not ctx.config.evaluate.in_loop:
        return False
    last = ctx.state.last_evaluation
    if last is None or ctx.args.get("final", False):
        return last is None or last.env_steps != ctx.state.env_steps
    every = ctx.config.evaluate.every
    return ctx.state.env_steps - last.env_steps >= max(every, 1)


@register_stage(
    "evaluate",
    inputs=("model", "actor"),
    summary_metrics=(
        "eval/return_mean",
        "eval/return_std",
        "eval/success_rate",
        "plan/ms_per_action",
        "plan/ms_per_step",
    ),
    reads=lambda c: ("evaluate", *POLICY_SECTIONS[c.evaluate.policy]),
    time_part="evaluate",
)
def evaluate(ctx: StageContext) -> None:
    """Measure real returns (and success on goal tasks) at fixed evaluation seeds."""
    if not _due(ctx):
        return
    cfg = ctx.config.evaluate
    # Its own RNG: evaluating must not shift the randomness of training.
    rng = np.random.default_rng([ctx.config.seed, ctx.state.env_steps, 1])
    policy = build_policy(ctx, cfg.policy, rng)
    env = ctx.env("video" if cfg.video else "eval")
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    per = ctx.spec.max_episode_steps * ctx.spec.action_repeat  # raw steps of a full episode
    with ctx.progress("evaluate", total=cfg.episodes * per, unit="steps") as bar:
        if cfg.batched and cfg.episodes > 1:
            envs = [env] + [ctx.env(f"eval-{i}") for i in range(1, cfg.episodes)]
            results = run_episodes_side_by_side(
                envs, policy, seeds, explore=False, record_first=cfg.video, on_step=bar.advance
            )
        else:
            results = []
            for i, seed in enumerate(seeds):
                results.append(run_episode(env, policy, seed=seed, explore=False,
                                           record_frames=cfg.video and i == 0,
                                           on_step=bar.advance))  # fmt: skip
                bar.set((i + 1) * per, cfg.episodes * per)  # an episode may end early
    returns = np.array([r.total_reward for r in results])
    metrics = {
        "eval/return_mean": float(returns.mean()),
        "eval/return_std": float(returns.std()),
        "eval/episode_length_mean": float(np.mean([len(r.episode["actions"]) for r in results])),
    }
    success_rate = None
    if ctx.spec.is_goal_task:
        success_rate = float(np.mean([r.success for r in results]))
        metrics["eval/success_rate"] = success_rate
    ctx.log.metrics(metrics, parent=True)
    ctx.log.metrics(policy_metrics(policy))
    ctx.state.evaluations.append(
        Evaluation(ctx.state.env_steps, metrics["eval/return_mean"], success_rate)
    )
    if cfg.video:
        rewards = results[0].episode["rewards"]
        so_far = np.concatenate([[0.0], np.cumsum(rewards)])  # frame t follows t actions
        captions = [f"step {t}  return {r:.1f}" for t, r in enumerate(so_far)]
        gif = save_gif(
            results[0].frames,
            ctx.log.scratch_dir() / f"eval_{ctx.state.env_steps}.gif",
            cfg.video_fps,
            captions[: len(results[0].frames)],
        )
        ctx.log.file(gif, "videos")
