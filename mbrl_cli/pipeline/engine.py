"""Runs a pipeline (a parent MLflow run, one nested run per stage) or a single stage.

Inside a pipeline, outputs pass between stages in memory through the `LoopState`; each
stage keeps one nested run for the whole pipeline, so a loop iteration costs no MLflow
run. Artifacts are written once, at the end, to the run of the stage that made them.
Checkpoints (`pipeline/checkpoint.py`) are taken between steps, so a killed pipeline
resumes into the same runs; steps outside the loop can be served by the stage cache.
"""

from __future__ import annotations

import contextlib
import random
import shutil
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_cli.console import stderr, summary_table
from mbrl_cli.data.digests import META_NAME, read_meta
from mbrl_cli.envs import EnvSpec, MbrlEnv, make_env
from mbrl_cli.errors import UserError, cause
from mbrl_cli.loop import LoopState, StageContext, StageLog
from mbrl_cli.loop.background import BackgroundWork
from mbrl_cli.pipeline.budget import TimeBudget, share_line
from mbrl_cli.pipeline.cache import StageCache
from mbrl_cli.pipeline.checkpoint import (
    REMOTE,
    Position,
    RunCopy,
    Written,
    fetch_from_run,
    latest_checkpoint,
    load_checkpoint,
    write_checkpoint,
)
from mbrl_cli.pipeline.launch import Launch
from mbrl_cli.pipeline.runs import RunBook
from mbrl_cli.pipeline.spec import LoopBlock, Pipeline, StageStep
from mbrl_cli.pipeline.writer import RunLease, WriterLock
from mbrl_cli.stages import STAGES
from mbrl_cli.stages.evaluate import resubmit_pending
from mbrl_cli.threads import split_for_overlap
from mbrl_cli.tracking import RunLog, TrackingStore
from mbrl_cli.tracking import tags as tag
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


# artifacts that are also MLflow logged models, with their model_type
LOGGED_MODEL_KINDS = {"model": "mbrl-world-model", "actor": "mbrl-actor"}
DATASET_USERS = ("fit-model", "train-actor", "dream")  # stages that learn from the dataset


class ArtifactWriteError(RuntimeError):
    """An artifact could not be written (disk full, permissions): the run fails cleanly."""


class RunFailed(Exception):
    """A run crashed; it is marked FAILED in the store with what was logged so far."""

    def __init__(self, run_id: str, cause: BaseException, unrecorded: str | None = None) -> None:
        message = f"run {run_id} failed: {type(cause).__name__}: {cause}"
        if unrecorded is not None:
            message += (
                f"; the store could not record the failure ({unrecorded}): its runs read "
                "RUNNING until the next mbrl command against this store, once there is space, "
                "marks them FAILED (or `mbrl run --resume` it)"
            )
        super().__init__(message)
        self.run_id = run_id
        self.cause = cause


