"""train-actor: a Dreamer actor-critic trained only on imagined rollouts."""

from __future__ import annotations

import numpy as np
import torch

from mbrl_cli.actor_critic.checkpoint import ActorCheckpoint
from mbrl_cli.data.sequences import SequenceSampler, observation_mask
from mbrl_cli.loop.context import StageContext
from mbrl_cli.stages.registry import register_stage


def start_latents(ctx: StageContext, world, sampler: SequenceSampler, count: int) -> torch.Tensor:
    """Latents of real states (the posterior's, for a recurrent model), [count, D]; from
    padded windows, only those of observations that happened."""
    windows = max(1, -(-count // (sampler.length + 1)))
    chunks, found = [], 0
    while found < count:
        batch = sampler.sample(windows, ctx.state.rng)
        with torch.no_grad():
            latents = world.observe(batch["obs"], batch["actions"])
        if "mask" in batch:
            latents = latents[observation_mask(batch["mask"])]
        else:
            latents = latents.flatten(0, 1)
        chunks.append(latents)
        found += latents.shape[0]
    latents = torch.cat(chunks)
    pick = torch.as_tensor(
        ctx.state.rng.permutation(latents.shape[0])[:count], device=latents.device
    )
    return latents[pick]


@register_stage(
    "train-actor",
    inputs=("model", "dataset", "actor"),
    required_inputs=("model", "dataset"),
    summary_metrics=("actor/imagined_return", "actor/critic_loss"),
    reads=("actor", "model"),
    time_part="actor",
)
def train_actor(ctx: StageContext) -> None:
    """Train the actor and critic inside the world model, from real start latents."""
    cfg = ctx.config.actor
    world, dataset = ctx.state.artifacts["model"], ctx.state.artifacts["dataset"]
    checkpoint = ctx.state.artifacts.get("actor")
    if checkpoint is None:
        checkpoint = ActorCheckpoint.fresh(cfg, world, ctx.device)
    checkpoint.world = world  # the model keeps learning; the actor follows the current one
    model = world.model
    model.eval()
    length = model.context_steps
    sampler = SequenceSampler(
        dataset, length, ctx.device, shorten=True, pad_ends=model.pads_episode_ends
    )
    history: list[dict[str, torch.Tensor]] = []
    with ctx.progress("train-actor", total=cfg.updates, unit="updates") as bar:
        for _ in range(cfg.updates):
            starts = start_latents(ctx, model, sampler, cfg.batch_size)
            history.append(checkpoint.agent.update(model, starts))
            bar.advance()
    if history:  # the last 20 updates' means, read from the device at once
        keys = list(history[0])
        rows = torch.stack([torch.stack([h[k].float() for k in keys]) for h in history[-20:]])
        columns = zip(*rows.tolist(), strict=True)
        ctx.log.metrics({k: float(np.mean(c)) for k, c in zip(keys, columns, strict=True)})
        ctx.log.metrics({"actor/updates": float(checkpoint.agent.updates)})
    ctx.produce("actor", checkpoint)
