"""The resolved config of a run: shared `env`, `seed`, `device` and one section per stage.

Every field has one dotted address (`collect.steps`, `env.id`) used alike on the CLI,
in presets, in MLflow params and in sweeps. Models are frozen: a config is never
mutated after validation; values derived from the env come back from the env factory.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class Section(BaseModel):
    """Base of every config section: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class EnvConfig(Section):
    id: str = Field("Pendulum-v1", description="Gymnasium or gymnasium-robotics task id.")
    obs: Literal["state", "pixels"] = Field(
        "state", description="state: the task's vector; pixels: 64x64x3 uint8 MuJoCo frames."
    )
    image_size: int = Field(64, ge=16, le=256, description="Side of a rendered frame (pixels).")
    action_repeat: int = Field(1, ge=1, le=32, description="Raw env steps per agent action.")
    max_episode_steps: int | None = Field(
        None, ge=1, description="Episode length in raw env steps; null: the task's own limit."
    )


class CollectConfig(Section):
    steps: int = Field(
        1000, ge=1, description="Real env steps a collect stage gathers (per loop iteration)."
    )
    seed_steps: int = Field(
        0, ge=0, description="Real env steps of random data before an online loop starts."
    )
    policy: Literal["random"] = Field("random", description="Behaviour policy.")
    exploration_noise: float = Field(
        0.3, ge=0.0, le=2.0, description="Std of Gaussian action noise for learned policies."
    )


class EvaluateConfig(Section):
    episodes: int = Field(5, ge=1, le=1000, description="Evaluation episodes.")
    seed: int = Field(
        1_000_000, ge=0, description="Episode i is reset with seed+i: the same for every run."
    )
    policy: Literal["random"] = Field("random", description="Policy to evaluate.")
    every: int = Field(
        0, ge=0, description="Inside a loop: evaluate every this many real steps (0: each pass)."
    )
    video: bool = Field(False, description="Log a GIF of the first evaluation episode.")
    video_fps: int = Field(20, ge=1, le=60)


class LoopConfig(Section):
    env_steps: int = Field(
        0, ge=0, description="Real env step budget of a pipeline's loop (seed steps included)."
    )


class RunConfig(Section):
    description: str = Field("", description="One line shown by `mbrl presets`.")
    pipeline: str = Field("collect-evaluate", description="Pipeline name from pipelines/.")
    seed: int = Field(0, ge=0, description="Seeds python, numpy, torch and the envs.")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto: CUDA when present.")
    target_return: float | None = Field(
        None, description="Evaluation return whose first reach logs real_steps_to_target."
    )
    env: EnvConfig = EnvConfig()
    collect: CollectConfig = CollectConfig()
    evaluate: EvaluateConfig = EvaluateConfig()
    loop: LoopConfig = LoopConfig()
