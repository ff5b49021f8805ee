"""The `mbrl` command. Commands are thin: resolve the config once, then call the engine.

Exit status: 0 done, 1 a run crashed (marked FAILED), 2 bad input (nothing left RUNNING),
130 interrupted (runs marked KILLED).
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from mbrl_cli import __version__
from mbrl_cli.errors import UserError

app = typer.Typer(
    name="mbrl",
    help="Learn a world model of a robot task, then act inside it; every run tracked in MLflow.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Inspect configs.", no_args_is_help=True)
app.add_typer(config_app, name="config")

PresetArg = Annotated[
    str, typer.Argument(help="A preset name (see `mbrl presets`) or a YAML file.")
]
OverridesArg = Annotated[
    list[str] | None, typer.Argument(help="Overrides: dotted.key=value, the value parsed as YAML.")
]
TrackingUriOpt = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        envvar="MLFLOW_TRACKING_URI",
        help="MLflow store; default sqlite:///runs/mlflow.db under the current directory.",
    ),
]
ExperimentOpt = Annotated[str | None, typer.Option(help="MLflow experiment; default: the preset.")]
RunNameOpt = Annotated[str | None, typer.Option(help="MLflow run name.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON summary on stdout.")]
DatasetOpt = Annotated[
    str | None,
    typer.Option(help="Episodes to start from: runs:/<run_id>/dataset or a local path."),
]
ActorOpt = Annotated[
    str | None,
    typer.Option(
        help="An actor (with its critic and world model): runs:/<run_id>/actor or a path."
    ),
]
ModelOpt = Annotated[
    str | None,
    typer.Option(help="A world model: runs:/<run_id>/model or a local path."),
]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"mbrl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version.")
    ] = False,
) -> None:
    """Stages: collect, fit-model, dream, train-actor, plan, evaluate; `mbrl run PRESET`
    chains them into a pipeline."""


def _fail(message: str, code: int) -> None:
    from mbrl_cli.console import stderr

    stderr.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _execute(
    preset: str,
    overrides: list[str] | None,
    *,
    stage: str | None,
    tracking_uri: str | None,
    experiment: str | None,
    run_name: str | None,
    as_json: bool,
    inputs: dict[str, str | None] | None = None,
) -> None:
    """Validate everything that can be wrong with the input, then open the runs."""
    from mbrl_cli.config import resolve_config
    from mbrl_cli.envs.gl import INSTALL_HINT, configure_rendering_backend

    store = None
    try:
        config = resolve_config(preset, overrides or [])
        if config.env.obs == "pixels" and configure_rendering_backend() is None:
            raise UserError(INSTALL_HINT)
        from mbrl_cli.device import resolve_device
        from mbrl_cli.envs import describe_env
        from mbrl_cli.pipeline.artifacts import load_artifact
        from mbrl_cli.pipeline.engine import RunFailed, Runner
        from mbrl_cli.pipeline.spec import load_pipeline
        from mbrl_cli.stages.policies import check_acting
        from mbrl_cli.tracking import TrackingStore

        pipeline = load_pipeline(config.pipeline) if stage is None else None
        given = {k: v for k, v in (inputs or {}).items() if v}
        check_acting(config, pipeline.stage_names() if pipeline else [stage], given)
        spec = describe_env(config.env)
        device = resolve_device(config.device)
        store = TrackingStore(tracking_uri)
        loaded = {k: load_artifact(k, store.fetch_artifact(v), device) for k, v in given.items()}
        runner = Runner(
            config,
            spec,
            store,
            preset=Path(preset).stem,
            experiment=experiment,
            run_name=run_name,
            inputs=loaded,
            input_uris=given,
            device=device,
        )
        result = runner.run_stage(stage) if pipeline is None else runner.run_pipeline(pipeline)
    except UserError as exc:
        _fail(str(exc), 2)
    except RunFailed as exc:
        _fail(str(exc), 1)
    except KeyboardInterrupt:
        _fail("interrupted: runs marked KILLED", 130)
    finally:
        if store is not None:
            store.close()
    if as_json:
        typer.echo(json.dumps(result.as_json()))
    else:
        typer.echo(result.run_id)


@app.command()
def run(
    preset: PresetArg,
    overrides: OverridesArg = None,
    tracking_uri: TrackingUriOpt = None,
    experiment: ExperimentOpt = None,
    run_name: RunNameOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Run a preset's pipeline: a parent MLflow run with one nested run per stage."""
    _execute(
        preset, overrides, stage=None, tracking_uri=tracking_uri, experiment=experiment,
        run_name=run_name, as_json=as_json,
    )  # fmt: skip


