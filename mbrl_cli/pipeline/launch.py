"""From a validated config (or an MLflow record) to a running Runner: the one path that
`run`, the stage commands, `--resume`, `reproduce` and sweep trials all take."""

from __future__ import annotations

import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mbrl_cli.config import resolve_config
from mbrl_cli.config.schema import RunConfig
from mbrl_cli.errors import UserError
from mbrl_cli.tracking import TrackingStore
from mbrl_cli.tracking import tags as tag

if TYPE_CHECKING:
    from mbrl_cli.envs import EnvSpec
    from mbrl_cli.pipeline.spec import Pipeline

# Which artifact each learned policy acts from, and which stage makes it.
NEEDS = {"planner": "model", "actor": "actor"}
MADE_BY = {"fit-model": "model", "train-actor": "actor"}


@dataclass(frozen=True)
class Launch:
    """What to run and where its record goes."""

    config: RunConfig
    preset: str
    stage: str | None = None
    inputs: dict[str, str] | None = None  # artifact name -> URI given on the command line
    experiment: str | None = None
    run_name: str | None = None
    reuse: bool = False
    parent_run_id: str | None = None
    tags: dict[str, str] | None = None
    threads: int | None = None  # torch's intra-op threads; None: sized from the cores


def _given_inputs(config: RunConfig, cli_inputs: dict[str, str] | None) -> dict[str, str]:
    """Inputs named in the config (`inputs.model`), overridden by command-line options."""
    from_config = {k: v for k, v in config.inputs.model_dump().items() if v}
    return {**from_config, **{k: v for k, v in (cli_inputs or {}).items() if v}}


def check_model_kind(config: RunConfig) -> type:
    """The registered class of `model.kind` (a UserError naming the known kinds if none)."""
    from mbrl_cli.models import MODEL_KINDS

    if config.model.kind not in MODEL_KINDS:
        known = ", ".join(sorted(MODEL_KINDS))
        raise UserError(f"model.kind: unknown kind '{config.model.kind}' (known: {known})")
    return MODEL_KINDS[config.model.kind]


def check_acting(config: RunConfig, stages: Iterable[str], inputs: Iterable[str]) -> None:
    """Before any run opens: every policy a stage will use has what it acts from."""
    from mbrl_cli.models import MODEL_KINDS

    stages = list(stages)
    available = set(inputs) | {MADE_BY[s] for s in stages if s in MADE_BY}
    wanted = []
    if "collect" in stages:
        wanted.append(("collect.policy", config.collect.policy))
    if "evaluate" in stages:
        wanted.append(("evaluate.policy", config.evaluate.policy))
    if "dream" in stages and config.dream.policy == "actor":
        wanted.append(("dream.policy", "actor"))
    for address, name in wanted:
        need = NEEDS.get(name)
        if need is not None and need not in available:
            raise UserError(f"{address}={name} needs a {need} (--{need} or a stage that makes one)")
    planning = "plan" in stages or "planner" in (config.collect.policy, config.evaluate.policy)
    kind = check_model_kind(config)
    needs_critic = not kind.has_value and "actor" not in available
    if planning and config.plan.use_value and needs_critic:
        with_value = sorted(k for k, c in MODEL_KINDS.items() if c.has_value)
        raise UserError(
            f"plan.use_value=true needs a value: model.kind={' or '.join(with_value)}, or a "
            "critic from train-actor (or --actor); else set plan.use_value=false"
        )
    if planning and config.plan.value_at == "every_step" and not kind.has_action_value:
        with_q = sorted(k for k, c in MODEL_KINDS.items() if c.has_action_value)
        raise UserError(
            f"plan.value_at=every_step needs a learned Q(z, a): model.kind={' or '.join(with_q)}"
            f" (model.kind is {config.model.kind}); else set plan.value_at=end"
        )


def check_fits_task(name: str, uri: str, value: Any, spec: EnvSpec) -> None:
    """An input made on another task (other observation or action shapes) is refused
    before any run opens, naming both tasks' shapes."""
    made_for = getattr(value, "spec", None) or getattr(getattr(value, "world", None), "spec", None)
    if made_for is not None:
        theirs = (tuple(made_for.obs_shape), made_for.action_dim, made_for.env_id)
    elif hasattr(value, "flat") and len(value):
        flat = value.flat()
        obs, actions = flat["observations"], flat["actions"]
        theirs = (tuple(obs.shape[1:]), int(actions.shape[1]), "its task")
    else:
        return
    ours = (tuple(spec.obs_shape), spec.action_dim)
    if theirs[:2] != ours:
        raise UserError(
            f"--{name} {uri[:120]}: made for {theirs[2]} (observations {theirs[0]}, actions "
            f"{theirs[1]}), but env.id={spec.env_id} has observations {ours[0]}, actions {ours[1]}"
        )


