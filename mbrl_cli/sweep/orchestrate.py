"""`mbrl sweep`: a parent run, one child pipeline run per grid cell, then the summary.

Trials are tagged `mbrl.sweep_id`, `mbrl.sweep_trial` and `mbrl.sweep_cell` and keep
their config as params, so the MLflow UI groups them by `plan.horizon`, `seed`, ...
A trial that fails is recorded FAILED with its error (a trial whose config is invalid
never starts a process: its FAILED run holds the message); the others go on. A trial whose
process or node dies under it (a lost Ray node, the OOM killer) is tried again, up to
`retries` times, by `mbrl run --resume` of its run: it goes on from its last checkpoint
on whichever node runs it, and the summary counts the retries.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

from mbrl_cli.config.resolve import parse_override
from mbrl_cli.config.schema import RunConfig
from mbrl_cli.console import Bar, progress_bar
from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.errors import UserError
from mbrl_cli.pipeline.spec import LoopBlock, load_pipeline
from mbrl_cli.sweep import summary
from mbrl_cli.sweep.executors import Trial, TrialOutcome, make_executor
from mbrl_cli.sweep.grid import Axis, Cell, cells, parse_grid
from mbrl_cli.threads import usable_cores
from mbrl_cli.tracking import RunLog, RunRecord, TrackingStore
from mbrl_cli.tracking import tags as tag
from mbrl_cli.tracking.store import FAILED, FINISHED, KILLED


@dataclass(frozen=True)
class SweepResult:
    run_id: str
    trials: int
    failed: int
    killed: int
    summary_uris: dict[str, str]
    retries: int = 0

    def as_json(self) -> dict:
        return self.__dict__.copy()


def _absolute_uri(uri: str) -> str:
    """Trials may start elsewhere (a Ray worker): a relative sqlite path would move."""
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        return f"sqlite:///{Path(uri.removeprefix('sqlite:///')).resolve()}"
    return uri


@dataclass(frozen=True)
class SweepPlan:
    """A sweep before it runs: its fixed overrides, its cells, how many run at once. Every
    trial's config is validated here, so `--dry-run` reports what a real sweep would."""

    preset: str
    fixed: list[str]
    axes: list[Axis]  # the swept keys, each with two or more values
    base: RunConfig
    cells: list[Cell]
    reuse: bool
    workers: int
    threads: int

    @classmethod
    def make(
        cls,
        preset: str,
        words: list[str],
        *,
        workers: int | None = None,
        reuse: bool | None = None,
        fixed: list[str] | None = None,
    ) -> SweepPlan:
        axes = parse_grid(words)
        for axis in axes:
            parse_override(f"{axis.key}={axis.values[0]}")
        # a word with one value is a fixed override of every trial, not a grid axis
        fixed = [
            *(fixed or []),
            *(f"{a.key}={a.values[0]}" for a in axes if len(a.values) == 1),
        ]
        base = resolve_task_config(preset, fixed)[0]  # the preset must be valid
        swept = [a for a in axes if len(a.values) > 1]
        grid = cells(swept)
        pipeline = load_pipeline(base.pipeline)
        offline = not any(isinstance(s, LoopBlock) for s in pipeline.steps)
        cores = usable_cores()
        at_once = max(1, min(workers or cores, len(grid)))
        return cls(preset, fixed, swept, base, grid, offline if reuse is None else reuse, at_once,
                   max(1, cores // at_once))  # fmt: skip

    def invalid(self, cell: Cell) -> str | None:
        """Why this trial's config is invalid (it is then recorded FAILED), or None."""
        try:
            resolve_task_config(self.preset, [*self.fixed, *cell.overrides])
        except UserError as exc:
            return str(exc)
        return None

    def describe(self) -> str:
        """What `mbrl sweep --dry-run` prints: one line per trial, then how it would run."""
        count = f"{len(self.cells)} trial{'s' if len(self.cells) != 1 else ''}"
        lines = [f"# sweep {Path(self.preset).stem}: {count}"
                 + (f", fixed: {' '.join(self.fixed)}" if self.fixed else "")]  # fmt: skip
        for index, cell in enumerate(self.cells):
            problem = self.invalid(cell)
            state = f"  # invalid, would be recorded FAILED: {problem}" if problem else ""
            lines.append(f"{index:>3}  {cell.name or '(no swept keys)'}{state}")
        lines.append(
            f"# {self.workers} at a time x {self.threads} torch threads; stage cache "
            f"{'on' if self.reuse else 'off'}; dry run: no run was opened"
        )
        return "\n".join(lines)


class Sweep:
    def __init__(
        self,
        preset: str,
        words: list[str],
        store: TrackingStore,
        *,
        executor: str = "local",
        workers: int | None = None,
        ray_address: str | None = None,
        experiment: str | None = None,
        reuse: bool | None = None,
        fixed: list[str] | None = None,
        retries: int = 2,
    ) -> None:
        self.plan = plan = SweepPlan.make(preset, words, workers=workers, reuse=reuse, fixed=fixed)
        self.preset, self.words, self.fixed = preset, words, plan.fixed
        self.base, self.cells, self.reuse = plan.base, plan.cells, plan.reuse
        self.workers, self.threads = plan.workers, plan.threads
        self.store = store
        self.uri = _absolute_uri(store.uri)
        if (
            executor == "ray"
            and self.uri.startswith("sqlite:")
            and ray_address
            not in (
                None,
                "local",
            )
        ):
            raise UserError(
                "--executor ray with a remote cluster needs an http:// tracking server that "
                "every node reaches (--tracking-uri http://HOST:PORT); sqlite is local to this "
                "machine"
            )
        self.executor = make_executor(executor, self.workers, self.threads, ray_address)
        self.experiment_id = store.experiment_id(experiment or Path(preset).stem)
        self.parent: RunLog | None = None
        self.done: dict[int, TrialOutcome] = {}
        self.retries = retries
        self._tries: dict[int, int] = {}  # retries taken, per trial index
        self._stopping = False
        self._bar: Bar | None = None

    # -- running ----------------------------------------------------------------------
    def run(self) -> SweepResult:
        self._open_parent({})
        trials = self._valid_trials(range(len(self.cells)))
        self._announce(len(self.cells))
        return self._drive("sweep", len(trials), lambda: self._execute(trials))

    def _drive(self, label: str, total: int, body: Callable[[], None]) -> SweepResult:
        """Runs `body` under a bar of `total` trials; Ctrl-C marks what did not finish
        KILLED; the executor is closed either way; then the summary."""
        try:
            with progress_bar(label, total=total, unit="trials") as self._bar:
                body()
        except KeyboardInterrupt:
            self._interrupted()
            raise
        finally:
            self.executor.close()
        return self._finish()

    def _open_parent(self, extra: dict[str, object], reopen: str | None = None) -> None:
        """The sweep's own run (or, resuming a search, the one it had), with its params."""
        from mbrl_cli.pipeline.provenance import run_tags

        if reopen is not None:
            self.parent = self.store.reopen_run(reopen, f"sweep-{Path(self.preset).stem}")
            return
        tags = {**run_tags(self.base, Path(self.preset).stem), tag.KIND: tag.SWEEP,
                tag.SWEEP_GRID: " ".join(self.words)}  # fmt: skip
        self.parent = self.store.start_run(
            self.experiment_id, f"sweep-{Path(self.preset).stem}", tags=tags
        )
        self.parent.set_tags({tag.SWEEP_ID: self.parent.run_id})
        self.parent.log_params(
            {
                "sweep.grid": " ".join(self.words),
                "sweep.fixed": " ".join(self.fixed),
                "sweep.executor": self.executor.name,
                "sweep.workers": self.workers,
                "sweep.threads_per_trial": self.threads,
                "sweep.trials": len(self.cells),
                "sweep.reuse": self.reuse,
                "sweep.retries": self.retries,
                **extra,
            }  # fmt: skip
        )

    def _valid_trials(self, indices: Iterable[int]) -> list[Trial]:
        """The trials to start; one whose config is invalid is recorded FAILED instead."""
        trials = []
        for index in indices:
            cell = self.cells[index]
            problem = self.plan.invalid(cell)
            if problem is not None:
                self._record(index, cell, FAILED, problem)
                continue
            trials.append(Trial(index, cell, self._args(index, cell), self.threads))
        return trials

    def _announce(self, count: int) -> None:
        from mbrl_cli.console import stderr

        assert self.parent is not None
        stderr.print(
            f"sweep {self.parent.run_id}: {count} trials, {self.executor.name} "
            f"executor, {self.workers} at a time x {self.threads} threads", highlight=False,
        )  # fmt: skip

    def _execute(self, trials: list[Trial]) -> None:
        """With the stage cache, the first trial of each seed runs first (the stages before
        planning depend on the seed), so the others reuse what it made; one such trial
        alone gets every worker's threads instead of leaving cores idle."""
        if self.reuse and len(trials) > 1:
            firsts: dict[str | None, Trial] = {}
            for trial in trials:
                firsts.setdefault(trial.cell.seed, trial)
            leaders = list(firsts.values())
            if len(leaders) == 1:
                leaders = [replace(leaders[0], threads=self.threads * self.workers)]
            self.executor.run(leaders, self._on_done)
            led = {t.index for t in leaders}
            trials = [t for t in trials if t.index not in led]
        self.executor.run(trials, self._on_done)

    def _interrupted(self) -> None:
        assert self.parent is not None
        self._stopping = True  # what ends now is not retried
        self.executor.stop()
        self._mark_unfinished_killed()
        self.parent.finish(KILLED)

    def _args(self, index: int, cell: Cell) -> tuple[str, ...]:
        assert self.parent is not None
        return (
            "run", self.preset, *self.fixed, *cell.overrides, "--json",
            "--tracking-uri", self.uri, "--experiment", self._experiment_name(),
            "--run-name", self._trial_name(index, cell), "--parent-run", self.parent.run_id,
            "--tag", f"{tag.SWEEP_ID}={self.parent.run_id}", "--tag", f"{tag.SWEEP_TRIAL}={index}",
            "--tag", f"{tag.SWEEP_CELL}={cell.group_label}",
            "--reuse" if self.reuse else "--force",
        )  # fmt: skip

    @staticmethod
    def _trial_name(index: int, cell: Cell) -> str:
        return cell.name or f"trial-{index}"  # a grid of one cell has no settings to show

    def _experiment_name(self) -> str:
        return self.store.experiment_name(self.experiment_id)

    def _trial_runs(self) -> dict[int, RunRecord]:
        assert self.parent is not None
        found = self.store.sweep_runs(self.parent.run_id, self.experiment_id)
        return {int(r.tags[tag.SWEEP_TRIAL]): r for r in found if tag.SWEEP_TRIAL in r.tags}

    def _on_done(self, outcome: TrialOutcome) -> Trial | None:
        """Records a trial's end; returns the trial to run again when it was lost."""
        from mbrl_cli.console import stderr

        index = outcome.trial.index
        if outcome.lost and not self._stopping and self._tries.get(index, 0) < self.retries:
            return self._retry(outcome)
        self.done[outcome.trial.index] = outcome
        if self._bar is not None:
            self._bar.advance()
        cell = outcome.trial.cell
        if outcome.returncode == 0:
            stderr.print(f"trial {outcome.trial.index} done ({outcome.wall_s:.0f} s): "
                         f"{' '.join(cell.overrides)}", highlight=False)  # fmt: skip
            return
        message = _last_error(outcome.stderr_tail)
        stderr.print(f"[red]trial {outcome.trial.index} failed[/] (exit {outcome.returncode}): "
                     f"{message}", highlight=False)  # fmt: skip
        run = self._trial_runs().get(outcome.trial.index)
        if run is None:  # it stopped before opening a run: record it here
            status = KILLED if outcome.returncode == 130 else FAILED
            self._record(outcome.trial.index, cell, status, message)

    def _retry(self, outcome: TrialOutcome) -> Trial:
        """The lost trial again: `--resume` of its run when it had opened one (it goes on
        from its last checkpoint), else its first command."""
        from mbrl_cli.console import stderr

        trial = outcome.trial
        self._tries[trial.index] = tries = self._tries.get(trial.index, 0) + 1
        run = self._trial_runs().get(trial.index)
        if run is not None and run.status == "RUNNING":
            args: tuple[str, ...] = ("run", "--resume", run.run_id, "--json",
                                     "--tracking-uri", self.uri)  # fmt: skip
            how = f"resuming run {run.run_id[:12]} from its last checkpoint"
        else:
            args, how = trial.args, "from the start"
        stderr.print(f"[yellow]trial {trial.index} lost[/] ({_last_error(outcome.stderr_tail)}): "
                     f"retry {tries} of {self.retries}, {how}", highlight=False)  # fmt: skip
        return replace(trial, args=args)

    def _record(self, index: int, cell: Cell, status: str, message: str) -> None:
        """A child run for a trial that never opened its own, holding what went wrong."""
        assert self.parent is not None
        run = self.store.start_run(
            self.experiment_id, self._trial_name(index, cell), parent=self.parent,
            tags={tag.SWEEP_ID: self.parent.run_id, tag.SWEEP_TRIAL: str(index),
                  tag.SWEEP_CELL: cell.group_label, tag.KIND: tag.PIPELINE,
                  tag.ERROR: message[:4000]},
        )  # fmt: skip
        run.log_params({key: value for key, value in cell.values})
        run.log_text(message + "\n", "error.txt")
        run.finish(status)

    def _mark_unfinished_killed(self) -> None:
        runs = self._trial_runs()
        for index, cell in enumerate(self.cells):
            run = runs.get(index)
            if run is None:
                self._record(index, cell, KILLED, "the sweep was interrupted before this trial")
            elif run.status == "RUNNING":
                self.store.set_status(run.run_id, KILLED)

    # -- summary ----------------------------------------------------------------------
    def _grid_text(self) -> str:
        return " ".join(f"{a.key}={','.join(a.values)}" for a in self.plan.axes)

    def _finish(self) -> SweepResult:
        assert self.parent is not None
        runs = self._trial_runs()
        results = [
            summary.trial_result(runs[i], cell.group, cell.seed)
            for i, cell in enumerate(self.cells)
            if i in runs
        ]
        table = summary.summarize(results)
        title = f"sweep {self.parent.run_id[:8]} of {Path(self.preset).stem}: {self._grid_text()}"
        summary.print_table(title, table)
        folder = self.parent.scratch_dir()
        uris = {
            "csv": self.parent.log_file(summary.write_csv(table, folder / "summary.csv")),
            "png": self.parent.log_file(
                summary.plot(table, folder / "summary.png", title, self.base.target_return)
            ),
        }
        failed = sum(r.status == FAILED for r in results)
        killed = sum(r.status == KILLED for r in results)
        retries = sum(self._tries.values())
        self.parent.log_metrics({"sweep/trials_finished": float(len(results) - failed - killed),
                                 "sweep/trials_failed": float(failed),
                                 "sweep/trial_retries": float(retries)}, 0)  # fmt: skip
        self.parent.finish(FINISHED)
        return SweepResult(self.parent.run_id, len(self.cells), failed, killed, uris, retries)


def _last_error(tail: str) -> str:
    lines = [line.strip() for line in tail.strip().splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    return (errors[-1] if errors else lines[-1] if lines else "no output")[:1000]
