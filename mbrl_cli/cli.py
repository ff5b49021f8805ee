"""The `mbrl` command. Commands are thin: resolve the config once, then call the engine.

Exit status: 0 done, 1 a run crashed (marked FAILED), 2 bad input (nothing left RUNNING),
130 interrupted by Ctrl-C or SIGTERM (runs marked KILLED).
"""

from __future__ import annotations

import inspect
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from mbrl_cli import __version__
from mbrl_cli.errors import UserError


def _flag_shows_no_type(self: typer.core.TyperOption, ctx: Any) -> str | None:
    """Typer shows a `<bool>` placeholder after every flag (`--json <bool>`), which reads as
    if the flag took a value; flags show no type, every other option its own."""
    return None if self.is_flag else _option_type(self, ctx)


_option_type = typer.core.TyperOption.display_type_rich
typer.core.TyperOption.display_type_rich = _flag_shows_no_type  # type: ignore[method-assign]

app = typer.Typer(
    name="mbrl",
    help="Learn a world model of a robot task, then act inside it; every run tracked in MLflow.",
    no_args_is_help=True,
    add_completion=True,  # mbrl --install-completion [bash|zsh|fish]
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Inspect configs.", no_args_is_help=True)
app.add_typer(config_app, name="config")


def _complete_preset(incomplete: str) -> list[str]:
    """Shell completion of PRESET: the bundled presets' names (YAML paths complete as files)."""
    from mbrl_cli.config import list_presets

    return [p.name for p in list_presets() if p.name.startswith(incomplete)]


PresetArg = Annotated[
    str,
    typer.Argument(
        help="A preset name (see `mbrl presets`) or a YAML file.",
        autocompletion=_complete_preset,
    ),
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
    quiet: Annotated[
        bool,
        typer.Option(
            "--quiet", "-q", help="No progress bars, notes or tables on stderr; errors still show."
        ),
    ] = False,
) -> None:
    """Stages: collect, fit-model, dream, train-actor, plan, evaluate; `mbrl run PRESET`
    chains them into a pipeline. Example: `mbrl --quiet run quickstart`."""
    if quiet:
        from mbrl_cli.console import stderr

        stderr.quiet = True


def _fail(message: str, code: int) -> None:
    from rich.markup import escape

    from mbrl_cli.console import stderr

    stderr.quiet = False  # --quiet silences all but this
    # escaped: a message may hold brackets ("[steps, action_dim]") that are not markup
    stderr.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


ReuseOpt = Annotated[
    bool | None,
    typer.Option(
        "--reuse/--force",
        help="--reuse: a stage outside the loop whose cache key (config, inputs, RNG, code) "
        "matches a FINISHED run takes that run's artifacts; --force always runs it.",
    ),
]


def _guard_errors(body: Any) -> Any:
    """Exit 2 for bad input, 1 for a crashed run, 130 for Ctrl-C."""
    from mbrl_cli.pipeline.engine import RunFailed

    try:
        return body()
    except UserError as exc:
        _fail(str(exc), 2)
    except RunFailed as exc:
        _fail(str(exc), 1)
    except KeyboardInterrupt:
        _fail("interrupted: runs marked KILLED", 130)


def _with_store(tracking_uri: str | None, body: Any) -> Any:
    from mbrl_cli.tracking import TrackingStore

    def opened() -> Any:
        from mbrl_cli.console import stderr
        from mbrl_cli.pipeline.writer import settle_unrecorded_failures

        store = TrackingStore(tracking_uri)
        for run_id in settle_unrecorded_failures(store):
            stderr.print(f"note: run {run_id} had failed without the store knowing (its disk "
                         "was full): marked FAILED", highlight=False)  # fmt: skip
        try:
            return body(store)
        finally:
            store.close()

    return _guard_errors(opened)


def _report(result: Any, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(result.as_json()))
    else:
        typer.echo(result.run_id)


def _parse_tags(words: list[str] | None) -> dict[str, str]:
    tags = {}
    for word in words or []:
        key, sep, value = word.partition("=")
        if not sep or not key:
            raise UserError(f"--tag {word}: expected KEY=VALUE")
        tags[key] = value
    return tags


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
    reuse: bool | None = None,
    parent_run: str | None = None,
    tags: list[str] | None = None,
    dry_run: bool = False,
) -> None:
    """Validate everything that can be wrong with the input, then open the runs."""
    from mbrl_cli.envs.derive import resolve_task_config
    from mbrl_cli.pipeline import launch
    from mbrl_cli.tracking import tags as tag_names

    def make_launch() -> launch.Launch:
        config, derived = resolve_task_config(preset, overrides or [])
        extra = {tag_names.DERIVED: " ".join(d.address for d in derived)} if derived else {}
        return launch.Launch(
            config=config,
            preset=Path(preset).stem,
            stage=stage,
            inputs={k: v for k, v in (inputs or {}).items() if v},
            experiment=experiment,
            run_name=run_name,
            reuse=bool(reuse),
            parent_run_id=parent_run,
            tags={**extra, **_parse_tags(tags)},
        )

    if dry_run:  # no store is opened: nothing can be recorded
        typer.echo(_guard_errors(lambda: launch.dry_run(make_launch())))
        return
    _report(_with_store(tracking_uri, lambda store: launch.run(make_launch(), store)), as_json)


