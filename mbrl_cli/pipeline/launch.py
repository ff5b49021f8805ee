"""From a validated config (or an MLflow record) to a running Runner: the one path that
`run`, the stage commands, `--resume`, `reproduce` and sweep trials all take."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mbrl_cli.config import resolve_config
from mbrl_cli.config.schema import RunConfig
from mbrl_cli.errors import UserError
from mbrl_cli.tracking import TrackingStore

INPUT_TAG_PREFIX = "mbrl.input."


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


def _given_inputs(config: RunConfig, cli_inputs: dict[str, str] | None) -> dict[str, str]:
    """Inputs named in the config (`inputs.model`), overridden by command-line options."""
    from_config = {k: v for k, v in config.inputs.model_dump().items() if v}
    return {**from_config, **{k: v for k, v in (cli_inputs or {}).items() if v}}


def build_runner(launch: Launch, store: TrackingStore):
    """Checks everything that can be wrong before a run opens, then builds the Runner."""
    from mbrl_cli.data.relabel import check_goal_relabel
    from mbrl_cli.device import resolve_device
    from mbrl_cli.envs import describe_env
    from mbrl_cli.envs.gl import INSTALL_HINT, configure_rendering_backend
    from mbrl_cli.pipeline.artifacts import load_artifact
    from mbrl_cli.pipeline.cache import input_digest
    from mbrl_cli.pipeline.engine import Runner
    from mbrl_cli.pipeline.spec import load_pipeline
    from mbrl_cli.stages.policies import check_acting

    config = launch.config
    if config.env.obs == "pixels" and configure_rendering_backend() is None:
        raise UserError(INSTALL_HINT)
    pipeline = load_pipeline(config.pipeline) if launch.stage is None else None
    given = _given_inputs(config, launch.inputs)
    check_acting(config, pipeline.stage_names() if pipeline else [launch.stage], given)
    spec = describe_env(config.env)
    check_goal_relabel(
        config.model.goal_relabel,
        goal_task=spec.is_goal_task,
        pixels=spec.is_pixels,
        repeat=config.env.action_repeat,
    )
    device = resolve_device(config.device)
    paths = {name: store.fetch_artifact(uri) for name, uri in given.items()}
    loaded = {name: load_artifact(name, path, device) for name, path in paths.items()}
    runner = Runner(
        config,
        spec,
        store,
        preset=launch.preset,
        experiment=launch.experiment,
        run_name=launch.run_name,
        inputs=loaded,
        input_uris=given,
        input_keys={name: input_digest(path) for name, path in paths.items()},
        device=device,
        reuse=launch.reuse,
        parent_run_id=launch.parent_run_id,
        extra_tags=launch.tags,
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
    """The run's config (from its `config.yaml`), preset, stage and inputs, from MLflow alone."""
    run = store.get_run(run_id)
    tags = run.data.tags
    if tags.get("mbrl.kind") not in ("pipeline", "stage"):
        raise UserError(f"run {run_id} is not an mbrl pipeline or stage run")
    if tags.get("mlflow.parentRunId") and tags.get("mbrl.kind") == "stage":
        parent = tags["mlflow.parentRunId"]
        raise UserError(f"run {run_id} is a stage of pipeline run {parent}: give that id")
    text = store.read_text_artifact(run_id, "config.yaml")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "config.yaml"
        path.write_text(text)
        config = resolve_config(str(path), [])
    experiment = store.experiment_name(run.info.experiment_id)
    inputs = {k.removeprefix(INPUT_TAG_PREFIX): v for k, v in tags.items()
              if k.startswith(INPUT_TAG_PREFIX)}  # fmt: skip
    launch = Launch(
        config=config,
        preset=tags.get("mbrl.preset", "config"),
        stage=tags.get("mbrl.stage") if tags.get("mbrl.kind") == "stage" else None,
        inputs=inputs,
        experiment=experiment,
        run_name=run.info.run_name,
    )
    return Record(run_id, run.info.status, experiment, config, launch)


def resume(store: TrackingStore, run_id: str):
    """Continues a pipeline run that was killed or crashed, from its last checkpoint."""
    record = read_record(store, run_id)
    if record.launch.stage is not None:
        raise UserError(f"run {run_id} is a single stage; only pipeline runs can be resumed")
    if record.status == "FINISHED":
        raise UserError(f"run {run_id} already FINISHED: nothing to resume")
    runner, pipeline = build_runner(record.launch, store)
    return runner.resume_pipeline(pipeline, run_id)


def code_warnings(store: TrackingStore, run_id: str) -> list[str]:
    """Where the code that logged a run differs from the code running now."""
    from mbrl_cli.pipeline.provenance import code_digest, git_state

    tags: dict[str, Any] = store.get_run(run_id).data.tags
    warnings = []
    now = git_state().get("mbrl.git_commit")
    then = tags.get("mbrl.git_commit")
    if then and now and then != now:
        warnings.append(f"the run was logged at git commit {then[:12]}, this is {now[:12]}")
    if tags.get("mbrl.code_digest") and tags["mbrl.code_digest"] != code_digest():
        warnings.append("mbrl's source differs from the one that logged the run")
    return warnings


def reproduce(store: TrackingStore, run_id: str):
    """Re-runs a logged run from its own config.yaml into a new run."""
    record = read_record(store, run_id)
    launch = Launch(
        config=record.config,
        preset=record.launch.preset,
        stage=record.launch.stage,
        inputs=record.launch.inputs,
        experiment=record.experiment,
        run_name=f"reproduce-{run_id[:8]}",
        tags={"mbrl.reproduces": run_id},
    )
    return run(launch, store)
