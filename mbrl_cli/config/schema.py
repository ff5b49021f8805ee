"""The resolved config of a run: shared `env`, `seed`, `device` and one section per stage.

Every field has one dotted address (`collect.steps`, `env.id`) used alike on the CLI,
in presets, in MLflow params and in sweeps. Models are frozen: a config is never
mutated after validation; values derived from the env come back from the env factory.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Section(BaseModel):
    """Base of every config section: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class EnvConfig(Section):
    id: str = Field(
        "Pendulum-v1",
        description="The task: a registered id (Pendulum-v1, FetchReach-v4, "
        "dm_control/cartpole-swingup-v0), gymnasium's import form 'my_pkg:Arm-v0', or an "
        "entry point 'my_pkg.envs:ArmEnv' (a class or function returning a gymnasium Env).",
    )
    kwargs: dict[str, Any] = Field(
        default_factory=dict,
        description="Keyword arguments for the task's constructor (env.kwargs.size=3).",
    )
    obs: Literal["state", "pixels"] = Field(
        "state", description="state: the task's vector; pixels: 64x64x3 uint8 MuJoCo frames."
    )
    image_size: int = Field(64, ge=16, le=256, description="Side of a rendered frame (pixels).")
    frame_stack: int = Field(
        1, ge=1, le=8, description="Pixels: the last N frames stacked on the channel axis."
    )
    action_repeat: int = Field(
        1, ge=1, le=32, description="Raw env steps per agent action (auto: one per ~0.04 s)."
    )
    max_episode_steps: int | None = Field(
        None, ge=1, description="Episode length in raw env steps; null: the task's own limit."
    )


class CollectConfig(Section):
    steps: int = Field(
        1000,
        ge=1,
        description="Real env steps a collect stage gathers (per loop iteration); the "
        "episode it cuts goes on in the next one.",
    )
    seed_steps: int = Field(
        0, ge=0, description="Real env steps of random data before an online loop starts."
    )
    policy: Literal["random", "planner", "actor"] = Field("random", description="Behaviour policy.")
    exploration_noise: float = Field(
        0.3,
        ge=0.0,
        le=2.0,
        description="Std of Gaussian action noise added to a learned policy's actions (a "
        "planner's or an actor's) while it collects.",
    )


class EvaluateConfig(Section):
    episodes: int = Field(5, ge=1, le=1000, description="Evaluation episodes.")
    seed: int = Field(
        1_000_000,
        ge=0,
        lt=2**32 - 1000,
        description="Episode i is reset with seed+i: the same for every run.",
    )
    policy: Literal["random", "planner", "actor"] = Field(
        "random", description="Policy to evaluate."
    )
    every: int = Field(
        0,
        ge=0,
        description="Inside a loop: evaluate at the first pass end at least this many real "
        "steps after the last evaluation (0: each pass).",
    )
    in_loop: bool = Field(
        True,
        description="Evaluate inside a pipeline's loop; off: only the evaluations outside it "
        "(the final one).",
    )
    batched: bool = Field(
        False,
        description="Run the episodes side by side, the policy acting for all of them in one "
        "batched call per step. The random draws differ from one episode at a time, so "
        "returns differ within noise.",
    )
    overlap: bool | Literal["auto"] = Field(
        "auto",
        description="Inside a loop, evaluate in a worker process on a snapshot of the model "
        "while the loop collects and fits on (the threads are split between the two); the "
        "results are logged at the real-step count they measure. auto: on for planner "
        "evaluations on a CPU with 2+ threads, without loop.stop_at_target.",
    )
    video: bool = Field(False, description="Log a GIF of the first evaluation episode.")
    video_fps: int = Field(20, ge=1, le=60, description="Frames per second of the GIF.")


class MlpModelConfig(Section):
    ensemble: int = Field(1, ge=1, le=16, description="Ensemble members (PETS: 5).")
    spectral_norm: bool = Field(False, description="Bound each layer's Lipschitz constant.")
    jacobian_penalty: float = Field(
        0.0, ge=0.0, description="Weight of a penalty on the input-output Jacobian's norm."
    )
    max_epochs: int = Field(50, ge=1, description="Epochs per fit, with early stopping.")
    patience: int = Field(5, ge=1, description="Epochs without val improvement before stopping.")
    episodic: bool = Field(
        False,
        description="Learn where episodes end: a termination head on the next state, so "
        "plans and imagined returns stop counting past a predicted end. Where the reward "
        "alone says nothing (InvertedPendulum pays 1 per step, fallen or not, up to the "
        "end), a model without it cannot tell a falling pole from a balanced one.",
    )