@app.command()
def run(
    preset: Annotated[
        str | None,
        typer.Argument(
            help="A preset name (see `mbrl presets`) or a YAML file.",
            autocompletion=_complete_preset,
        ),
    ] = None,
    overrides: OverridesArg = None,
    resume: Annotated[
        str | None,
        typer.Option(help="Continue this killed or crashed pipeline run from its checkpoint."),
    ] = None,
    reuse: ReuseOpt = None,
    tracking_uri: TrackingUriOpt = None,
    experiment: ExperimentOpt = None,
    run_name: RunNameOpt = None,
    as_json: JsonOpt = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Check everything, print the pipeline's steps, the task and the resolved "
            "config, and stop: no run is opened.",
        ),
    ] = False,
    tag: Annotated[
        list[str] | None,
        typer.Option(help="An MLflow tag KEY=VALUE on the pipeline run (repeatable)."),
    ] = None,
    parent_run: Annotated[str | None, typer.Option(hidden=True)] = None,
) -> None:
    """Run a preset's pipeline: a parent MLflow run with one nested run per stage.

    Example: `mbrl run pendulum-tdmpc plan.horizon=5 seed=1 --tag team=arm`."""
    if resume is not None:
        if preset is not None or overrides or dry_run:
            _fail("--resume takes its config from the run: give no preset, overrides or "
                  "--dry-run", 2)  # fmt: skip
        from mbrl_cli.pipeline import launch

        _report(_with_store(tracking_uri, lambda store: launch.resume(store, resume)), as_json)
        return
    if preset is None:
        _fail("give a PRESET (see `mbrl presets`) or --resume RUN_ID", 2)
    _execute(
        preset, overrides, stage=None, tracking_uri=tracking_uri, experiment=experiment,
        run_name=run_name, as_json=as_json, reuse=reuse, parent_run=parent_run, tags=tag,
        dry_run=dry_run,
    )  # fmt: skip