INPUT_OPTIONS = {"dataset": DatasetOpt, "model": ModelOpt, "actor": ActorOpt}
STAGE_COMMANDS: dict[str, tuple[tuple[str, ...], str]] = {
    "collect": (
        ("dataset", "model", "actor"),
        "Gather real episodes (collect.steps) with collect.policy into artifact `dataset`.\n\n"
        "--dataset appends to earlier episodes; --model (planner) or --actor act.",
    ),
    "fit-model": (
        ("dataset", "model"),
        "Fit a world model (model.kind) on --dataset into artifact `model`; --model continues.",
    ),
    "dream": (
        ("model", "dataset", "actor"),
        "Dream from real start states: open-loop error vs k, imagined data, throughput.\n\n"
        "With --actor and dream.policy=actor, the actor acts in the saved imagined episodes.",
    ),
    "train-actor": (
        ("model", "dataset", "actor"),
        "Train an actor-critic in imagination (actor.*) into artifact `actor`.",
    ),
    "plan": (
        ("model", "actor"),
        "Act in the real env by planning (plan.*) in --model's latent space; --actor adds its "
        "critic as the value and its policy as the prior.",
    ),
    "evaluate": (
        ("actor", "model"),
        "Real returns of a policy over evaluate.episodes fixed seeds.\n\n"
        "--actor evaluates that actor; --model plans with that model; else evaluate.policy.",
    ),
}


def _implied_overrides(stage: str, given: dict[str, str | None]) -> list[str]:
    """`mbrl evaluate --actor URI` means: evaluate that actor."""
    if stage != "evaluate":
        return []
    if given.get("actor") and not given.get("model"):
        return ["evaluate.policy=actor"]
    if given.get("model") and not given.get("actor"):
        return ["evaluate.policy=planner"]
    return []


def _register_stage_command(stage: str, inputs: tuple[str, ...], doc: str) -> None:
    """One command per stage, with the shared options and the stage's input options; the
    signature is built here so the option block is written once."""

    def command(preset: str, overrides: list[str] | None = None, **options: Any) -> None:
        given = {name: options.pop(name) for name in inputs}
        words = [*(overrides or []), *_implied_overrides(stage, given)]
        _execute(preset, words, stage=stage, inputs=given, **options)

    kind = inspect.Parameter.KEYWORD_ONLY
    shared = [
        inspect.Parameter("preset", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=PresetArg),
        inspect.Parameter(
            "overrides",
            inspect.Parameter.POSITIONAL_OR_KEYWORD,
            default=None,
            annotation=OverridesArg,
        ),  # fmt: skip
    ]
    options = [
        inspect.Parameter(n, kind, default=None, annotation=INPUT_OPTIONS[n]) for n in inputs
    ]
    common = [
        inspect.Parameter("tracking_uri", kind, default=None, annotation=TrackingUriOpt),
        inspect.Parameter("experiment", kind, default=None, annotation=ExperimentOpt),
        inspect.Parameter("run_name", kind, default=None, annotation=RunNameOpt),
        inspect.Parameter("as_json", kind, default=False, annotation=JsonOpt),
    ]
    command.__signature__ = inspect.Signature([*shared, *options, *common])  # type: ignore[attr-defined]
    command.__doc__ = doc
    command.__name__ = stage.replace("-", "_")
    app.command(stage)(command)


for _stage, (_inputs, _doc) in STAGE_COMMANDS.items():
    _register_stage_command(_stage, _inputs, _doc)


@app.command()
def presets() -> None:
    """List the bundled presets, one line each."""
    from mbrl_cli.config import list_presets

    for preset in list_presets():
        typer.echo(f"{preset.name:<28} {preset.description}")


@config_app.command("show")
def config_show(preset: PresetArg, overrides: OverridesArg = None) -> None:
    """Print the resolved config as YAML."""
    from mbrl_cli.config import resolve_config
    from mbrl_cli.config.resolve import config_yaml

    try:
        typer.echo(config_yaml(resolve_config(preset, overrides or [])), nl=False)
    except UserError as exc:
        _fail(str(exc), 2)


@config_app.command("schema")
def config_schema() -> None:
    """Print the JSON schema of the run config."""
    from mbrl_cli.config import RunConfig

    typer.echo(json.dumps(RunConfig.model_json_schema(), indent=2))


def main(argv: list[str] | None = None) -> Any:
    return app(args=argv if argv is not None else sys.argv[1:], prog_name="mbrl")