class TDMPCModelConfig(Section):
    simnorm_group: int = Field(8, ge=2, description="SimNorm: softmax over groups of this size.")
    num_q: int = Field(5, ge=2, le=10, description="Q ensemble; two are sampled for the min.")
    horizon: int = Field(3, ge=1, le=16, description="Training horizon of the joint losses.")
    rho: float = Field(0.5, gt=0.0, le=1.0, description="Per-step decay of loss weights.")
    consistency_coef: float = Field(
        20.0, ge=0.0, description="Weight of the latent consistency loss (imagined vs encoded)."
    )
    reward_coef: float = Field(0.1, ge=0.0, description="Weight of the reward loss.")
    value_coef: float = Field(0.1, ge=0.0, description="Weight of the Q (TD) loss.")
    entropy_coef: float = Field(
        1e-4, ge=0.0, description="Entropy bonus of the policy prior, against its collapse."
    )
    q_norm: bool = Field(
        True,
        description="LayerNorm after each hidden layer of the Q ensemble, as TD-MPC2's Q; "
        "off: plain hidden layers.",
    )
    bins: int = Field(
        0,
        ge=0,
        le=255,
        description="Reward and Q heads as TD-MPC2's discrete regression: a softmax over this "
        "many bins evenly spaced on [-10, 10] in symlog space, trained by cross-entropy "
        "against the target's two-hot encoding (TD-MPC2: 101); a loss whose gradient does "
        "not grow with the error, so a far-off target cannot swamp the rest. 0: a scalar "
        "regressed in symlog space by squared error.",
    )

    tau: float = Field(0.01, gt=0.0, le=1.0, description="Target Q update rate.")
    td_lambda: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="TD targets as lambda-returns over the training window's real rewards: "
        "0 = one-step targets (TD-MPC2's); towards 1 each target sums more real rewards "
        "before it bootstraps, so a value learns what lies many steps ahead in fewer updates.",
    )
    normalize_obs: bool = Field(
        False,
        description="State observations: standardize each feature by the mean and std of the "
        "first fit's data (then fixed), so features on different scales weigh alike in the "
        "encoder.",
    )
    squash_obs: bool = Field(
        False,
        description="State observations: the symlog of each (standardized) feature, as "
        "DreamerV3 feeds vectors, so a feature far off the spread the first fit saw (a cart "
        "driven where random actions never took it) grows logarithmically and cannot "
        "swamp the others in the encoder.",
    )
    pixel_encoder: Literal["spatial", "dense"] = Field(
        "spatial",
        description="Pixels: 'spatial' = TD-MPC2's encoder, whose last conv features are the "
        "latent (latent_dim a multiple of 16) and whose training frames are randomly shifted "
        "by up to 3 pixels; 'dense' = 4 stride-2 convs and a linear layer to the latent.",
    )
    episodic: bool = Field(
        False,
        description="Learn where episodes end (a termination head, as TD-MPC2's episodic "
        "mode): plans and their end value stop counting past a predicted end.",
    )
    end_fraction: float = Field(
        0.1,
        ge=0.0,
        lt=1.0,
        description="episodic: share of each batch drawn from windows ending in a termination.",
    )
    return_floor: bool = Field(
        False,
        description="TD targets no lower than the discounted return that was observed to an "
        "episode's termination (a lower bound of Q where the task is deterministic): what "
        "lies a hundred steps ahead, a cart reaching the end of its rail, is known at once "
        "instead of after a hundred target updates. Episodes cut by the time limit, and "
        "windows with hindsight goals, have no such bound.",
    )

    @model_validator(mode="after")
    def _bins_span_the_range(self) -> TDMPCModelConfig:
        if self.bins in (1, 2):
            raise ValueError("model.tdmpc.bins must be 0 (scalar heads) or at least 3")
        return self


class RSSMModelConfig(Section):
    deter: int = Field(200, ge=8, description="Deterministic GRU state size.")
    stoch: int = Field(16, ge=1, description="Categorical latents (DreamerV3: 32).")
    classes: int = Field(16, ge=2, description="Classes per latent (DreamerV3: 32).")
    unimix: float = Field(0.01, ge=0.0, lt=1.0, description="Uniform mix into the categoricals.")
    cnn_depth: int = Field(16, ge=4, description="Conv encoder/decoder depth (DreamerV1: 32).")
    free_nats: float = Field(1.0, ge=0.0, description="KL below this many nats is not penalized.")
    kl_dynamics: float = Field(0.5, ge=0.0, description="KL balancing: prior towards posterior.")
    kl_representation: float = Field(0.1, ge=0.0, description="Posterior towards prior.")
    seq_len: int = Field(50, ge=2, le=500, description="Training sequence length.")


