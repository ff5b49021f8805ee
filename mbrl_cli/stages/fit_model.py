"""fit-model: fit (or keep fitting) a world model on the real episodes."""

from __future__ import annotations

import numpy as np

from mbrl_cli.data.relabel import GoalRelabeler
from mbrl_cli.data.sequences import SequenceSampler
from mbrl_cli.envs import goal_reward_function
from mbrl_cli.errors import UserError
from mbrl_cli.loop.context import StageContext
from mbrl_cli.models.checkpoint import ModelCheckpoint
from mbrl_cli.stages.registry import register_stage

SMOOTHNESS_SAMPLES = 256


def model_for(ctx: StageContext) -> ModelCheckpoint:
    """The model in the loop state (or given as --model), else a fresh one of model.kind."""
    checkpoint = ctx.state.artifacts.get("model")
    if checkpoint is None:
        try:
            return ModelCheckpoint.fresh(ctx.config.model, ctx.spec, ctx.device)
        except ValueError as exc:
            raise UserError(f"model.kind: {exc}") from None
    if checkpoint.cfg.kind != ctx.config.model.kind:
        raise UserError(
            f"model.kind is {ctx.config.model.kind} but the given model is {checkpoint.cfg.kind}"
        )
    return checkpoint


@register_stage(
    "fit-model",
    inputs=("dataset", "model"),
    required_inputs=("dataset",),
    summary_metrics=("model/train_loss", "model/val_loss", "model/jacobian_spectral_norm"),
    reads=("model",),
    time_part="fit",
)
def fit_model(ctx: StageContext) -> None:
    """Fit the world model to real episodes (continuing from --model when given)."""
    dataset = ctx.state.artifacts["dataset"]
    checkpoint = model_for(ctx)
    relabel = None
    if ctx.config.model.goal_relabel > 0:
        reward = goal_reward_function(ctx.config.env)
        relabel = GoalRelabeler(ctx.config.model.goal_relabel, ctx.spec.goal_dim, reward)
    with ctx.progress("fit-model", total=ctx.config.model.updates, unit="updates") as bar:
        report = checkpoint.trainer.fit(
            dataset,
            ctx.state.rng,
            lambda values, update: ctx.log.metrics(values, step=update),
            relabel,
            progress=bar.set,
        )
    metrics = {
        "model/train_loss": report.train_loss,
        "model/val_loss": report.val_loss,
        "model/updates": float(checkpoint.trainer.total_updates),
        "model/updates_per_s": report.updates_per_s,
        "model/fit_seconds": report.seconds,
        **{f"model/{k}": v for k, v in report.parts.items()},
    }
    if checkpoint.model.has_jacobian_norm:
        sampler = SequenceSampler(dataset, 1, ctx.device)
        index = ctx.state.rng.integers(sampler.num_windows, size=SMOOTHNESS_SAMPLES)
        batch = sampler.batch(np.asarray(index))
        metrics["model/jacobian_spectral_norm"] = checkpoint.model.jacobian_spectral_norm(
            batch["obs"][:, 0].float(), batch["actions"][:, 0].float()
        )
    ctx.log.metrics(metrics)
    ctx.produce("model", checkpoint)
