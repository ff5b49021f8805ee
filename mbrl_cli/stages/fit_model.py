"""fit-model: fit (or keep fitting) a world model on the real episodes."""

from __future__ import annotations

import numpy as np
import torch

from mbrl_cli.data import Episodes
from mbrl_cli.data.relabel import GoalRelabeler
from mbrl_cli.data.sequences import SequenceSampler, observed_returns
from mbrl_cli.envs import goal_reward_function
from mbrl_cli.errors import UserError
from mbrl_cli.loop.context import StageContext
from mbrl_cli.models.checkpoint import ModelCheckpoint
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.stages.registry import register_stage

SMOOTHNESS_SAMPLES = 256
CALIBRATION_STATES = 256  # a pixel model encodes them in ~1 s on one core


@torch.no_grad()
def value_calibration(model: WorldModel, episodes: Episodes, discount: float) -> dict[str, float]:
    """The learned value of real states beside the discounted return that followed them:
    a value far under the returns the data shows makes short plans myopic, one far over
    them is what a planner exploits. The states are evenly spaced over those whose return
    is observed (no draw from the run's generator: the run's draws stay as they were).
    The value is the model's policy's, the returns the data's behaviour's (older, mostly
    worse, plans): a value of a learning agent should sit at or above them."""
    index, returns = observed_returns(episodes, discount)
    if not len(index):
        return {}
    pick = np.unique(np.linspace(0, len(index) - 1, CALIBRATION_STATES).astype(np.int64))
    obs = torch.as_tensor(episodes.flat()["observations"][index[pick]], device=model.device)
    was_training = model.training
    model.eval()
    values = model.value(model.initial_latent(obs)).double().cpu().numpy()
    model.train(was_training)
    observed = returns[pick]
    return {
        "model/value_mean": float(values.mean()),
        "model/value_observed_return": float(observed.mean()),
        "model/value_abs_error": float(np.abs(values - observed).mean()),
    }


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
    if checkpoint.model.has_value:
        metrics |= value_calibration(checkpoint.model, dataset, ctx.config.model.discount)
    ctx.log.metrics(metrics)
    ctx.produce("model", checkpoint)
