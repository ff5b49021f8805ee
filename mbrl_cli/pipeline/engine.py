"""Runs a pipeline (a parent MLflow run, one nested run per stage) or a single stage.

Inside a pipeline, outputs pass between stages in memory through the `LoopState`; each
stage keeps one nested run for the whole pipeline, so a loop iteration costs no MLflow
run. Artifacts are written once, at the end, to the run of the stage that made them.
Checkpoints (`pipeline/checkpoint.py`) are taken between steps, so a killed pipeline
resumes into the same runs; steps outside the loop can be served by the stage cache.
"""

from __future__ import annotations

import random
import shutil
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mbrl_cli.config import flatten_config
from mbrl_cli.config.resolve import config_yaml
from mbrl_cli.config.schema import RunConfig
from mbrl_cli.console import summary_table
from mbrl_cli.envs import EnvSpec, MbrlEnv, make_env
from mbrl_cli.errors import UserError
from mbrl_cli.pipeline import cache
from mbrl_cli.pipeline.artifacts import load_artifact
from mbrl_cli.pipeline.checkpoint import (
    Position,
    latest_checkpoint,
    load_checkpoint,
    write_checkpoint,
)
from mbrl_cli.pipeline.context import StageContext, StageLog
from mbrl_cli.pipeline.provenance import run_tags
from mbrl_cli.pipeline.spec import LoopBlock, Pipeline, StageStep
from mbrl_cli.pipeline.state import LoopState
from mbrl_cli.stages import STAGES
from mbrl_cli.tracking import RunLog, TrackingStore
from mbrl_cli.tracking.store import FAILED, FINISHED, KILLED


@dataclass
class RunResult:
    run_id: str
    status: str
    artifacts: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    experiment_id: str = ""

    def as_json(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "status": self.status,
            "artifacts": self.artifacts,
            "metrics": self.metrics,
            "experiment_id": self.experiment_id,
        }


class ArtifactWriteError(RuntimeError):
    """An artifact could not be written (disk full, permissions): the run fails cleanly."""


class RunFailed(Exception):
    """A run crashed; it is marked FAILED in the store with what was logged so far."""

    def __init__(self, run_id: str, cause: BaseException) -> None:
        super().__init__(f"run {run_id} failed: {type(cause).__name__}: {cause}")
        self.run_id = run_id
        self.cause = cause


def seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class Runner:
    def __init__(
        self,
        config: RunConfig,
        spec: EnvSpec,
        store: TrackingStore,
        *,
        preset: str,
        experiment: str | None = None,
        run_name: str | None = None,
        inputs: dict[str, Any] | None = None,
        input_uris: dict[str, str] | None = None,
        input_keys: dict[str, str] | None = None,
        device: Any = "cpu",
        reuse: bool = False,
        parent_run_id: str | None = None,
        extra_tags: dict[str, str] | None = None,
    ) -> None:
        seed_everything(config.seed)
        self.config = config
        self.device = device
        self.spec = spec
        self.store = store
        self.preset = preset
        self.experiment_id = store.experiment_id(experiment or preset)
        self.run_name = run_name
        self.state = LoopState.fresh(config.seed)
        for name, value in (inputs or {}).items():
            self.state.artifacts[name] = value
            self.state.artifact_keys[name] = (input_keys or {}).get(name)
        self.input_uris = input_uris or {}
        self.reuse = reuse
        self.parent_run_id = parent_run_id
        self.extra_tags = extra_tags or {}
        self._envs: dict[str, MbrlEnv] = {}
        self._root: RunLog | None = None
        self._stage_runs: dict[str, RunLog] = {}
        self._failing: RunLog | None = None
        self._reused_uris: dict[str, str] = {}
        self._checkpoints: Any = None  # the checkpoint folder of a pipeline run
        self._last_checkpoint_steps = 0

    # -- public ---------------------------------------------------------------------
    def run_pipeline(self, pipeline: Pipeline) -> RunResult:
        self._root = self._open_run(
            self.run_name or pipeline.name, {"mbrl.kind": "pipeline", **self.extra_tags}
        )
        self._checkpoints = self.store.checkpoint_dir(self._root.run_id)
        self._root.set_tags({"mbrl.checkpoint_dir": str(self._checkpoints)})
        return self._guarded(lambda: self._pipeline_body(pipeline, Position()))

    def resume_pipeline(self, pipeline: Pipeline, run_id: str) -> RunResult:
        """Goes on with a killed or crashed pipeline run from its last checkpoint, logging
        into the same runs: metric values already stored are not sent again."""
        record = self.store.get_run(run_id)
        self._root = self.store.reopen_run(run_id, record.info.run_name)
        for child in self.store.child_runs(run_id):
            stage = child.data.tags.get("mbrl.stage")
            if stage:
                self._stage_runs[stage] = self.store.reopen_run(child.info.run_id, stage)
        self._checkpoints = self.store.checkpoint_dir(run_id)
        folder = latest_checkpoint(self._checkpoints)
        counts: dict[str, dict[str, int]] = {}
        last: dict[str, dict[str, float]] = {}
        position = Position()
        if folder is not None:
            restored = load_checkpoint(folder, self.device)
            self.state, position = restored.state, restored.position
            counts, last = restored.metric_counts, restored.last_metrics
            self._last_checkpoint_steps = restored.last_checkpoint_steps
        for run in self._runs():
            run.resume_after(counts.get(self._run_key(run), {}), last.get(self._run_key(run), {}))
        self._root.set_tags({"mbrl.resumed_from": folder.name if folder else "start"})
        return self._guarded(lambda: self._pipeline_body(pipeline, position))

    def run_stage(self, stage: str) -> RunResult:
        missing = [n for n in STAGES[stage].required_inputs if n not in self.state.artifacts]
        if missing:
            options = " and ".join(f"--{name}" for name in missing)
            raise UserError(f"{stage} needs {options} (an artifact URI or a local path)")
        self._root = self._open_run(
            self.run_name or stage, {"mbrl.kind": "stage", "mbrl.stage": stage, **self.extra_tags}
        )
        self._stage_runs[stage] = self._root
        return self._guarded(lambda: self._run_step(StageStep(stage), cacheable=True))

    # -- runs -----------------------------------------------------------------------
    def _open_run(
        self, name: str, extra_tags: dict[str, str], parent: RunLog | None = None
    ) -> RunLog:
        tags = {**run_tags(self.config, self.preset), **extra_tags}
        tags.update({f"mbrl.input.{k}": v for k, v in self.input_uris.items()})
        if parent is None and self.parent_run_id is not None:
            tags["mlflow.parentRunId"] = self.parent_run_id
        run = self.store.start_run(self.experiment_id, name, parent=parent, tags=tags)
        try:
            run.log_params(flatten_config(self.config))
            run.log_text(config_yaml(self.config), "config.yaml")
        except BaseException as exc:  # not yet known to the engine: end it here
            run.finish(KILLED if isinstance(exc, KeyboardInterrupt) else FAILED)
            raise
        return run

    def _stage_run(self, stage: str) -> RunLog:
        if stage not in self._stage_runs:
            self._stage_runs[stage] = self._open_run(
                stage, {"mbrl.kind": "stage", "mbrl.stage": stage}, parent=self._root
            )
        return self._stage_runs[stage]

    def _env(self, role: str) -> MbrlEnv:
        if role not in self._envs:
            self._envs[role] = make_env(self.config.env, render_video=role == "video")
        return self._envs[role]

    # -- execution ------------------------------------------------------------------
    def _pipeline_body(self, pipeline: Pipeline, start: Position) -> None:
        once = [name for name in pipeline.stage_names() if pipeline.count(name) == 1]
        for index, step in enumerate(pipeline.steps):
            if index < start.block:
                continue
            if isinstance(step, LoopBlock):
                first = start.inner if index == start.block else 0
                self._run_loop(step, index, first)
            else:
                self._run_step(step, cacheable=step.stage in once)
                self._maybe_checkpoint(Position(index + 1))
        self._log_final_metrics()

    def _run_loop(self, loop: LoopBlock, index: int, first: int) -> None:
        """Passes until `loop.env_steps` (or the target, with `loop.stop_at_target`); `first`
        > 0 resumes a pass part-way through."""
        budget = self.config.loop.env_steps
        while first > 0 or self.state.env_steps < budget:
            before = self.state.env_steps
            for inner in range(first, len(loop.steps)):
                self._run_step(loop.steps[inner], in_loop=True)
                if inner + 1 < len(loop.steps):
                    self._maybe_checkpoint(Position(index, inner + 1))
            self.state.iteration += 1
            if self.state.env_steps == before and first == 0:
                raise UserError("the pipeline's loop spends no real env steps: check collect.steps")
            first = 0
            self._checkpoint(Position(index, 0))
            if self.config.loop.stop_at_target and self._first_reach() is not None:
                break  # the validated config names a target, so False cannot come back

    # -- checkpoints ----------------------------------------------------------------
    def _run_key(self, run: RunLog) -> str:
        return "" if run is self._root else run.name

    def _maybe_checkpoint(self, position: Position) -> None:
        if self.state.env_steps - self._last_checkpoint_steps >= self.config.checkpoint.every:
            self._checkpoint(position)

    def _checkpoint(self, position: Position) -> None:
        """Flushes every run first, so the checkpoint's metric counts are what the store holds."""
        if self._checkpoints is None:
            return
        runs = self._runs()
        for run in runs:
            run.flush()
        folder = write_checkpoint(
            self._checkpoints,
            self.state,
            position,
            metric_counts={self._run_key(r): dict(r.metric_counts) for r in runs},
            last_metrics={self._run_key(r): dict(r.last_metrics) for r in runs},
        )
        self._last_checkpoint_steps = self.state.env_steps
        assert self._root is not None
        self._root.set_tags(
            {"mbrl.last_checkpoint": f"{folder.name} at {self.state.env_steps} env steps"}
        )

    # -- stage cache ----------------------------------------------------------------
    def _cache_key(self, step: StageStep) -> str | None:
        stage = STAGES[step.stage]
        given = [n for n in stage.inputs if n in self.state.artifacts]
        keys = {n: k for n in given if (k := self.state.artifact_keys.get(n)) is not None}
        if len(keys) < len(given):  # an input no key vouches for (made in the loop)
            return None
        reads = stage.reads(self.config)
        return cache.stage_key(self.config, step.stage, dict(step.args), reads, keys, self.state)

    def _find_cached(self, key: str) -> Any | None:
        hits = self.store.search(
            f"tags.`{cache.KEY_TAG}` = '{key}' and attributes.status = 'FINISHED'"
        )
        return hits[0] if hits else None

    def _reuse(self, step: StageStep, hit: Any, key: str) -> None:
        """Takes a cached stage's artifacts, RNG states and results instead of running it."""
        run = self._stage_run(step.stage)
        hit_id = hit.info.run_id
        outputs = [n for n in hit.data.tags.get(cache.OUTPUTS_TAG, "").split(",") if n]
        for name in outputs:
            uri = f"runs:/{hit_id}/{name}"
            value = load_artifact(name, self.store.fetch_artifact(uri), self.device)
            self.state.artifacts[name] = value
            self.state.producers.pop(name, None)
            self.state.artifact_keys[name] = f"{key}/{name}"
            self._reused_uris[name] = uri
        cache.apply_state_after(self.state, self.store.read_text_artifact(hit_id, cache.STATE_FILE))
        run.set_tags({cache.REUSED_TAG: hit_id})
        run.log_metrics(dict(hit.data.metrics), self.state.env_steps)

    def _run_step(self, step: StageStep, *, cacheable: bool = False, in_loop: bool = False) -> None:
        key = self._cache_key(step) if cacheable else None
        if key is not None and self.reuse:
            hit = self._find_cached(key)
            if hit is not None:
                self._reuse(step, hit, key)
                return
        steps_before, evaluations_before = self.state.env_steps, len(self.state.evaluations)
        stage = STAGES[step.stage]
        run = self._stage_run(step.stage)
        self._failing = run
        ctx = StageContext(
            config=self.config,
            spec=self.spec,
            state=self.state,
            log=StageLog(run, self._root if run is not self._root else None, self.state),
            args=step.args,
            env=self._env,
            device=self.device,
            stage=step.stage,
            in_loop=in_loop,
        )
        stage.run(ctx)
        self._failing = None
        produced = [name for name, by in self.state.producers.items() if by == step.stage]
        for name in produced:
            self.state.artifact_keys[name] = None if key is None else f"{key}/{name}"
        if key is not None:
            run.set_tags({cache.KEY_TAG: key, cache.OUTPUTS_TAG: ",".join(produced)})
            run.log_text(
                cache.state_after(self.state, steps_before, evaluations_before), cache.STATE_FILE
            )

    def _log_final_metrics(self) -> None:
        assert self._root is not None
        last = self.state.last_evaluation
        if last is None:
            return
        final = {
            "final/eval_return_mean": last.return_mean,
            "final/real_steps": self.state.env_steps,
        }
        if last.success_rate is not None:
            final["final/eval_success_rate"] = last.success_rate
        reached = self._first_reach()
        if reached is not False:
            self._root.set_tags({"mbrl.target_reached": str(reached is not None).lower()})
            if reached is not None:
                final["real_steps_to_target"] = reached
        self._root.log_metrics(final, self.state.env_steps)

    def _first_reach(self) -> int | None | bool:
        """Real steps at the first evaluation at or above the preset's target; None when
        never reached; False when the preset names no target."""
        cfg = self.config
        if cfg.target_success is not None:
            hits = [
                e for e in self.state.evaluations if (e.success_rate or 0.0) >= cfg.target_success
            ]
        elif cfg.target_return is not None:
            hits = [e for e in self.state.evaluations if e.return_mean >= cfg.target_return]
        else:
            return False
        return hits[0].env_steps if hits else None

    def _log_artifacts(self) -> dict[str, str]:
        uris = {}
        for name, value in self.state.artifacts.items():
            producer = self.state.producers.get(name)
            if producer is None:  # an input nobody changed: it already lives elsewhere
                continue
            run = self._stage_runs[producer]
            try:
                folder = run.scratch_dir() / name
                value.save(folder)
                uris[name] = run.log_artifact_dir(folder, name)
            except OSError as exc:  # e.g. a full disk: the artifacts logged before stay whole
                raise ArtifactWriteError(
                    f"writing artifact '{name}' failed ({exc.strerror or exc}); "
                    f"logged before it: {', '.join(uris) or 'none'}"
                ) from exc
        return {**self._reused_uris, **uris}

    def _runs(self) -> list[RunLog]:
        """The pipeline's run first, then each stage's (one run when a stage runs alone)."""
        assert self._root is not None
        return [self._root, *[r for r in self._stage_runs.values() if r is not self._root]]

    def _guarded(self, body: Any) -> RunResult:
        assert self._root is not None
        runs = self._runs
        try:
            body()
            artifacts = self._log_artifacts()
        except KeyboardInterrupt:
            for run in runs():
                run.finish(KILLED)
            raise
        except BaseException as exc:
            failing = self._failing or self._root
            failing.set_tags({"mbrl.error": f"{type(exc).__name__}: {exc}"[:4000]})
            failing.log_text(traceback.format_exc(), "error.txt")
            for run in runs():
                run.finish(FAILED)
            if isinstance(exc, UserError):
                raise
            raise RunFailed(self._root.run_id, exc) from exc
        finally:
            for env in self._envs.values():
                env.close()
            self._envs.clear()
        for run in runs():
            run.finish(FINISHED)
        if self._checkpoints is not None:  # its artifacts are logged: nothing left to resume
            shutil.rmtree(self._checkpoints, ignore_errors=True)
        self._print_summary()
        return RunResult(
            run_id=self._root.run_id,
            status=FINISHED,
            artifacts=artifacts,
            metrics=dict(self._root.last_metrics),
            experiment_id=self.experiment_id,
        )

    def _print_summary(self) -> None:
        rows = []
        for run in self._runs():
            if run is self._root and self._stage_runs.get(run.name) is not run:
                wanted = ("final/eval_return_mean", "final/real_steps", "real_steps_to_target")
            else:
                wanted = STAGES[run.name].summary_metrics
            shown = {k: v for k, v in run.last_metrics.items() if k in wanted}
            rows.append((run.name, run.run_id[:12], shown))
        summary_table(f"{self.preset}  ({self.store.uri})", rows)
