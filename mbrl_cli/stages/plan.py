"""plan: act in the real env by planning in the world model's latent space (MPC)."""

from __future__ import annotations

import numpy as np
import torch

from mbrl_cli.envs import effector_positions, has_effector_positions
from mbrl_cli.loop.context import StageContext
from mbrl_cli.plots import plan_paths_plot
from mbrl_cli.policies.factory import build_policy
from mbrl_cli.policies.rollout import run_episode
from mbrl_cli.stages.registry import register_stage

PLOTTED_PLANS = 8


def discounted_windows(rewards: np.ndarray, horizon: int, discount: float) -> np.ndarray:
    """For each step t, the real discounted reward sum over the next `horizon` steps."""
    weights = discount ** np.arange(horizon)
    padded = np.concatenate([rewards, np.zeros(horizon)])
    return np.array([padded[t : t + horizon] @ weights for t in range(len(rewards))])


def _linear_probe(latents: torch.Tensor, targets: np.ndarray):
    """A least-squares map from latents to positions, fitted on the real episode."""
    x = torch.cat([latents.double(), torch.ones(len(latents), 1, dtype=torch.double)], 1)
    y = torch.as_tensor(targets, dtype=torch.double)
    eye = torch.eye(x.shape[1], dtype=torch.double)
    weights = torch.linalg.solve(x.T @ x + 1e-4 * eye, x.T @ y)
    return lambda z: (
        torch.cat([z.double(), torch.ones(*z.shape[:-1], 1, dtype=torch.double)], -1) @ weights
    ).numpy()


def _paths_figure(ctx: StageContext, policy, episode: dict[str, np.ndarray]) -> None:
    states = episode.get("states", episode["observations"])
    found = effector_positions(ctx.spec.env_id, states)
    if found is None or not policy.recorded:
        return
    real, goal = found
    model = policy.tracker.model
    obs = torch.as_tensor(episode["observations"], device=model.device)[None]
    actions = torch.as_tensor(episode["actions"], device=model.device)[None]
    with torch.no_grad():
        latents = model.observe(obs, actions)[0].cpu()
    probe = _linear_probe(latents, real)
    plans = policy.recorded
    every = max(1, len(plans) // PLOTTED_PLANS)
    chosen = [probe(p.chosen_latents.cpu()) for p in plans[::every]]
    candidates = [probe(c) for c in plans[0].candidate_latents.cpu()]
    figure = plan_paths_plot(
        candidates, chosen, real, goal, ctx.log.scratch_dir() / "plan_paths.png"
    )
    ctx.log.file(figure, "plots")


@register_stage(
    "plan",
    inputs=("model", "actor"),
    required_inputs=("model",),
    summary_metrics=("plan/return_mean", "plan/ms_per_action", "plan/imagined_return"),
    reads=("plan",),
    time_part="collect",
)
def plan(ctx: StageContext) -> None:
    """Act in the real env with MPC in latent space; compare imagined and real returns."""
    cfg = ctx.config.plan
    policy = build_policy(ctx, "planner", np.random.default_rng([ctx.config.seed, 2]))
    env = ctx.env("eval")
    returns, imagined, real, successes = [], [], [], []
    for episode_index in range(cfg.episodes):
        policy.record = episode_index == 0 and has_effector_positions(ctx.spec.env_id)
        result = run_episode(
            env, policy, seed=ctx.config.evaluate.seed + episode_index, explore=False
        )
        rewards = result.episode["rewards"].astype(np.float64)
        returns.append(float(rewards.sum()))
        imagined.extend(policy.imagined_rewards()[-len(rewards) :])
        real.extend(discounted_windows(rewards, cfg.horizon, cfg.discount))
        if result.success is not None:
            successes.append(result.success)
        if policy.record:
            _paths_figure(ctx, policy, result.episode)
            policy.record = False
    metrics = policy.metrics()
    metrics.update(
        {
            "plan/return_mean": float(np.mean(returns)),
            "plan/real_return": float(np.mean(real)),
            "plan/imagined_real_gap": float(np.mean(imagined) - np.mean(real)),
        }
    )
    if successes:
        metrics["plan/success_rate"] = float(np.mean(successes))
    ctx.log.metrics(metrics)
