"""Per-cell summaries of finished trials: mean and a bootstrap 95% interval over seeds.

Shared by `mbrl sweep` (at its end, logged on the parent run) and `mbrl compare`.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_cli.tracking import RunRecord
from mbrl_cli.tracking import tags as tag

RETURN = "final/eval_return_mean"
STEPS = "real_steps_to_target"
BOOTSTRAP_SAMPLES = 10_000


@dataclass(frozen=True)
class TrialResult:
    """One trial as the summary sees it: its grid cell, status and two headline figures."""

    run_id: str
    group: dict[str, str]
    seed: str | None
    status: str
    final_return: float | None = None
    steps_to_target: float | None = None
    target_set: bool = False


@dataclass(frozen=True)
class Interval:
    mean: float
    low: float
    high: float
    n: int

    def text(self, digits: int = 4) -> str:
        if self.n == 0:
            return "-"
        if self.n == 1:
            return f"{self.mean:.{digits}g}"
        return f"{self.mean:.{digits}g} [{self.low:.{digits}g}, {self.high:.{digits}g}]"


@dataclass
class CellSummary:
    group: dict[str, str]
    trials: list[TrialResult] = field(default_factory=list)

    @property
    def finished(self) -> list[TrialResult]:
        return [t for t in self.trials if t.status == "FINISHED"]

    @property
    def failed(self) -> int:
        return sum(t.status == "FAILED" for t in self.trials)

    @property
    def killed(self) -> int:
        return sum(t.status == "KILLED" for t in self.trials)

    @property
    def final_return(self) -> Interval:
        return bootstrap([t.final_return for t in self.finished if t.final_return is not None])

    @property
    def steps_to_target(self) -> Interval:
        return bootstrap(
            [t.steps_to_target for t in self.finished if t.steps_to_target is not None]
        )

    @property
    def reached(self) -> str:
        with_target = [t for t in self.finished if t.target_set]
        if not with_target:
            return "-"
        return f"{sum(t.steps_to_target is not None for t in with_target)}/{len(with_target)}"


def bootstrap(values: list[float], seed: int = 0) -> Interval:
    """Mean and the 2.5-97.5 percentile of resampled means (seeded: summaries repeat)."""
    if not values:
        return Interval(math.nan, math.nan, math.nan, 0)
    data = np.asarray(values, dtype=float)
    if len(data) == 1:
        return Interval(float(data[0]), float(data[0]), float(data[0]), 1)
    rng = np.random.default_rng(seed)
    means = data[rng.integers(len(data), size=(BOOTSTRAP_SAMPLES, len(data)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return Interval(float(data.mean()), float(low), float(high), len(data))


def trial_result(run: RunRecord, group: dict[str, str], seed: str | None) -> TrialResult:
    return TrialResult(
        run_id=run.run_id,
        group=group,
        seed=seed,
        status=run.status,
        final_return=run.metrics.get(RETURN),
        steps_to_target=run.metrics.get(STEPS),
        target_set=tag.TARGET_REACHED in run.tags,
    )


def summarize(trials: list[TrialResult]) -> list[CellSummary]:
    """Cells in the order their first trial appears."""
    by_group: dict[str, CellSummary] = {}
    for trial in trials:
        label = json.dumps(trial.group, sort_keys=True)
        by_group.setdefault(label, CellSummary(trial.group)).trials.append(trial)
    return list(by_group.values())


def _cell_text(group: dict[str, str]) -> str:
    return "  ".join(f"{k}={v}" for k, v in group.items()) or "(all)"


def summary_rows(cells: list[CellSummary]) -> list[dict[str, Any]]:
    rows = []
    for cell in cells:
        ret, steps = cell.final_return, cell.steps_to_target
        rows.append(
            {
                **cell.group,
                "trials": len(cell.trials),
                "finished": len(cell.finished),
                "failed": cell.failed,
                "killed": cell.killed,
                f"{RETURN}_mean": ret.mean,
                f"{RETURN}_ci_low": ret.low,
                f"{RETURN}_ci_high": ret.high,
                f"{STEPS}_mean": steps.mean,
                f"{STEPS}_ci_low": steps.low,
                f"{STEPS}_ci_high": steps.high,
                "reached_target": cell.reached,
            }
        )
    return rows


def write_csv(cells: list[CellSummary], path: Path) -> Path:
    rows = summary_rows(cells)
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return path


def print_table(title: str, cells: list[CellSummary]) -> None:
    from rich.table import Table

    from mbrl_cli.console import stderr

    table = Table(title=title, title_justify="left")
    for column in ("cell", "trials", "final return (95% CI)", "steps to target (95% CI)",
                   "reached", "failed"):  # fmt: skip
        table.add_column(column)
    for cell in cells:
        table.add_row(_cell_text(cell.group), f"{len(cell.finished)}/{len(cell.trials)}",
                      cell.final_return.text(), cell.steps_to_target.text(), cell.reached,
                      str(cell.failed + cell.killed))  # fmt: skip
    stderr.print(table)


def _numeric(values: list[str]) -> bool:
    try:
        [float(v) for v in values]
    except ValueError:
        return False
    return True


def plot(cells: list[CellSummary], path: Path, title: str, target: float | None = None) -> Path:
    """Return against the first numeric swept key, one line per setting of the others
    (e.g. value on / off); a bar per cell when no key is numeric. Seeds are dots."""
    from mbrl_cli.plots import Point, sweep_plot

    keys = list(cells[0].group) if cells else []
    x_key = next((k for k in keys if _numeric([c.group.get(k, "") for c in cells])), None)
    lines: dict[str, list[Point]] = defaultdict(list)
    for cell in cells:
        others = {k: v for k, v in cell.group.items() if k != x_key}
        x = float(cell.group[x_key]) if x_key else _cell_text(cell.group)
        ret = cell.final_return
        seeds = [t.final_return for t in cell.finished if t.final_return is not None]
        lines[_cell_text(others) if x_key else RETURN].append(
            (x, ret.mean, ret.low, ret.high, seeds)
        )
    return sweep_plot(dict(lines), x_key, RETURN, path, title, target)
