"""The MLflow runs of one invocation: the pipeline's parent run and one run per stage
(or a single run for a stage alone), opened with their tags, params and config, and
ended exactly once."""

from __future__ import annotations

from typing import Any

from mbrl_cli.config import RunConfig, flatten_config
from mbrl_cli.config.resolve import config_yaml
from mbrl_cli.pipeline.launch import Launch
from mbrl_cli.pipeline.provenance import run_tags
from mbrl_cli.tracking import RunLog, TrackingStore
from mbrl_cli.tracking import tags as tag
from mbrl_cli.tracking.store import FAILED, KILLED

PIPELINE_SECTIONS = ("env", "loop", "checkpoint", "inputs")  # read by every pipeline
STAGE_SECTIONS = ("env", "inputs")  # read by every stage


def read_params(config: RunConfig, stages: list[str], always: tuple[str, ...]) -> dict[str, Any]:
    """The params of a run: the top-level values and the config sections its stages read
    (each stage declares them), not the whole schema; `config.yaml` keeps all of it. The
    description is the run's note, not a param column."""
    from mbrl_cli.stages import STAGES

    sections = set(always) | {s for name in stages for s in STAGES[name].reads(config)}
    # of the model's kind-specific settings, only its own kind's (model.tdmpc.* for tdmpc)
    other_kinds = {f"model.{k}." for k in ("mlp", "tdmpc", "rssm") if k != config.model.kind}
    flat = flatten_config(config)
    flat.pop("description", None)
    return {
        k: v
        for k, v in flat.items()
        if ("." not in k or k.split(".", 1)[0] in sections)
        and not any(k.startswith(prefix) for prefix in other_kinds)
    }


class RunBook:
    def __init__(self, launch: Launch, store: TrackingStore, experiment_id: str) -> None:
        self.launch = launch
        self.store = store
        self.experiment_id = experiment_id
        self.root: RunLog | None = None
        self.stages: dict[str, RunLog] = {}

    def open_pipeline(self, name: str, stages: list[str]) -> RunLog:
        self.root = self._open(
            name, {tag.KIND: tag.PIPELINE, **(self.launch.tags or {})},
            params=read_params(self.launch.config, stages, PIPELINE_SECTIONS),
        )  # fmt: skip
        return self.root

    def open_stage_alone(self, stage: str) -> RunLog:
        self.root = self._open(
            self.launch.run_name or stage,
            {tag.KIND: tag.STAGE_RUN, tag.STAGE: stage, **(self.launch.tags or {})},
            params=read_params(self.launch.config, [stage], STAGE_SECTIONS),
        )
        self.stages[stage] = self.root
        return self.root

    def reopen(self, run_id: str) -> RunLog:
        """A killed or crashed pipeline's runs, RUNNING again (resume)."""
        record = self.store.get_run(run_id)
        self.root = self.store.reopen_run(run_id, record.name)
        for child in self.store.child_runs(run_id):
            if child.stage:
                self.stages[child.stage] = self.store.reopen_run(child.run_id, child.stage)
        return self.root

    def stage(self, stage: str) -> RunLog:
        """The stage's run, nested under the pipeline's, opened on its first use."""
        if stage not in self.stages:
            self.stages[stage] = self._open(
                stage, {tag.KIND: tag.STAGE_RUN, tag.STAGE: stage}, parent=self.root,
                params=read_params(self.launch.config, [stage], STAGE_SECTIONS),
            )  # fmt: skip
        return self.stages[stage]

    @property
    def opened_root(self) -> RunLog:
        """The pipeline's run (or the stage's, alone), once it is open."""
        assert self.root is not None
        return self.root

    def all(self) -> list[RunLog]:
        """The pipeline's run first, then each stage's (one run when a stage runs alone)."""
        assert self.root is not None
        return [self.root, *[r for r in self.stages.values() if r is not self.root]]

    def key(self, run: RunLog) -> str:
        """How a checkpoint names a run: '' for the root, else the stage."""
        return "" if run is self.root else run.name

    def is_pipeline_root(self, run: RunLog) -> bool:
        return run is self.root and self.stages.get(run.name) is not run

    def finish(self, status: str) -> None:
        for run in self.all():
            run.finish(status)

    def _open(
        self,
        name: str,
        extra_tags: dict[str, str],
        parent: RunLog | None = None,
        *,
        params: dict[str, Any],
    ) -> RunLog:
        launch = self.launch
        tags = {**run_tags(launch.config, launch.preset), **extra_tags}
        tags.update({
            tag.NOTE: launch.config.description,
            tag.SOURCE_NAME: f"mbrl {launch.stage or 'run'} {launch.preset}",
            tag.SOURCE_TYPE: "LOCAL",
        })  # fmt: skip
        if tag.GIT_COMMIT in tags:
            tags[tag.SOURCE_GIT_COMMIT] = tags[tag.GIT_COMMIT]
        tags.update({tag.input_tag(k): v for k, v in (launch.inputs or {}).items()})
        if parent is None and launch.parent_run_id is not None:
            tags[tag.PARENT] = launch.parent_run_id
        run = self.store.start_run(self.experiment_id, name, parent=parent, tags=tags)
        try:
            run.log_params(params)
            run.log_text(config_yaml(launch.config), "config.yaml")
        except BaseException as exc:  # not yet known to the engine: end it here
            run.finish(KILLED if isinstance(exc, KeyboardInterrupt) else FAILED)
            raise
        return run
