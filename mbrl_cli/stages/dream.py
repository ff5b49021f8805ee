"""dream: roll the world model forward from real start states.

Three measurements: the open-loop error against what really happened at every k (the
compounding the lecture warns of), imagined trajectories under a policy saved as a
dataset, and the throughput of many parallel dreams (imagined per real transition).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mbrl_cli.data import Episodes
from mbrl_cli.data.sequences import SequenceSampler
from mbrl_cli.errors import UserError
from mbrl_cli.loop.context import StageContext
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.plots import open_loop_error_plot
from mbrl_cli.stages.registry import register_stage
from mbrl_cli.video import save_gif


def _as_frames(decoded: Tensor) -> np.ndarray:
    return (decoded.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()


def open_loop_errors(
    model: WorldModel, batch: dict[str, Tensor], context: int, horizon: int, pixels: bool
) -> tuple[np.ndarray, np.ndarray, list[Tensor]]:
    """Per-k mean squared error of open-loop predictions made with the logged actions,
    after `context` real observations; also the predicted latents. The errors stay on the
    device until the rollout ends (one host transfer, not one per imagined step)."""
    obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
    latent = model.observe(obs[:, :context], actions[:, : context - 1])[:, -1]
    errors, reward_errors, latents = [], [], []
    for k in range(1, horizon + 1):
        t = context - 2 + k  # index of the action taken and the reward received
        latent, reward = model.imagine_step(latent, actions[:, t])
        real = obs[:, t + 1]
        if model.has_decoder:
            predicted = model.decode(latent)
            target = real.float() / 255.0 if pixels else real.float()
        else:  # compare in latent space with what the encoder makes of the real frame
            predicted, target = latent, model.target_features(real)
        errors.append(((predicted - target) ** 2).flatten(1).mean(1).mean())
        reward_errors.append(((reward - rewards[:, t]) ** 2).mean())
        latents.append(latent)
    both = torch.stack([torch.stack(errors), torch.stack(reward_errors)]).double().cpu().numpy()
    return both[0], both[1], latents


def _dream_gif(
    model: WorldModel, batch: dict[str, Tensor], context: int, latents: list[Tensor]
) -> list:
    """real | posterior reconstruction | open-loop dream (camera cut after `context`)."""
    obs, actions = batch["obs"][:1], batch["actions"][:1]
    steps = context + len(latents)
    posterior = model.observe(obs[:, :steps], actions[:, : steps - 1])[0]
    recon = _as_frames(model.decode(posterior))
    dreamt_latents = torch.cat([posterior[:context], torch.stack([z[0] for z in latents])])
    dream = _as_frames(model.decode(dreamt_latents))
    real = obs[0, :steps].cpu().numpy()
    newest = slice(-3, None)  # of stacked frames (env.frame_stack), the latest one
    return [
        np.concatenate([real[i, ..., newest], recon[i, ..., newest], dream[i, ..., newest]], 1)
        for i in range(steps)
    ]


ActionFn = Callable[[Tensor, int], Tensor]


def random_actions(rng: np.random.Generator, action_dim: int) -> ActionFn:
    def act(latent: Tensor, t: int) -> Tensor:
        values = rng.uniform(-1, 1, size=(latent.shape[0], action_dim))
        return torch.as_tensor(values, dtype=torch.float32, device=latent.device)

    return act


def actor_actions(actor: Any, model: WorldModel) -> ActionFn:
    return lambda latent, t: actor.agent.act(model, latent, sample=True)[0]


def imagine_dataset(model: WorldModel, start_obs: Tensor, horizon: int, act: ActionFn) -> Episodes:
    """Imagined episodes from real start observations, with actions from `act`."""
    latent = model.initial_latent(start_obs)
    count = start_obs.shape[0]
    latents, rewards, taken = [latent], [], []
    for t in range(horizon):
        action = act(latent, t)
        latent, reward = model.imagine_step(latent, action)
        latents.append(latent)
        rewards.append(reward)
        taken.append(action)
    actions = torch.stack(taken)
    stacked = torch.stack(latents, 1)
    observations = model.decode(stacked) if model.has_decoder else stacked
    if observations.dim() == 5:
        observations = torch.as_tensor(_as_frames(observations))
    episodes = Episodes()
    for i in range(count):
        episodes.add(
            {
                "observations": observations[i].cpu().numpy(),
                "latents": stacked[i].cpu().numpy().astype(np.float32),
                "actions": actions[:, i].cpu().numpy(),
                "rewards": torch.stack(rewards, 1)[i].cpu().numpy().astype(np.float32),
                "terminated": np.zeros(horizon, dtype=bool),
                "truncated": np.eye(1, horizon, horizon - 1, dtype=bool)[0],
            }
        )
    return episodes


def dream_throughput(
    model: WorldModel, start_obs: Tensor, horizon: int, rng: np.random.Generator
) -> float:
    """Imagined transitions per second for a large batch of parallel dreams."""
    latent = model.initial_latent(start_obs)
    actions = torch.as_tensor(
        rng.uniform(-1, 1, size=(horizon, latent.shape[0], model.action_dim)), dtype=torch.float32
    ).to(latent.device)
    model.imagine_step(latent, actions[0])  # warm-up
    if latent.is_cuda:
        torch.cuda.synchronize()
    started = time.perf_counter()
    for t in range(horizon):
        latent, _ = model.imagine_step(latent, actions[t])
    if latent.is_cuda:
        torch.cuda.synchronize()
    return latent.shape[0] * horizon / (time.perf_counter() - started)


@register_stage(
    "dream",
    inputs=("model", "dataset", "actor"),
    required_inputs=("model", "dataset"),
    summary_metrics=(
        "dream/open_loop_error_k1",
        "dream/open_loop_error_at_horizon",
        "dream/transitions_per_s",
        "dream/imagined_per_real",
    ),
    reads=("dream", "model"),
    time_part="dream",
)
def dream(ctx: StageContext) -> None:
    """Open-loop error vs horizon, imagined trajectories and dream throughput."""
    cfg = ctx.config.dream
    checkpoint, dataset = ctx.state.artifacts["model"], ctx.state.artifacts["dataset"]
    model: WorldModel = checkpoint.model
    pixels = checkpoint.spec.is_pixels
    context = cfg.context if model.context_steps > 1 else 1  # a filter's warm-up
    longest = int(dataset.flat()["episode_lengths"].max())
    horizon = min(cfg.horizon, longest - (context - 1))
    if horizon < 1:
        raise UserError(f"dream.context: episodes of {longest} steps leave no open-loop step")
    model.eval()
    # three parts: open-loop errors, imagined episodes, the throughput of parallel dreams
    with torch.no_grad(), ctx.progress("dream", total=3, unit="parts") as bar:
        sampler = SequenceSampler(dataset, context - 1 + horizon, ctx.device)
        batch = sampler.sample(cfg.start_states, ctx.state.rng)
        errors, reward_errors, latents = open_loop_errors(model, batch, context, horizon, pixels)
        for k, (err, rerr) in enumerate(zip(errors, reward_errors, strict=True), start=1):
            ctx.log.metrics({"dream/open_loop_error": err, "dream/reward_error": rerr}, step=k)
        what = "frame" if pixels else ("state" if model.has_decoder else "latent")
        plot = open_loop_error_plot(
            errors, reward_errors, what, ctx.log.scratch_dir() / "open_loop_error.png"
        )
        ctx.log.file(plot, "plots")
        if pixels and model.has_decoder and cfg.gif:
            frames = _dream_gif(model, batch, context, latents)
            ctx.log.file(
                save_gif(frames, ctx.log.scratch_dir() / "dream_vs_real.gif", 10), "videos"
            )

        bar.advance()
        starts = SequenceSampler(dataset, 1, ctx.device)
        if cfg.imagined_episodes:
            first = starts.sample(cfg.imagined_episodes, ctx.state.rng)["obs"][:, 0]
            if cfg.policy == "actor":
                act = actor_actions(ctx.state.artifacts["actor"], model)
            else:
                act = random_actions(ctx.state.rng, model.action_dim)
            ctx.produce("imagined", imagine_dataset(model, first, horizon, act))
        bar.advance()
        parallel = starts.sample(cfg.parallel, ctx.state.rng)["obs"][:, 0]
        rate = dream_throughput(model, parallel, horizon, ctx.state.rng)
        bar.advance()
    ctx.log.metrics(
        {
            "dream/transitions_per_s": rate,
            "dream/imagined_per_real": cfg.parallel * horizon / max(dataset.num_transitions, 1),
            "dream/horizon": float(horizon),
            # the headline: how wrong one step is, and how wrong the last one is
            "dream/open_loop_error_k1": errors[0],
            "dream/open_loop_error_at_horizon": errors[-1],
        }
    )
