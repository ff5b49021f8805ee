"""Runs a pipeline (a parent MLflow run, one nested run per stage) or a single stage.

Inside a pipeline, outputs pass between stages in memory through the `LoopState`; each
stage keeps one nested run for the whole pipeline, so a loop iteration costs no MLflow
run. Artifacts are written once, at the end, to the run of the stage that made them.
"""

from __future__ import annotations

import random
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
        device: Any = "cpu",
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
        self.input_uris = input_uris or {}
        self._envs: dict[str, MbrlEnv] = {}
        self._root: RunLog | None = None
        self._stage_runs: dict[str, RunLog] = {}
        self._failing: RunLog | None = None

    # -- public ---------------------------------------------------------------------
    def run_pipeline(self, pipeline: Pipeline) -> RunResult:
        self._root = self._open_run(self.run_name or pipeline.name, {"mbrl.kind": "pipeline"})
        return self._guarded(lambda: self._pipeline_body(pipeline))

    def run_stage(self, stage: str) -> RunResult:
        missing = [n for n in STAGES[stage].required_inputs if n not in self.state.artifacts]
        if missing:
            options = " and ".join(f"--{name}" for name in missing)
            raise UserError(f"{stage} needs {options} (an artifact URI or a local path)")
        self._root = self._open_run(
            self.run_name or stage, {"mbrl.kind": "stage", "mbrl.stage": stage}
        )
        self._stage_runs[stage] = self._root
        return self._guarded(lambda: self._run_step(StageStep(stage)))

    # -- runs -----------------------------------------------------------------------
    def _open_run(
        self, name: str, extra_tags: dict[str, str], parent: RunLog | None = None
    ) -> RunLog:
        tags = {**run_tags(self.config, self.preset), **extra_tags}
        tags.update({f"mbrl.input.{k}": v for k, v in self.input_uris.items()})
        run = self.store.start_run(self.experiment_id, name, parent=parent, tags=tags)
        run.log_params(flatten_config(self.config))
        run.log_text(config_yaml(self.config), "config.yaml")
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
    def _pipeline_body(self, pipeline: Pipeline) -> None:
        for step in pipeline.steps:
            if isinstance(step, LoopBlock):
                self._run_loop(step)
            else:
                self._run_step(step)
        self._log_final_metrics()

    def _run_loop(self, loop: LoopBlock) -> None:
        budget = self.config.loop.env_steps
        while self.state.env_steps < budget:
            before = self.state.env_steps
            for step in loop.steps:
                self._run_step(step)
            self.state.iteration += 1
            if self.state.env_steps == before:
                raise UserError("the pipeline's loop spends no real env steps: check collect.steps")

    def _run_step(self, step: StageStep) -> None:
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
        )
        stage.run(ctx)
        self._failing = None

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
            folder = run.scratch_dir() / name
            value.save(folder)
            uris[name] = run.log_artifact_dir(folder, name)
        return uris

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