def _note_undigested(paths: dict[str, Path]) -> None:
    """Says which inputs carry no digest (a bare file): nothing vouches for their bytes."""
    from mbrl_cli.console import stderr
    from mbrl_cli.data.digests import META_NAME

    for name, path in paths.items():
        folder = path if path.is_dir() else path.parent
        if not (folder / META_NAME).is_file():
            stderr.print(
                f"note: --{name} {path} carries no digest ({META_NAME}); its own checks "
                "(archive checksums, names and shapes) passed",
                highlight=False,
                markup=False,
            )


def _check_config(launch: Launch, given: Iterable[str]) -> tuple[Pipeline | None, EnvSpec]:
    """The checks that need no store: the model kind, rendering, the pipeline, what acts,
    the task itself (built once), goal relabeling."""
    from mbrl_cli.data.relabel import check_goal_relabel
    from mbrl_cli.envs import describe_env
    from mbrl_cli.envs.gl import INSTALL_HINT, configure_rendering_backend
    from mbrl_cli.pipeline.spec import load_pipeline

    config = launch.config
    check_model_kind(config)
    if config.env.obs == "pixels" and configure_rendering_backend() is None:
        raise UserError(INSTALL_HINT)
    pipeline = load_pipeline(config.pipeline) if launch.stage is None else None
    check_acting(config, pipeline.stage_names() if pipeline else [launch.stage], given)
    spec = describe_env(config.env)
    check_goal_relabel(
        config.model.goal_relabel,
        goal_task=spec.is_goal_task,
        pixels=spec.is_pixels,
        repeat=config.env.action_repeat,
    )
    return pipeline, spec


def dry_run(launch: Launch) -> str:
    """What `mbrl run --dry-run` shows after every check a real run makes before opening a
    run (inputs are named, not fetched): the steps, the task, the resolved config."""
    from mbrl_cli.config.resolve import config_yaml

    given = _given_inputs(launch.config, launch.inputs)
    pipeline, spec = _check_config(launch, given)
    steps = pipeline.describe() if pipeline is not None else f"the stage {launch.stage} alone"
    shape = "x".join(str(n) for n in spec.obs_shape)
    lines = [
        f"# {launch.preset}: {steps}",
        f"# task: {spec.env_id}, {spec.obs_kind} observations {shape}, {spec.action_dim} "
        f"action dims, episodes of {spec.max_episode_steps} steps"
        + (f" (each action {spec.action_repeat} raw steps)" if spec.action_repeat > 1 else ""),
        *(f"# input {name}: {uri}" for name, uri in given.items()),
        *(
            [f"# derived from the task: {launch.tags[tag.DERIVED]} (mbrl config show: why)"]
            if launch.tags and tag.DERIVED in launch.tags
            else []
        ),
        "# dry run: nothing was run and no MLflow run was opened",
        config_yaml(launch.config).rstrip(),
    ]
    return "\n".join(lines)


def build_runner(launch: Launch, store: TrackingStore):
    """Checks everything that can be wrong before a run opens, then builds the Runner."""
    from mbrl_cli.allocator import keep_freed_memory
    from mbrl_cli.device import resolve_device
    from mbrl_cli.pipeline.artifacts import load_artifact
    from mbrl_cli.pipeline.cache import input_digest
    from mbrl_cli.pipeline.engine import Runner
    from mbrl_cli.threads import configure_threads

    config = launch.config
    given = {k: store.resolve_uri(v) for k, v in _given_inputs(config, launch.inputs).items()}
    pipeline, spec = _check_config(launch, given)
    device = resolve_device(config.device)
    configure_threads(launch.threads)
    keep_freed_memory()  # plans and updates reuse freed pages instead of faulting in new ones
    paths = {name: store.fetch_artifact(uri) for name, uri in given.items()}
    loaded = {name: load_artifact(name, path, device) for name, path in paths.items()}
    for name, value in loaded.items():
        check_fits_task(name, given[name], value, spec)
    _note_undigested(paths)
    runner = Runner(
        replace(launch, inputs=given),
        spec,
        store,
        inputs=loaded,
        input_keys={name: input_digest(path) for name, path in paths.items()},
        device=device,
    )
    return runner, pipeline


