"""evaluate: real returns of a policy over fixed evaluation seeds, optionally a GIF.

Inside a loop with `evaluate.overlap` on, the episodes run in a background worker on a
snapshot of the model while the loop goes on, and the results are logged at the real-step
count they measure when they come back. An evaluation draws its random numbers (numpy
and torch) from its own seed, (run seed, real steps), in-process or not: it measures the
same thing either way and never shifts the randomness of training.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbrl_cli.config.schema import RunConfig
from mbrl_cli.envs import EnvSpec, MbrlEnv, make_env
from mbrl_cli.loop.background import BackgroundWork
from mbrl_cli.loop.context import StageContext, StageLog
from mbrl_cli.loop.state import Evaluation, LoopState
from mbrl_cli.policies.factory import POLICY_SECTIONS, make_policy, policy_metrics
from mbrl_cli.policies.rollout import run_episode, run_episodes_side_by_side
from mbrl_cli.stages.registry import register_stage
from mbrl_cli.video import save_gif

POLICY_ARTIFACTS = ("model", "actor")  # what an evaluated policy may act through


@dataclass
class Measured:
    env_steps: int
    metrics: dict[str, float]  # eval/* (mirrored onto the pipeline's run)
    acting: dict[str, float]  # what the policy reports of its acting (plan/*)
    success_rate: float | None
    gif: Path | None


@dataclass
class EvaluationJob:
    """An evaluation as the background worker receives it: the artifacts as bytes."""

    config: RunConfig
    spec: EnvSpec
    stage: str
    env_steps: int
    artifacts: dict[str, bytes]
    gif: Path | None


def _due(ctx: StageContext) -> bool:
    if ctx.in_loop and not ctx.config.evaluate.in_loop:
        return False
    done = [e.env_steps for e in ctx.state.evaluations] + ctx.state.pending_evaluations
    last = max(done, default=None)
    if last is None or ctx.args.get("final", False):
        return last is None or last != ctx.state.env_steps
    every = ctx.config.evaluate.every
    return ctx.state.env_steps - last >= max(every, 1)


def _seeds(config: RunConfig, env_steps: int) -> tuple[np.random.Generator, int]:
    """The evaluation's numpy generator and torch seed: fixed by the run's seed and the
    real-step count, whatever ran before it."""
    key = [config.seed, env_steps, 1]
    torch_seed = int(np.random.SeedSequence([*key, 2]).generate_state(1)[0])
    return np.random.default_rng(key), torch_seed


def measure(
    config: RunConfig,
    spec: EnvSpec,
    stage: str,
    env_steps: int,
    artifacts: dict[str, Any],
    env: Callable[[str], MbrlEnv],
    gif: Path | None,
    on_step: Callable[[int], None] = lambda steps: None,
) -> Measured:
    """Runs the evaluation episodes and summarizes them."""
    cfg = config.evaluate
    rng, torch_seed = _seeds(config, env_steps)
    devices = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(torch_seed)
        policy = make_policy(cfg.policy, rng, stage=stage, plan=config.plan,
                             action_dim=spec.action_dim, artifacts=artifacts)  # fmt: skip
        seeds = [cfg.seed + i for i in range(cfg.episodes)]
        first = env("video" if cfg.video else "eval")
        if cfg.batched and cfg.episodes > 1:
            envs = [first] + [env(f"eval-{i}") for i in range(1, cfg.episodes)]
            results = run_episodes_side_by_side(
                envs, policy, seeds, explore=False, record_first=cfg.video, on_step=on_step
            )
        else:
            results = [run_episode(first, policy, seed=seed, explore=False,
                                   record_frames=cfg.video and i == 0, on_step=on_step)
                       for i, seed in enumerate(seeds)]  # fmt: skip
        acting = policy_metrics(policy)
    returns = np.array([r.total_reward for r in results])
    metrics = {
        "eval/return_mean": float(returns.mean()),
        "eval/return_std": float(returns.std()),
        "eval/episode_length_mean": float(np.mean([len(r.episode["actions"]) for r in results])),
    }
    success_rate = None
    if spec.is_goal_task:
        success_rate = float(np.mean([r.success for r in results]))
        metrics["eval/success_rate"] = success_rate
    if cfg.video and gif is not None:
        rewards = results[0].episode["rewards"]
        so_far = np.concatenate([[0.0], np.cumsum(rewards)])  # frame t follows t actions
        captions = [f"step {t}  return {r:.1f}" for t, r in enumerate(so_far)]
        save_gif(results[0].frames, gif, cfg.video_fps, captions[: len(results[0].frames)])
    else:
        gif = None
    return Measured(env_steps, metrics, acting, success_rate, gif)


def measure_in_background(job: EvaluationJob) -> Measured:
    """The worker's side: the artifacts rebuilt from bytes, envs of its own."""
    from mbrl_cli.actor_critic.checkpoint import ActorCheckpoint
    from mbrl_cli.models.checkpoint import ModelCheckpoint

    payloads = {name: torch.load(io.BytesIO(data), weights_only=True)
                for name, data in job.artifacts.items()}  # fmt: skip
    artifacts: dict[str, Any] = {}
    if "model" in payloads:
        artifacts["model"] = ModelCheckpoint.from_payload(payloads["model"], "cpu")
    if "actor" in payloads:
        actor = ActorCheckpoint.from_payload(payloads["actor"], "cpu")
        if "model" in artifacts:
            actor.world = artifacts["model"]  # one model, as in the loop
        artifacts["actor"] = actor
    envs: dict[str, MbrlEnv] = {}

    def env(role: str) -> MbrlEnv:
        if role not in envs:
            envs[role] = make_env(job.config.env, render_video=role == "video")
        return envs[role]

    try:
        return measure(job.config, job.spec, job.stage, job.env_steps, artifacts, env, job.gif)
    finally:
        for opened in envs.values():
            opened.close()