def _write_problem(exc: BaseException) -> str:
    """What stopped a write, in a few words (an OSError's strerror, else its message)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return cause(exc, 160)


def seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class Runner:
    """Runs one launch: a pipeline (`run_pipeline`, `resume_pipeline`) or one stage."""

    def __init__(
        self,
        launch: Launch,
        spec: EnvSpec,
        store: TrackingStore,
        *,
        inputs: dict[str, Any],
        input_keys: dict[str, str],
        device: Any = "cpu",
    ) -> None:
        config = launch.config
        seed_everything(config.seed)
        self.launch = launch
        self.config = config
        self.device = device
        self.spec = spec
        self.store = store
        self.experiment_id = store.experiment_id(launch.experiment or launch.preset)
        self.state = LoopState.fresh(config.seed)
        for name, value in inputs.items():
            self.state.artifacts[name] = value
            self.state.artifact_keys[name] = input_keys.get(name)
        self.runs = RunBook(launch, store, self.experiment_id)
        self.cache = StageCache(store, config, device, launch.reuse)
        self._envs: dict[str, MbrlEnv] = {}
        self._failing: RunLog | None = None
        self._checkpoints: Path | None = None  # the checkpoint folder of a pipeline run
        self._lease: RunLease | None = None  # with a tracking server: who writes the run
        self._run_copy: RunCopy | None = None  # with a tracking server: the checkpoints' copy
        self._writer: WriterLock | None = None
        self._background: BackgroundWork | None = None  # overlapped in-loop evaluations
        self._threads_alone = 1  # torch's threads with nothing in the background
        self._last_checkpoint_steps = 0
        self.budget = TimeBudget(store)  # restarted when a run opens
        self._stop_system_metrics: Callable[[], None] = lambda: None

    def _watch_system(self, root: RunLog, *, resume: bool) -> None:
        """System metrics (system/cpu_utilization_percentage, ...) on the pipeline run."""
        if self.config.system_metrics:
            self._stop_system_metrics = self.store.start_system_metrics(root.run_id, resume=resume)

    # -- public ---------------------------------------------------------------------
    def run_pipeline(self, pipeline: Pipeline) -> RunResult:
        self.budget = TimeBudget(self.store)
        with self.budget.spend("tracking"):  # provenance (git, code digest) and MLflow
            root = self.runs.open_pipeline(
                self.launch.run_name or pipeline.name, pipeline.stage_names()
            )
        self._checkpoints = self.store.checkpoint_dir(root.run_id)
        self._writer = WriterLock(self._checkpoints)
        self._writer.acquire(root.run_id)  # a new run: nobody else holds it
        if self.store.is_remote:
            self._lease = RunLease(self.store, root.run_id)
            self._lease.acquire()
        self._announce(root)
        where = str(self._checkpoints)
        if self.store.is_remote:
            where += f" (a copy in the run's artifacts: {REMOTE}/)"
        root.set_tags({tag.CHECKPOINT_DIR: where})
        self._watch_system(root, resume=False)
        return self._guarded(lambda: self._pipeline_body(pipeline, Position()))

    def resume_pipeline(self, pipeline: Pipeline, run_id: str) -> RunResult:
        """Goes on with a killed or crashed pipeline run from its last checkpoint, logging
        into the same runs: metric values already stored are not sent again. Its time
        budget covers this process's share of the run."""
        self.budget = TimeBudget(self.store)
        self._checkpoints = self.store.checkpoint_dir(run_id)
        self._writer = WriterLock(self._checkpoints)
        self._writer.acquire(run_id)  # before the run is touched: refused while it is written
        if self.store.is_remote:  # and no other machine may be writing it either
            self._lease = RunLease(self.store, self.store.resolve_run_id(run_id))
            try:
                self._lease.acquire()
            except BaseException:
                self._writer.release(remove_if_empty=True)  # refused: leave nothing here
                raise
        with self.budget.spend("tracking"):
            root = self.runs.reopen(run_id)
            if self.store.is_remote:  # written elsewhere, or newer there than here
                fetch_from_run(self.store, root.run_id, self._checkpoints)
        self._announce(root)
        folder = latest_checkpoint(self._checkpoints)
        counts: dict[str, dict[str, int]] = {}
        last: dict[str, dict[str, float]] = {}
        position = Position()
        if folder is not None:
            restored = load_checkpoint(folder, self.device)
            self.state, position = restored.state, restored.position
            counts, last = restored.metric_counts, restored.last_metrics
            self._last_checkpoint_steps = restored.last_checkpoint_steps
        for run in self.runs.all():
            key = self.runs.key(run)
            run.resume_after(counts.get(key, {}), last.get(key, {}))
        root.set_tags({tag.RESUMED_FROM: folder.name if folder else "start"})
        self._watch_system(root, resume=True)
        return self._guarded(lambda: self._pipeline_body(pipeline, position))

    def run_stage(self, stage: str) -> RunResult:
        missing = [n for n in STAGES[stage].required_inputs if n not in self.state.artifacts]
        if missing:
            options = " and ".join(f"--{name}" for name in missing)
            raise UserError(f"{stage} needs {options} (an artifact URI or a local path)")
        self.budget = TimeBudget(self.store)
        with self.budget.spend("tracking"):
            self.runs.open_stage_alone(stage)
        return self._guarded(lambda: self._run_step(StageStep(stage), cacheable=True))

    def _status(self, in_loop: bool) -> str:
        """'pass 3/5 · 600/1,000 real steps · eval -149.6': where a pipeline is, for the bars."""
        cfg, state = self.config, self.state
        parts = []
        if in_loop:
            per = max(cfg.collect.steps, 1)
            passes = max(1, -(-max(cfg.loop.env_steps - cfg.collect.seed_steps, 0) // per))
            parts.append(f"pass {state.iteration + 1}/{passes}")
            parts.append(f"{state.env_steps:,}/{cfg.loop.env_steps:,} real steps")
        elif state.env_steps:
            parts.append(f"{state.env_steps:,} real steps")
        if state.last_evaluation is not None:
            parts.append(f"eval {state.last_evaluation.return_mean:.1f}")
        return " · ".join(parts)

    def _announce(self, root: RunLog) -> None:
        """The run id and where to watch it, before the run spends any time."""
        where = self.store.run_address(self.experiment_id, root.run_id)
        stderr.print(f"run {root.run_id} ({self.launch.preset}): {where}", highlight=False,
                     soft_wrap=True)  # fmt: skip

    def _env(self, role: str) -> MbrlEnv:
        if role not in self._envs:
            self._envs[role] = make_env(self.config.env, render_video=role == "video")
        return self._envs[role]

    # -- execution ------------------------------------------------------------------
    def _overlaps_evaluation(self, pipeline: Pipeline) -> bool:
        """Whether in-loop evaluations run in a worker (`evaluate.overlap`)."""
        import torch

        cfg = self.config
        loops = [step for step in pipeline.steps if isinstance(step, LoopBlock)]
        in_loop = any(s.stage == "evaluate" for loop in loops for s in loop.steps)
        if not in_loop or not cfg.evaluate.in_loop or cfg.evaluate.overlap is False:
            return False
        if cfg.evaluate.overlap is True:
            return True
        on_cpu = str(self.device).startswith("cpu")
        return (cfg.evaluate.policy == "planner" and on_cpu and not cfg.loop.stop_at_target
                and torch.get_num_threads() >= 2)  # fmt: skip

    def _start_background(self, pipeline: Pipeline) -> None:
        """Splits the threads between the loop and the evaluations' workers
        (`split_for_overlap`), the same way on a resume, which has the same thread count."""
        import torch

        if not self._overlaps_evaluation(pipeline):
            return
        threads = torch.get_num_threads()
        loop, worker, workers = split_for_overlap(threads)
        torch.set_num_threads(loop)
        self._threads_alone = threads
        self._background = BackgroundWork(worker, workers)
        split = f"{loop} thread(s) for the loop, {workers} worker(s) of {worker} for evaluations"
        self.runs.opened_root.set_tags({tag.EVAL_OVERLAP: f"on: {split}"})
        if self.state.pending_evaluations:  # in flight when the checkpoint was taken
            step = StageStep("evaluate")
            ctx = self._context(step, self.runs.stage("evaluate"), in_loop=True)
            resubmit_pending(ctx, self._background)

    def _pipeline_body(self, pipeline: Pipeline, start: Position) -> None:
        self._start_background(pipeline)
        once = [name for name in pipeline.stage_names() if pipeline.count(name) == 1]
        for index, step in enumerate(pipeline.steps):
            if index < start.block:
                if isinstance(step, LoopBlock):  # resumed past the loop: as if it ended here
                    self._end_background()
                continue
            if isinstance(step, LoopBlock):
                first = start.inner if index == start.block else 0
                self._run_loop(step, index, first)
                self._end_background()
            else:
                self._run_step(step, cacheable=step.stage in once)
                self._maybe_checkpoint(Position(index + 1))
        self._wait_for_background()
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
            if self.config.loop.stop_at_target:
                self._wait_for_background()
                if self._first_reach() is not None:
                    break

    # -- checkpoints ----------------------------------------------------------------
    def _maybe_checkpoint(self, position: Position) -> None:
        if self.state.env_steps - self._last_checkpoint_steps >= self.config.checkpoint.every:
            self._checkpoint(position)

    def _checkpoint(self, position: Position) -> None:
        """Flushes every run first, so the checkpoint's metric counts are what the store holds."""
        if self._checkpoints is None:
            return
        self._wait_for_background(keep_current=True)
        with self.budget.spend("checkpoint"):
            self._write_checkpoint(position)

    def _end_background(self) -> None:
        """After the loop: its evaluations in, and every thread back for the steps after it
        (the last fit, the final evaluation), which nothing runs beside."""
        if self._background is None:
            return
        import torch

        self._wait_for_background()
        self._background.close()
        self._background = None
        torch.set_num_threads(self._threads_alone)

    def _wait_for_background(self, *, keep_current: bool = False) -> None:
        """Takes in the finished evaluations, and waits for the unfinished; `keep_current`
        leaves in flight those of the artifacts the loop still holds (a checkpoint records
        them by their real-step count, and a resume runs them again)."""
        if self._background is None:
            return
        versions = tuple(self.state.versions.get(n, 0) for n in ("model", "actor"))
        self._take_background(wait=True, keep=lambda key: keep_current and key[1] == versions)

    def _take_background(self, *, wait: bool, keep: Callable[[Any], bool] | None = None) -> None:
        """Finished evaluations logged now, and with `wait` the unfinished but `keep`'s once
        they finish; one that failed fails the evaluate run. Evaluation's time."""
        assert self._background is not None
        with self.budget.spend("evaluate"):
            self._failing = self.runs.stages.get("evaluate")
            self._background.poll()
            if wait:
                self._background.wait(keep=keep or (lambda key: False))
            self._failing = None

    def _write_checkpoint(self, position: Position) -> None:
        assert self._checkpoints is not None
        runs = self.runs.all()
        for run in runs:
            run.flush()
        try:
            written = write_checkpoint(
                self._checkpoints,
                self.state,
                position,
                metric_counts={self.runs.key(r): dict(r.metric_counts) for r in runs},
                last_metrics={self.runs.key(r): dict(r.last_metrics) for r in runs},
            )
        except (OSError, RuntimeError) as exc:  # the previous checkpoint stays as it was
            previous = latest_checkpoint(self._checkpoints)
            raise ArtifactWriteError(
                f"writing a checkpoint into {self._checkpoints} failed ({_write_problem(exc)}); "
                f"the last one loadable: {previous.name if previous else 'none'}"
            ) from exc
        if self.store.is_remote:  # where any machine that reaches the server finds it
            self._copy_checkpoint(written)
        self._last_checkpoint_steps = self.state.env_steps
        self.runs.opened_root.set_tags(
            {tag.LAST_CHECKPOINT: f"{written.folder.name} at {self.state.env_steps} env steps"}
        )

    def _copy_checkpoint(self, written: Written) -> None:
        """The checkpoint into the run's artifacts; a server away a moment costs the copy
        one checkpoint (the next push makes it good), not the run."""
        assert self._checkpoints is not None
        if self._run_copy is None:
            self._run_copy = RunCopy(self.runs.opened_root, self._checkpoints)
        try:
            self._run_copy.push(written)
        except Exception as exc:
            stderr.print(f"[yellow]note:[/] the checkpoint's copy on the tracking server is "
                         f"behind ({cause(exc, 160)}); the next checkpoint tries again",
                         highlight=False)  # fmt: skip

    def _run_step(self, step: StageStep, *, cacheable: bool = False, in_loop: bool = False) -> None:
        if self._background is not None:  # evaluations that came back: logged now
            self._take_background(wait=False)
        with self.budget.spend("tracking"):  # opened on a stage's first step
            run = self.runs.stage(step.stage)
        with self.budget.spend(STAGES[step.stage].time_part):
            self._run_or_reuse(step, run, cacheable=cacheable, in_loop=in_loop)

    def _run_or_reuse(
        self, step: StageStep, run: RunLog, *, cacheable: bool, in_loop: bool
    ) -> None:
        key = self.cache.key(step.stage, dict(step.args), self.state) if cacheable else None
        if key is not None and self.cache.serve(key, self.state, run):
            return
        since = (self.state.env_steps, len(self.state.evaluations))
        self._failing = run
        STAGES[step.stage].run(self._context(step, run, in_loop=in_loop))
        self._failing = None
        produced = [name for name, by in self.state.producers.items() if by == step.stage]
        for name in produced:
            self.state.artifact_keys[name] = None if key is None else f"{key}/{name}"
        if key is not None:
            self.cache.record(key, run, produced, self.state, since)

    def _context(self, step: StageStep, run: RunLog, *, in_loop: bool) -> StageContext:
        return StageContext(
            config=self.config,
            spec=self.spec,
            state=self.state,
            log=StageLog(run, self.runs.root if run is not self.runs.root else None, self.state),
            args=step.args,
            env=self._env,
            device=self.device,
            stage=step.stage,
            in_loop=in_loop,
            status=self._status(in_loop),
            background=self._background,
        )

    def _log_final_metrics(self) -> None:
        last = self.state.last_evaluation
        if last is None:
            return
        final = {
            "final/eval_return_mean": last.return_mean,
            "final/real_steps": self.state.env_steps,
        }
        if last.success_rate is not None:
            final["final/eval_success_rate"] = last.success_rate
        root = self.runs.opened_root
        if self.config.has_target:
            reached = self._first_reach()
            root.set_tags({tag.TARGET_REACHED: str(reached is not None).lower()})
            if reached is not None:
                final["real_steps_to_target"] = reached
        root.log_metrics(final, self.state.env_steps)

    def _first_reach(self) -> int | None:
        """Real steps at the first evaluation at or above the preset's target (None: never
        reached, or no target named)."""
        cfg = self.config
        if cfg.target_success is not None:
            hits = [
                e for e in self.state.evaluations if (e.success_rate or 0.0) >= cfg.target_success
            ]
        elif cfg.target_return is not None:
            hits = [e for e in self.state.evaluations if e.return_mean >= cfg.target_return]
        else:
            hits = []
        return hits[0].env_steps if hits else None

    def _log_artifacts(self) -> dict[str, str]:
        """Each artifact a stage made, logged on that stage's run; the world model and the
        actor also as MLflow logged models (`<name>:logged`: their models:/ URI), the dataset
        as an MLflow dataset input of the runs that made and used it."""
        uris = {}
        for name, value in self.state.artifacts.items():
            producer = self.state.producers.get(name)
            if producer is None:  # an input nobody changed: it already lives elsewhere
                if name == "dataset" and name in (self.launch.inputs or {}):
                    self._record_dataset(self.launch.inputs[name], None, None)
                continue
            run = self.runs.stages[producer]
            try:
                folder = run.scratch_dir() / name
                value.save(folder)
                uris[name] = run.log_artifact_dir(folder, name)
                if name in LOGGED_MODEL_KINDS:
                    uris[f"{name}:logged"] = run.log_model(
                        name, folder, LOGGED_MODEL_KINDS[name],
                        {"env.id": self.spec.env_id, "model.kind": self.config.model.kind},
                    )  # fmt: skip
            except (OSError, RuntimeError) as exc:  # a full disk (torch.save: RuntimeError)
                raise ArtifactWriteError(
                    f"writing artifact '{name}' failed ({_write_problem(exc)}); "
                    f"logged before it: {', '.join(uris) or 'none'}"
                ) from exc
            if name == "dataset":
                self._record_dataset(uris[name], folder, run)
        return {**self.cache.reused_uris, **uris}

    def _record_dataset(self, uri: str, folder: Path | None, producer: RunLog | None) -> None:
        """The dataset as an input of the run that collected it and of the stage runs that
        trained or dreamed on it: the UI's Datasets link them by its digest."""
        meta = read_meta(folder / META_NAME) if folder is not None else {}
        digest = meta.get("sha256") or self.state.artifact_keys.get("dataset") or "unknown"
        profile = {k: meta[k] for k in ("episodes", "transitions") if k in meta}
        used_by = [(producer, "collected")] if producer is not None else []
        used_by += [(self.runs.stages[s], "training") for s in DATASET_USERS
                    if s in self.runs.stages]  # fmt: skip
        for run, context in used_by:
            run.log_dataset("dataset", uri, digest, context, profile)

    def _guarded(self, body: Callable[[], None]) -> RunResult:
        """Runs `body`, then logs the artifacts; every run ends FINISHED, FAILED (with the
        error on the stage that raised it) or KILLED, exactly once."""
        root = self.runs.opened_root
        try:
            body()
            with self.budget.spend("checkpoint"):  # the final artifacts
                artifacts = self._log_artifacts()
        except KeyboardInterrupt:
            root.log_metrics(self.budget.metrics(self.state.env_steps), self.state.env_steps)
            self.runs.finish(KILLED)
            raise
        except BaseException as exc:
            unrecorded = self._record_failure(root, exc, traceback.format_exc())
            if unrecorded is not None and self._writer is not None:
                self._writer.note_unrecorded_failure(f"{type(exc).__name__}: {exc}")
            if isinstance(exc, UserError) and unrecorded is None:
                raise
            raise RunFailed(root.run_id, exc, unrecorded) from exc
        finally:
            if self._background is not None:
                self._background.close()
            self._stop_system_metrics()
            for env in self._envs.values():
                env.close()
            self._envs.clear()
            if self._writer is not None:
                self._writer.release()
            if self._lease is not None:
                self._lease.release()
        time_budget = self.budget.metrics(self.state.env_steps)
        root.log_metrics(time_budget, self.state.env_steps)
        self.runs.finish(FINISHED)
        if self._checkpoints is not None:  # its artifacts are logged: nothing left to resume
            if self.store.is_remote:
                root.delete_artifacts(REMOTE)
            shutil.rmtree(self._checkpoints, ignore_errors=True)
            for folder in (self._checkpoints.parent, self._checkpoints.parent.parent):
                with contextlib.suppress(OSError):  # only folders left empty go
                    folder.rmdir()
        self._print_summary()
        stderr.print(share_line(time_budget), highlight=False)
        return RunResult(
            run_id=root.run_id,
            status=FINISHED,
            artifacts=artifacts,
            metrics=dict(root.last_metrics),
            experiment_id=self.experiment_id,
        )

    def _record_failure(self, root: RunLog, exc: BaseException, trace: str) -> str | None:
        """Marks every run FAILED, the error on the stage that raised it. Returns why the
        store could not take that (a full disk holds the store too), or None."""
        problem = None
        failing = self._failing or root
        try:
            root.log_metrics(self.budget.metrics(self.state.env_steps), self.state.env_steps)
            failing.set_tags({tag.ERROR: f"{type(exc).__name__}: {exc}"[:4000]})
            failing.log_text(trace, "error.txt")
        except Exception as store_exc:
            problem = cause(store_exc, 120)
        for run in self.runs.all():
            try:
                run.finish(FAILED)
            except Exception as store_exc:
                problem = problem or cause(store_exc, 120)
        return problem

    def _print_summary(self) -> None:
        rows = []
        for run in self.runs.all():
            if self.runs.is_pipeline_root(run):
                wanted = ("final/eval_return_mean", "final/real_steps", "real_steps_to_target")
            else:
                wanted = STAGES[run.name].summary_metrics
            shown = {k: v for k, v in run.last_metrics.items() if k in wanted}
            rows.append((run.name, run.run_id[:12], shown))
        summary_table(f"{self.launch.preset}  ({self.store.uri})", rows)