def run(launch: Launch, store: TrackingStore):
    runner, pipeline = build_runner(launch, store)
    if pipeline is None:
        assert launch.stage is not None
        return runner.run_stage(launch.stage)
    return runner.run_pipeline(pipeline)


@dataclass(frozen=True)
class Record:
    """A logged run as `resume` and `reproduce` need it."""

    run_id: str
    status: str
    experiment: str
    config: RunConfig
    launch: Launch


def read_record(store: TrackingStore, run_id: str) -> Record:
    """The run's config (from its `config.yaml`), preset, stage and inputs, from MLflow alone;
    `run_id` may be a unique prefix."""
    run = store.get_run(run_id)
    run_id = run.run_id
    if run.kind not in (tag.PIPELINE, tag.STAGE_RUN):
        raise UserError(f"run {run_id} is not an mbrl pipeline or stage run")
    if run.parent_id and run.kind == tag.STAGE_RUN:
        raise UserError(f"run {run_id} is a stage of pipeline run {run.parent_id}: give that id")
    text = store.read_text_artifact(run_id, "config.yaml")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "config.yaml"
        path.write_text(text)
        config = resolve_config(str(path), [])
    experiment = store.experiment_name(run.experiment_id)
    launch = Launch(
        config=config,
        preset=run.tags.get(tag.PRESET, "config"),
        stage=run.stage if run.kind == tag.STAGE_RUN else None,
        inputs=run.inputs,
        experiment=experiment,
        run_name=run.name,
        threads=int(threads) if (threads := run.tags.get(tag.THREADS, "")).isdigit() else None,
    )
    return Record(run_id, run.status, experiment, config, launch)


def resume(store: TrackingStore, run_id: str):
    """Continues a pipeline run that was killed or crashed, from its last checkpoint."""
    record = read_record(store, run_id)
    run_id = record.run_id
    if record.launch.stage is not None:
        raise UserError(f"run {run_id} is a single stage; only pipeline runs can be resumed")
    if record.status == "FINISHED":
        raise UserError(f"run {run_id} already FINISHED: nothing to resume")
    runner, pipeline = build_runner(record.launch, store)
    return runner.resume_pipeline(pipeline, run_id)


def code_warnings(store: TrackingStore, run_id: str) -> list[str]:
    """Where the code, packages or CPU that logged a run differ from these: each can change
    a re-run's numbers."""
    from mbrl_cli.pipeline.provenance import (
        TRACKED_PACKAGES,
        code_digest,
        cpu_name,
        git_state,
        package_versions,
    )

    tags = store.get_run(run_id).tags
    warnings = []
    now = git_state().get(tag.GIT_COMMIT)
    then = tags.get(tag.GIT_COMMIT)
    if then and now and then != now:
        warnings.append(f"the run was logged at git commit {then[:12]}, this is {now[:12]}")
    if tags.get(tag.CODE_DIGEST) and tags[tag.CODE_DIGEST] != code_digest():
        warnings.append("mbrl's source differs from the one that logged the run")
    versions = package_versions()
    for package in TRACKED_PACKAGES:
        logged, here = tags.get(tag.version_tag(package)), versions[tag.version_tag(package)]
        if logged and logged != here:
            warnings.append(f"the run was logged with {package} {logged}, this is {here}")
    if tags.get(tag.CPU) and tags[tag.CPU] != cpu_name():
        warnings.append(
            f"the run was logged on {tags[tag.CPU]}, this is {cpu_name()}: "
            "its float kernels can round the same seed differently"
        )
    return warnings


def reproduce(store: TrackingStore, run_id: str):
    """Re-runs a logged run from its own config.yaml into a new run."""
    record = read_record(store, run_id)
    run_id = record.run_id
    launch = Launch(
        config=record.config,
        preset=record.launch.preset,
        stage=record.launch.stage,
        inputs=record.launch.inputs,
        experiment=record.experiment,
        run_name=f"reproduce-{run_id[:8]}",
        tags={tag.REPRODUCES: run_id},
        threads=record.launch.threads,
    )
    return run(launch, store)