class ModelConfig(Section):
    kind: str = Field(
        "mlp",
        description="World model kind: mlp (state dynamics), tdmpc (latent model with Q and a "
        "policy prior) or rssm (Dreamer's recurrent state-space model).",
    )
    hidden: int = Field(200, ge=8, description="Hidden units of the MLPs.")
    layers: int = Field(3, ge=1, le=8, description="Hidden layers of the MLPs.")
    latent_dim: int = Field(64, ge=2, description="Latent size (tdmpc; rssm uses deter+stoch).")
    lr: float = Field(1e-3, gt=0.0, le=1.0, description="AdamW learning rate of the world model.")
    weight_decay: float = Field(0.0, ge=0.0, description="AdamW weight decay.")
    batch_size: int = Field(256, ge=1, description="Training windows per gradient update.")
    updates: int = Field(500, ge=0, description="Gradient updates per fit (tdmpc, rssm).")
    grad_clip: float = Field(20.0, gt=0.0, description="Max global gradient norm per update.")
    val_fraction: float = Field(0.1, ge=0.0, lt=1.0, description="Held-out episodes.")
    discount: float = Field(
        0.99, gt=0.0, le=1.0, description="Discount of the model's own value (tdmpc's Q)."
    )
    goal_relabel: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Goal tasks: fraction of training windows given a goal reached later "
        "in their episode, rewards recomputed by the task (hindsight relabeling).",
    )
    mlp: MlpModelConfig = Field(MlpModelConfig(), description="Settings of kind mlp.")
    tdmpc: TDMPCModelConfig = Field(TDMPCModelConfig(), description="Settings of kind tdmpc.")
    rssm: RSSMModelConfig = Field(RSSMModelConfig(), description="Settings of kind rssm.")

    @model_validator(mode="after")
    def _simnorm_groups_fit_the_latent(self) -> ModelConfig:
        if self.kind == "tdmpc" and self.latent_dim % self.tdmpc.simnorm_group:
            raise ValueError(
                f"model.latent_dim ({self.latent_dim}) must be a multiple of "
                f"model.tdmpc.simnorm_group ({self.tdmpc.simnorm_group})"
            )
        return self


class DreamConfig(Section):
    horizon: int = Field(30, ge=1, le=1000, description="Open-loop steps K compared with reality.")
    context: int = Field(5, ge=1, description="Real frames the rssm posterior sees first.")
    start_states: int = Field(64, ge=1, description="Real start windows for the error curve.")
    parallel: int = Field(4096, ge=1, description="Parallel dreams in the throughput measure.")
    imagined_episodes: int = Field(16, ge=0, description="Imagined episodes saved as a dataset.")
    policy: Literal["random", "actor"] = Field(
        "random", description="Who acts in the saved imagined episodes (actor: --actor)."
    )
    gif: bool = Field(True, description="Pixel models: real | reconstruction | dream GIF.")