def record(log: StageLog, state: LoopState, result: Measured) -> None:
    """Logs a measured evaluation at its real-step count and adds it to the history."""
    if result.env_steps in state.pending_evaluations:
        state.pending_evaluations.remove(result.env_steps)
    log.metrics(result.metrics, step=result.env_steps, parent=True)
    log.metrics(result.acting, step=result.env_steps)
    state.add_evaluation(
        Evaluation(result.env_steps, result.metrics["eval/return_mean"], result.success_rate)
    )
    if result.gif is not None:
        log.file(result.gif, "videos")


def _artifact_bytes(value: Any) -> bytes:
    buffer = io.BytesIO()
    torch.save(value.payload(), buffer)  # a copy: training goes on updating the live weights
    return buffer.getvalue()


def submit(ctx: StageContext, background: BackgroundWork, env_steps: int) -> None:
    """Hands the evaluation at `env_steps` of the current artifacts to the background."""
    cfg = ctx.config.evaluate
    artifacts = {name: _artifact_bytes(ctx.state.artifacts[name])
                 for name in POLICY_ARTIFACTS if name in ctx.state.artifacts}  # fmt: skip
    gif = ctx.log.scratch_dir() / f"eval_{env_steps}.gif" if cfg.video else None
    job = EvaluationJob(ctx.config, ctx.spec, ctx.stage, env_steps, artifacts, gif)
    versions = tuple(ctx.state.versions.get(name, 0) for name in POLICY_ARTIFACTS)
    ctx.state.pending_evaluations.append(env_steps)
    log, state = ctx.log, ctx.state
    background.submit((env_steps, versions), measure_in_background, job,
                      lambda result: record(log, state, result))  # fmt: skip


def resubmit_pending(ctx: StageContext, background: BackgroundWork) -> None:
    """After a resume: the evaluations that were in flight at the checkpoint, again (the
    checkpoint holds the artifacts they were measuring)."""
    pending, ctx.state.pending_evaluations = ctx.state.pending_evaluations, []
    for env_steps in pending:
        submit(ctx, background, env_steps)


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
    background = ctx.background
    in_background = background is not None and ctx.in_loop and not ctx.args.get("final", False)
    if background is not None and not in_background:
        background.wait()  # the final evaluation comes after every other
    if not _due(ctx):
        return
    if in_background:
        assert background is not None
        submit(ctx, background, ctx.state.env_steps)
        return
    cfg = ctx.config.evaluate
    per = ctx.spec.max_episode_steps * ctx.spec.action_repeat  # raw steps of a full episode
    gif = ctx.log.scratch_dir() / f"eval_{ctx.state.env_steps}.gif" if cfg.video else None
    with ctx.progress("evaluate", total=cfg.episodes * per, unit="steps") as bar:
        result = measure(ctx.config, ctx.spec, ctx.stage, ctx.state.env_steps,
                         ctx.state.artifacts, ctx.env, gif, on_step=bar.advance)  # fmt: skip
    record(ctx.log, ctx.state, result)
