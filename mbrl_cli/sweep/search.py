"""`mbrl sweep --search optuna|random`: sampled settings instead of a grid.

    mbrl sweep pendulum-tdmpc --search optuna --trials 20 plan.horizon=range(1,16)
        plan.use_value=choice(true,false) model.lr=loguniform(1e-4,1e-2) seed=0,1,2

Each word with a distribution is a searched key; the other words are as in a grid (a comma
list is swept for every point, `seed=0,1,2` the usual one; one value is fixed). Each point
the sampler proposes runs as one trial per cell of that grid, child runs of the sweep run
exactly as grid trials are; its objective is the mean of `--objective` (a metric of the
trial runs, `final/eval_return_mean` by default) over them. Optuna's study lives in
`optuna.db` beside a local store (or `--study-storage`), named after the sweep run, so
`mbrl sweep ... --resume SWEEP_ID` continues a killed search: points that had finished are
kept, the one that was running is marked failed and proposed again by the sampler.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mbrl_cli.errors import UserError
from mbrl_cli.sweep.grid import Cell, split_values
from mbrl_cli.sweep.orchestrate import Sweep, SweepResult
from mbrl_cli.tracking import TrackingStore
from mbrl_cli.tracking import tags as tag

FORM = re.compile(r"^(range|int|uniform|loguniform|choice)\((.*)\)$")
SEARCHES = ("optuna", "random")


@dataclass(frozen=True)
class Dimension:
    """One searched key: `range(a,b)` integers a..b-1, `int(a,b)` a..b, `uniform(a,b)`,
    `loguniform(a,b)` floats, `choice(v1,v2,...)` YAML values."""

    key: str
    form: str
    args: tuple[str, ...]

    def suggest(self, trial: Any) -> str:
        """The value for this point, as the YAML text of an override."""
        if self.form == "choice":
            return str(trial.suggest_categorical(self.key, list(self.args)))
        low, high = self._bounds()
        if self.form in ("range", "int"):
            top = int(high) - (1 if self.form == "range" else 0)
            return str(trial.suggest_int(self.key, int(low), top))
        return repr(trial.suggest_float(self.key, low, high, log=self.form == "loguniform"))

    def _bounds(self) -> tuple[float, float]:
        try:
            low, high = (float(a) for a in self.args)
        except ValueError:
            raise UserError(f"{self.key}: {self.form}(low,high) takes two numbers") from None
        wrong = high <= low + (1 if self.form == "range" else 0) - (1 if self.form == "int" else 0)
        if wrong or (self.form == "loguniform" and low <= 0) or not math.isfinite(high - low):
            raise UserError(f"{self.key}: {self.form}({low:g},{high:g}) is an empty range")
        return low, high


def split_space(words: list[str]) -> tuple[list[Dimension], list[str]]:
    """The searched keys, and the words left for the grid."""
    space, rest = [], []
    for word in words:
        key, _, raw = word.partition("=")
        found = FORM.match(raw.strip())
        if found is None:
            rest.append(word)
            continue
        args = tuple(a.strip() for a in split_values(found.group(2)))
        dimension = Dimension(key.strip(), found.group(1), args)
        if dimension.form != "choice":
            dimension._bounds()  # checked before any run opens
        elif len(args) < 2 or not all(args):
            raise UserError(f"{key}: choice(...) needs two or more values")
        space.append(dimension)
    if not space:
        raise UserError("--search needs a searched key, e.g. plan.horizon=range(1,16)")
    return space, rest


def describe_search(
    preset: str, words: list[str], search: str, points: int, objective: str, direction: str
) -> str:
    """What `--dry-run` prints: the space, what each point runs (each config checked with
    the space's first values), how many. No store is touched."""
    from mbrl_cli.sweep.orchestrate import SweepPlan

    space, rest = split_space(words)
    plan = SweepPlan.make(preset, rest)
    lines = [f"# {search} search of {Path(preset).stem}: {points} points x "
             f"{len(plan.cells)} trials each, objective {objective} "
             f"({direction}, mean over a point's trials)"]  # fmt: skip
    lines += [f"  {d.key} = {d.form}({', '.join(d.args)})" for d in space]
    lines += [f"  each point: {c.name or '(the preset as it is)'}" for c in plan.cells]
    lines.append(f"# {plan.workers} at a time x {plan.threads} torch threads; dry run: no run")
    return "\n".join(lines)


class SearchSweep(Sweep):
    """A sweep whose points come from a sampler: Optuna's TPE or random sampling."""

    def __init__(
        self,
        preset: str,
        words: list[str],
        store: TrackingStore,
        *,
        search: str,
        trials: int,
        objective: str = "final/eval_return_mean",
        direction: str = "maximize",
        resume: str | None = None,
        study_storage: str | None = None,
        **options: Any,
    ) -> None:
        if search not in SEARCHES:
            raise UserError(f"--search {search}: known: {', '.join(SEARCHES)}")
        if direction not in ("maximize", "minimize"):
            raise UserError(f"--direction {direction}: maximize or minimize")
        try:
            import optuna  # noqa: F401
        except ImportError:
            raise UserError("--search needs optuna: pip install -e '.[search]'") from None
        self.space, grid_words = split_space(words)
        super().__init__(preset, grid_words, store, **options)
        self.words = words  # the whole command, searched keys included, as its record
        self.repeats: list[Cell] = self.cells  # each point runs once per cell of the grid
        self.cells = []
        self.search, self.points, self.objective = search, trials, objective
        self.direction, self.resume_id = direction, resume
        self.study_storage = study_storage

    # -- the study --------------------------------------------------------------------
    def _storage(self) -> str:
        if self.study_storage:
            return self.study_storage
        if self.store.uri.startswith("sqlite:///"):
            db = Path(self.store.uri.removeprefix("sqlite:///"))
            return f"sqlite:///{db.parent / 'optuna.db'}"
        return f"sqlite:///{Path('runs').resolve() / 'optuna.db'}"

    def _study(self, sweep_id: str) -> Any:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        sampler = (optuna.samplers.TPESampler(seed=self.base.seed) if self.search == "optuna"
                   else optuna.samplers.RandomSampler(seed=self.base.seed))  # fmt: skip
        Path(self._storage().removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        return optuna.create_study(study_name=f"mbrl-sweep-{sweep_id}", storage=self._storage(),
                                   sampler=sampler, direction=self.direction,
                                   load_if_exists=True)  # fmt: skip

    def _resume_parent(self) -> Any:
        """The killed search's sweep run, checked to be the same search."""
        run = self.store.get_run(self.resume_id or "")
        if run.kind != tag.SWEEP:
            raise UserError(f"--resume {self.resume_id}: not a sweep run")
        if run.tags.get(tag.SWEEP_GRID) != " ".join(self.words):
            raise UserError(f"--resume {self.resume_id}: that sweep ran other words: "
                            f"{run.tags.get(tag.SWEEP_GRID)}")  # fmt: skip
        self._open_parent({}, reopen=run.run_id)
        # the trials it had: their cells, so the summary covers the whole search
        for index, record in sorted(self._trial_runs().items()):
            values = tuple((k, record.params.get(k, "")) for k in self._cell_keys())
            while len(self.cells) <= index:
                self.cells.append(Cell(values))
            self.cells[index] = Cell(values)

    def _cell_keys(self) -> list[str]:
        return [d.key for d in self.space] + [k for k, _ in self.repeats[0].values]

    # -- running ----------------------------------------------------------------------
    def run(self) -> SweepResult:
        import optuna

        if self.resume_id:
            self._resume_parent()
        else:
            self._open_parent({"sweep.search": self.search, "sweep.objective": self.objective,
                               "sweep.direction": self.direction, "sweep.points": self.points,
                               "sweep.trials": self.points * len(self.repeats)})  # fmt: skip
        assert self.parent is not None
        study = self._study(self.parent.run_id)
        for stale in study.get_trials(states=(optuna.trial.TrialState.RUNNING,)):
            study.tell(stale.number, state=optuna.trial.TrialState.FAIL)  # killed mid-point
        done = len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))
        self._announce((self.points - done) * len(self.repeats))

        def points() -> None:
            finished = done
            while finished < self.points and len(study.trials) < 3 * self.points:
                # (a space whose points keep failing stops at 3x the points asked for)
                self._point(study)
                finished = len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))

        return self._drive("search", (self.points - done) * len(self.repeats), points)

    def _point(self, study: Any) -> None:
        """One proposed point: its trials, then its objective told to the study."""
        import optuna

        proposal = study.ask()
        values = [(d.key, d.suggest(proposal)) for d in self.space]
        first = len(self.cells)
        self.cells.extend(Cell((*values, *repeat.values)) for repeat in self.repeats)
        indices = range(first, len(self.cells))
        self._execute(self._valid_trials(indices))
        runs = self._trial_runs()
        scores = [runs[i].metrics[self.objective] for i in indices
                  if i in runs and runs[i].status == "FINISHED"
                  and self.objective in runs[i].metrics]  # fmt: skip
        if scores:
            study.tell(proposal, sum(scores) / len(scores))
        else:
            study.tell(proposal, state=optuna.trial.TrialState.FAIL)

    def _grid_text(self) -> str:
        space = " ".join(f"{d.key}={d.form}({','.join(d.args)})" for d in self.space)
        return f"{self.search} search over {space}; {super()._grid_text()}".rstrip("; ")