class PlanConfig(Section):
    method: Literal["mppi", "cem"] = Field("mppi", description="Sampling-based planner.")
    horizon: int = Field(3, ge=1, le=100, description="Planning horizon H (TD-MPC2: 3).")
    use_value: bool = Field(True, description="Add gamma^H V(z_H) to each plan's score.")
    value_at: Literal["end", "every_step"] = Field(
        "end",
        description="end: a plan's score is its discounted predicted rewards plus "
        "gamma^H V(z_H). every_step: the mean of its H+1 n-step estimates, R_<k + "
        "gamma^k Q(z_k, a_k) for k < H and the end's, down to Q(z_0, a_0) at the real "
        "state, so a plan leans less on the model's far steps and the value's lag (needs "
        "a model with a learned Q(z, a): model.kind=tdmpc, whose estimates are the mean of "
        "two Q heads; one more batched call, 1.7x the time of an InvertedPendulum plan). "
        "auto: every_step for a tdmpc model where the task's episodes can end, else end.",
    )
    iterations: int = Field(
        6, ge=1, le=50, description="Refits of the sampling distribution per action."
    )
    samples: int = Field(512, ge=2, description="Candidate action sequences per iteration.")
    elites: int = Field(64, ge=1, description="Best candidates the distribution is refitted to.")
    policy_samples: int = Field(24, ge=0, description="Candidates drawn from the policy prior.")
    temperature: float = Field(0.5, gt=0.0, description="MPPI: weight exp(T * (score - max)).")
    mppi_action: Literal["mean", "elite"] = Field(
        "mean",
        description="MPPI acts on the weighted mean of the elites, or on one elite drawn with "
        "the weights (TD-MPC2's choice), which commits to one mode where the elites split "
        "between two (push left or right) that the mean would average into neither.",
    )
    particles: int = Field(
        1,
        ge=1,
        le=32,
        description="Rollouts of each candidate, its score their mean. An ensemble model "
        "spreads the copies over its members (PETS' particles), so a plan scores well only "
        "where the members agree, not where one of them errs in its favour. Costs as many "
        "model rows; with 1, each candidate meets one member.",
    )
    min_std: float = Field(0.05, gt=0.0, description="Floor of the sampling std per action.")
    max_std: float = Field(
        2.0, gt=0.0, description="Sampling std of the first iteration (and cap)."
    )
    momentum: float = Field(0.0, ge=0.0, lt=1.0, description="Keep this much of the old mean.")
    warm_start: bool = Field(True, description="Start from the previous step's plan, shifted.")
    discount: float = Field(
        0.99, gt=0.0, le=1.0, description="Discount of predicted rewards along a plan."
    )
    episodes: int = Field(1, ge=1, description="Episodes the plan stage acts for.")

    @model_validator(mode="after")
    def _sampling_is_consistent(self) -> PlanConfig:
        if self.elites > self.samples:
            raise ValueError(
                f"plan.elites ({self.elites}) must not exceed plan.samples ({self.samples})"
            )
        if self.particles > 1 and self.policy_samples > 0:
            raise ValueError(
                "plan.particles > 1 needs plan.policy_samples: 0 (the prior's actions would "
                "differ between the copies of a candidate)"
            )
        if self.value_at == "every_step" and not self.use_value:
            raise ValueError("plan.value_at=every_step needs plan.use_value=true")
        if self.min_std > self.max_std:
            raise ValueError(
                f"plan.min_std ({self.min_std}) must not exceed plan.max_std ({self.max_std})"
            )
        return self


class ActorConfig(Section):
    horizon: int = Field(15, ge=1, le=200, description="Imagination horizon (Dreamer: 15).")
    gradient_horizon: int | None = Field(
        None,
        ge=1,
        description="Imagined steps the actor's objective runs back through the model: its "
        "lambda-returns stop there on the critic's value, while the rollout goes on to "
        "`horizon` for the critic's targets. None: the whole horizon. Through unstable "
        "dynamics (a pole) the gradient multiplies by each step's growth.",
    )
    gradient_growth: float | None = Field(
        None,
        gt=1.0,
        description="A horizon for the actor's gradient that follows the model, row by "
        "row: a small change of the start latent is carried along each imagined path, and "
        "the row's lambda-returns stop on the critic's value at the last step where it has "
        "grown at most this many times (at least one step; never past "
        "`gradient_horizon`). Through a pole's unstable model it grows ~1.5x a step and "
        "so does the gradient. None: off. Costs one more forward rollout an update.",
    )
    use_value: bool = Field(True, description="off: returns are truncated reward sums (myopic).")
    return_lambda: float = Field(0.95, ge=0.0, le=1.0, description="lambda of the lambda-returns.")
    discount: float = Field(
        0.99, gt=0.0, le=1.0, description="Discount of the imagined returns and the critic."
    )
    updates: int = Field(100, ge=0, description="Actor-critic updates per train-actor call.")
    batch_size: int = Field(256, ge=1, description="Real start latents per update.")
    hidden: int = Field(256, ge=8, description="Hidden units of the actor and critic MLPs.")
    layers: int = Field(2, ge=1, le=6, description="Hidden layers of the actor and critic.")
    actor_lr: float = Field(3e-4, gt=0.0, description="Adam learning rate of the actor.")
    critic_lr: float = Field(3e-4, gt=0.0, description="Adam learning rate of the critic.")
    entropy_coef: float = Field(3e-4, ge=0.0, description="Entropy bonus of the actor.")
    slow_critic_tau: float = Field(
        0.02, gt=0.0, le=1.0, description="Update rate of the slow critic that gives targets."
    )
    critic_symlog: bool = Field(
        False,
        description="The critic regresses symlog(return) (DreamerV3), so large returns train "
        "as gently as small ones.",
    )
    grad_clip: float = Field(100.0, gt=0.0, description="Max gradient norm of the critic's update.")
    actor_grad_clip: float = Field(
        1.0,
        gt=0.0,
        description="Max gradient norm of the actor's update. Its gradient runs back through "
        "the model over the horizon, and on an unstable task (a pole) a rare rollout's is "
        "100-1000x the usual ~0.3: one such step threw a balancing actor to full push "
        "(docs/history.md).",
    )

    @model_validator(mode="after")
    def _gradient_within_the_rollout(self) -> ActorConfig:
        if self.gradient_horizon is not None and self.gradient_horizon > self.horizon:
            raise ValueError(
                f"actor.gradient_horizon ({self.gradient_horizon}) must not exceed "
                f"actor.horizon ({self.horizon})"
            )
        return self