@app.command()
def reproduce(
    run_id: Annotated[str, typer.Argument(help="A finished run to re-run from its config.yaml.")],
    tracking_uri: TrackingUriOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Re-run a logged run into a new one and compare every metric (timings aside).

    Exit 0 when all are identical, 1 when any differs (listed).
    Example: `mbrl reproduce 1b7f52`."""
    from mbrl_cli.console import stderr
    from mbrl_cli.pipeline import launch
    from mbrl_cli.tracking.compare import metric_differences, run_tree_metrics

    def body(store: Any) -> Any:
        nonlocal run_id
        run_id = store.resolve_run_id(run_id)
        for warning in launch.code_warnings(store, run_id):
            stderr.print(f"[yellow]warning:[/] {warning}", highlight=False)
        result = launch.reproduce(store, run_id)
        found = metric_differences(
            run_tree_metrics(store, run_id), run_tree_metrics(store, result.run_id)
        )
        return result, found

    result, found = _with_store(tracking_uri, body)
    if as_json:
        summary = {**result.as_json(), "reproduces": run_id, "identical": not found,
                   "differences": [d.__dict__ for d in found]}  # fmt: skip
        typer.echo(json.dumps(summary))
    else:
        typer.echo(result.run_id)
    from mbrl_cli.console import differences_table

    differences_table(run_id, result.run_id, found)
    if found:
        raise typer.Exit(1)


INPUT_OPTIONS = {"dataset": DatasetOpt, "model": ModelOpt, "actor": ActorOpt}
STAGE_COMMANDS: dict[str, tuple[tuple[str, ...], str]] = {
    "collect": (
        ("dataset", "model", "actor"),
        "Gather real episodes (collect.steps) with collect.policy into artifact `dataset`.\n\n"
        "--dataset appends to earlier episodes; --model (planner) or --actor act.\n\n"
        "Example: `mbrl collect pendulum-pets collect.policy=random collect.steps=2000`.",
    ),
    "fit-model": (
        ("dataset", "model"),
        "Fit a world model (model.kind) on --dataset into artifact `model`; --model continues."
        "\n\nExample: `mbrl fit-model pendulum-pets --dataset runs:/RUN_ID/dataset`.",
    ),
    "dream": (
        ("model", "dataset", "actor"),
        "Dream from real start states: open-loop error vs k, imagined data, throughput.\n\n"
        "With --actor and dream.policy=actor, the actor acts in the saved imagined episodes.\n\n"
        "Example: `mbrl dream pendulum-pets --model runs:/ID/model --dataset runs:/ID2/dataset`.",
    ),
    "train-actor": (
        ("model", "dataset", "actor"),
        "Train an actor-critic in imagination (actor.*) into artifact `actor`.\n\n"
        "Example: `mbrl train-actor pendulum-dreamer --model runs:/ID/model "
        "--dataset runs:/ID2/dataset`.",
    ),
    "plan": (
        ("model", "actor"),
        "Act in the real env by planning (plan.*) in --model's latent space; --actor adds its "
        "critic as the value and its policy as the prior.\n\n"
        "Example: `mbrl plan pendulum-pets --model runs:/RUN_ID/model plan.horizon=10`.",
    ),
    "evaluate": (
        ("actor", "model"),
        "Real returns of a policy over evaluate.episodes fixed seeds.\n\n"
        "--actor evaluates that actor; --model plans with that model; else evaluate.policy.\n\n"
        "Example: `mbrl evaluate pendulum-pets --model models:/MODEL_ID evaluate.episodes=10`.",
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
        inspect.Parameter("reuse", kind, default=None, annotation=ReuseOpt),
    ]
    signature = inspect.Signature([*shared, *options, *common])
    command.__signature__ = signature  # type: ignore[attr-defined]
    # typer >= 0.29.5 reads the annotations as well as the signature: both say the same
    command.__annotations__ = {p.name: p.annotation for p in signature.parameters.values()}
    command.__doc__ = doc
    command.__name__ = stage.replace("-", "_")
    app.command(stage)(command)


for _stage, (_inputs, _doc) in STAGE_COMMANDS.items():
    _register_stage_command(_stage, _inputs, _doc)


@app.command()
def presets() -> None:
    """List the bundled presets, one line each. Example: `mbrl presets`."""
    from mbrl_cli.config import list_presets

    for preset in list_presets():
        typer.echo(f"{preset.name:<28} {preset.description}")


@app.command()
def sweep(
    preset: PresetArg,
    grid: Annotated[
        list[str],
        typer.Argument(
            help="key=v1,v2,... per swept key (a comma inside brackets is part of a value); "
            "a key with one value is fixed for every trial.",
        ),
    ],
    executor: Annotated[str, typer.Option(help="local (processes here) or ray.")] = "local",
    workers: Annotated[
        int | None, typer.Option(min=1, help="Trials at once; default: the number of cores.")
    ] = None,
    ray_address: Annotated[
        str | None,
        typer.Option(help="Ray cluster address (ray://HOST:PORT, auto); default: a local Ray."),
    ] = None,
    retries: Annotated[
        int,
        typer.Option(
            min=0,
            help="Tries again a trial whose process or node died (--resume of its run, from "
            "its last checkpoint), at most this many times per trial.",
        ),
    ] = 2,
    reuse: ReuseOpt = None,
    tracking_uri: TrackingUriOpt = None,
    experiment: ExperimentOpt = None,
    as_json: JsonOpt = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run", help="List the grid's trials (each config checked) and stop: no run."
        ),
    ] = False,
    search: Annotated[
        str | None,
        typer.Option(
            help="optuna (TPE) or random: sample the keys given as range(a,b), int(a,b), "
            "uniform(a,b), loguniform(a,b) or choice(v1,...) instead of a grid."
        ),
    ] = None,
    trials: Annotated[
        int, typer.Option(min=1, help="--search: how many points (each runs every seed).")
    ] = 10,
    objective: Annotated[
        str, typer.Option(help="--search: the trial metric to optimize (mean over seeds).")
    ] = "final/eval_return_mean",
    direction: Annotated[str, typer.Option(help="--search: maximize or minimize.")] = "maximize",
    resume: Annotated[
        str | None,
        typer.Option(help="--search: continue this killed search sweep (same words)."),
    ] = None,
) -> None:
    """Run a grid of overrides as child runs of one sweep run, then summarize each cell.

    Per cell: mean and bootstrap 95% interval over seeds; summary.csv and summary.png go on
    the sweep run. Exit status: 0 when every trial finished, else the number that did not
    (at most 100). Offline pipelines reuse stages across trials by default.
    Example: `mbrl sweep pendulum-offline plan.horizon=3,10 plan.use_value=true,false seed=0,1`."""
    from mbrl_cli.sweep.orchestrate import Sweep, SweepPlan

    if search is not None or resume is not None:
        _search_sweep(preset, grid, search or "optuna", trials, objective, direction, resume,
                      executor=executor, workers=workers, ray_address=ray_address,
                      experiment=experiment, reuse=reuse, retries=retries,
                      tracking_uri=tracking_uri, as_json=as_json, dry_run=dry_run)  # fmt: skip
        return
    if dry_run:
        plan = _guard_errors(lambda: SweepPlan.make(preset, grid, workers=workers, reuse=reuse))
        typer.echo(plan.describe())
        return

    def body(store: Any) -> Any:
        return Sweep(preset, grid, store, executor=executor, workers=workers,
                     ray_address=ray_address, experiment=experiment, reuse=reuse,
                     retries=retries).run()  # fmt: skip

    _report_sweep(_with_store(tracking_uri, body), as_json)


def _report_sweep(result: Any, as_json: bool) -> None:
    """The sweep run's id (or its JSON); exit status: how many trials did not finish."""
    typer.echo(json.dumps(result.as_json()) if as_json else result.run_id)
    if result.retries:
        from mbrl_cli.console import stderr

        stderr.print(f"{result.retries} retr{'y' if result.retries == 1 else 'ies'} of lost "
                     "trials (sweep/trial_retries)", highlight=False)  # fmt: skip
    unfinished = result.failed + result.killed
    if unfinished:
        from mbrl_cli.console import stderr

        stderr.print(f"[red]{unfinished} of {result.trials} trials did not finish[/]")
        raise typer.Exit(min(unfinished, 100))


def _search_sweep(preset: str, words: list[str], search: str, points: int, objective: str,
                  direction: str, resume: str | None, *, tracking_uri: str | None,
                  as_json: bool, dry_run: bool, **options: Any) -> None:  # fmt: skip
    """`mbrl sweep --search`: the same sweep run and exit status, points from a sampler."""
    from mbrl_cli.sweep.search import SearchSweep, describe_search

    if dry_run:
        plan = _guard_errors(
            lambda: describe_search(preset, words, search, points, objective, direction)
        )
        typer.echo(plan)
        return

    def body(store: Any) -> Any:
        return SearchSweep(preset, words, store, search=search, trials=points,
                           objective=objective, direction=direction, resume=resume,
                           **options).run()  # fmt: skip

    _report_sweep(_with_store(tracking_uri, body), as_json)


@app.command()
def compare(
    ids: Annotated[list[str], typer.Argument(help="Run ids and/or sweep ids.")],
    out: Annotated[
        Path | None,
        typer.Option(
            help="Folder for compare.csv and compare.png (default: a folder of its own under "
            "runs/compare/, named from the runs compared)."
        ),
    ] = None,
    tracking_uri: TrackingUriOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Summarize runs or sweeps side by side, grouped by the config keys that differ.

    The same per-cell table as a sweep's, plus compare.csv and compare.png.
    Example: `mbrl compare 1b7f52 --json`."""
    from mbrl_cli.sweep.compare import compare_runs

    found = _with_store(tracking_uri, lambda store: compare_runs(store, ids, out))
    if as_json:
        typer.echo(json.dumps(found.as_dict(), allow_nan=False))
        return
    for path in found.files:
        typer.echo(str(path))


@app.command("runs")
def list_runs(
    experiment: Annotated[str | None, typer.Option(help="Only this experiment's runs.")] = None,
    limit: Annotated[int, typer.Option(min=1, max=10_000, help="How many, newest first.")] = 20,
    tracking_uri: TrackingUriOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """List recent runs: id, status, preset, key metrics. Example: `mbrl runs --limit 5`."""
    from mbrl_cli.tracking import tags as tag

    records = _with_store(tracking_uri, lambda store: store.recent_runs(experiment, limit))
    rows = [
        {
            "run_id": r.run_id,
            "name": r.name,
            "kind": r.kind,
            "status": r.status,
            "preset": r.tags.get(tag.PRESET, ""),
            "started": time.strftime("%Y-%m-%d %H:%M", time.localtime(r.start_time / 1000)),
            **{k: r.metrics[k] for k in RUN_LIST_METRICS if k in r.metrics},
        }
        for r in records
    ]
    if as_json:
        typer.echo(json.dumps(rows))
        return
    from rich.table import Table

    from mbrl_cli.console import stderr

    table = Table(title=f"{len(rows)} most recent runs", title_justify="left")
    for column in ("id", "name", "status", "preset", "started"):
        table.add_column(column, no_wrap=column in ("id", "started"))
    for header in ("final return", "steps to target", "wall s"):
        table.add_column(header, justify="right")
    for row in rows:
        shown = [f"{row[k]:.4g}" if k in row else "-" for k in RUN_LIST_METRICS]
        table.add_row(row["run_id"][:12], row["name"], row["status"], row["preset"],
                      row["started"], *shown)  # fmt: skip
    stderr.print(table)


RUN_LIST_METRICS = ("final/eval_return_mean", "real_steps_to_target", "time/wall_s")


@app.command()
def ui(
    port: Annotated[int, typer.Option(min=1, max=65535, help="Port on 127.0.0.1.")] = 5000,
    tracking_uri: TrackingUriOpt = None,
) -> None:
    """Start the MLflow UI on the store (default runs/mlflow.db), on 127.0.0.1.

    Example: `mbrl ui --port 5001`."""
    import subprocess

    from mbrl_cli.tracking.store import default_tracking_uri

    uri = tracking_uri or default_tracking_uri()
    if uri.startswith("http"):
        typer.echo(uri)
        return
    # One light server: one worker, no job executor (MLflow's defaults start ~17 processes).
    command = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
               "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]  # fmt: skip
    if uri.startswith("sqlite:///"):
        db = Path(uri.removeprefix("sqlite:///"))
        command += ["--default-artifact-root", (db.parent / "artifacts").resolve().as_uri()]
    env = dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")
    process = subprocess.Popen(command, env=env)
    typer.echo(f"http://127.0.0.1:{port}", err=False)
    sys.stdout.flush()
    try:
        process.wait()
    except KeyboardInterrupt:
        process.terminate()
        process.wait()


@app.command()
def doctor(tracking_uri: TrackingUriOpt = None) -> None:
    """Check the install, with a fix for each failure (exit 1 if any fails).

    torch and its device, a MuJoCo 64x64 render (which GL backend), gymnasium-robotics, a
    writable tracking store, two-run determinism.
    Example: `mbrl doctor --tracking-uri http://mlflow.lab:5000`."""
    from mbrl_cli.console import checks_table
    from mbrl_cli.doctor import run_checks

    checks = run_checks(tracking_uri)
    checks_table([(c.name, c.ok, c.detail, c.fix, c.warning) for c in checks])
    if not all(c.ok for c in checks):
        raise typer.Exit(1)


@config_app.command("show")
def config_show(preset: PresetArg, overrides: OverridesArg = None) -> None:
    """Print the resolved config as YAML, the values derived from the task ("auto") first.

    Example: `mbrl config show tdmpc env.id=Reacher-v5`."""
    from mbrl_cli.config.resolve import config_yaml
    from mbrl_cli.envs.derive import resolve_task_config
    from mbrl_cli.pipeline.launch import check_model_kind
    from mbrl_cli.pipeline.spec import load_pipeline

    try:
        config, derived = resolve_task_config(preset, overrides or [])
        check_model_kind(config)
        load_pipeline(config.pipeline)
    except UserError as exc:
        _fail(str(exc), 2)
    for item in derived:
        typer.echo(f"# derived from {config.env.id}: {item.address} = {item.value} "
                   f"({item.reason})")  # fmt: skip
    typer.echo(config_yaml(config), nl=False)


@config_app.command("schema")
def config_schema() -> None:
    """Print the JSON schema of the run config. Example: `mbrl config schema > schema.json`."""
    from mbrl_cli.config import RunConfig

    typer.echo(json.dumps(RunConfig.model_json_schema(), indent=2))


def _inside_import(frame: Any) -> bool:
    """Whether the main thread stopped inside importlib: an exception raised there can leave
    the global import lock held, and any other thread that imports (MLflow's system-metrics
    monitor does, every sample) then blocks forever, and the run's stop with it."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _stop_requested(signum: int, frame: Any) -> None:
    """Ctrl-C (SIGINT) and a scheduler's stop (SIGTERM: timeout, docker stop, Slurm
    preemption) end the runs KILLED, through a KeyboardInterrupt raised where it is safe."""
    if _inside_import(frame):  # ask again in a moment, once the import is done
        import threading

        threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
        return
    if signum == signal.SIGTERM:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one stop is enough: let the runs end
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> Any:
    if os.environ.get("MBRL_TRIAL_PARENT", "").isdigit():  # a sweep's trial: dies with it
        from mbrl_cli.processes import die_with_parent
        from mbrl_cli.sweep.executors import PARENT_ENV

        die_with_parent(int(os.environ.pop(PARENT_ENV)))
    # Ctrl-C must reach the runs (KILLED) even when a parent started us with SIGINT ignored;
    # SIGTERM too, or they would stay RUNNING.
    signal.signal(signal.SIGINT, _stop_requested)
    signal.signal(signal.SIGTERM, _stop_requested)
    return app(args=argv if argv is not None else sys.argv[1:], prog_name="mbrl")