class LoopConfig(Section):
    env_steps: int = Field(
        0, ge=0, description="Real env step budget of a pipeline's loop (seed steps included)."
    )
    stop_at_target: bool = Field(
        False,
        description="End the loop at the first evaluation that reaches the preset's target "
        "(real_steps_to_target is unchanged). The pipeline's steps after the loop still run.",
    )


class CheckpointConfig(Section):
    every: int = Field(
        1000,
        ge=1,
        description="Real env steps between pipeline checkpoints (one is also written at the "
        "end of every loop iteration); `mbrl run --resume RUN_ID` continues from the last.",
    )


class InputsConfig(Section):
    """Artifacts a preset starts from, e.g. a fitted model for an offline planning sweep."""

    dataset: str | None = Field(None, description="Episodes: runs:/<run_id>/dataset or a path.")
    model: str | None = Field(None, description="A world model: runs:/<run_id>/model or a path.")
    actor: str | None = Field(None, description="An actor: runs:/<run_id>/actor or a path.")


class RunConfig(Section):
    description: str = Field("", description="One line shown by `mbrl presets`.")
    pipeline: str = Field("collect-evaluate", description="Pipeline name from pipelines/.")
    seed: int = Field(
        0, ge=0, lt=2**32, description="Seeds python, numpy, torch and the envs (< 2^32)."
    )
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto: CUDA when present.")
    system_metrics: bool = Field(
        True,
        description="Log the machine's CPU, memory, disk and network (and GPU) use on pipeline "
        "runs as MLflow system metrics (system/...), every "
        "MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL seconds (10).",
    )
    target_return: float | None = Field(
        None, description="Evaluation return whose first reach logs real_steps_to_target."
    )
    target_success: float | None = Field(
        None, ge=0.0, le=1.0, description="Goal tasks: the success rate that counts as reached."
    )
    env: EnvConfig = Field(EnvConfig(), description="The task and how it is observed.")
    collect: CollectConfig = Field(
        CollectConfig(), description="collect: real steps gathered with a behaviour policy."
    )
    evaluate: EvaluateConfig = Field(
        EvaluateConfig(), description="evaluate: real returns of a policy on fixed seeds."
    )
    loop: LoopConfig = Field(LoopConfig(), description="A pipeline's online loop.")
    model: ModelConfig = Field(ModelConfig(), description="fit-model: the world model.")
    dream: DreamConfig = Field(
        DreamConfig(), description="dream: open-loop rollouts of the model against reality."
    )
    plan: PlanConfig = Field(
        PlanConfig(), description="The planner (MPPI/CEM in latent space) wherever it acts."
    )
    actor: ActorConfig = Field(
        ActorConfig(), description="train-actor: the actor-critic trained in imagination."
    )
    checkpoint: CheckpointConfig = Field(
        CheckpointConfig(), description="Pipeline checkpoints for --resume."
    )
    inputs: InputsConfig = Field(
        InputsConfig(), description="Artifacts a run starts from instead of making them."
    )

    @property
    def has_target(self) -> bool:
        """Whether evaluations are compared with a target (and real_steps_to_target logged)."""
        return self.target_return is not None or self.target_success is not None

    @model_validator(mode="after")
    def _stop_needs_a_target(self) -> RunConfig:
        if self.loop.stop_at_target and not self.has_target:
            raise ValueError("loop.stop_at_target needs target_return or target_success")
        if self.loop.stop_at_target and not self.evaluate.in_loop:
            raise ValueError("loop.stop_at_target needs evaluate.in_loop: the loop stops on one")
        return self

    @model_validator(mode="after")
    def _plans_discount_as_their_value(self) -> RunConfig:
        """A plan's end value gamma^H V(z_H) is only a return if V was learned with the
        plan's discount."""
        uses_model_value = self.plan.use_value and self.model.kind == "tdmpc"
        if uses_model_value and self.plan.discount != self.model.discount:
            raise ValueError(
                f"plan.discount ({self.plan.discount}) must equal model.discount "
                f"({self.model.discount}): the plans' end value was learned with it"
            )
        return self
