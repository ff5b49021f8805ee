"""Everything a person reads goes to stderr through rich; stdout is for scripts."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

stderr = Console(stderr=True, emoji=False)  # ":x" in an env id or path is text


class _Rate(ProgressColumn):
    """Items per second, once there is a rate to show."""

    def __init__(self, unit: str) -> None:
        super().__init__()
        self.unit = unit

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:.1f} {self.unit}/s" if speed else f"- {self.unit}/s", style="dim")


class Bar:
    """What a loop reports its progress through: `advance(n)`, or `set(done, total)` when
    the total only becomes known on the way (an early-stopping fit)."""

    def __init__(self, progress: Progress, task: TaskID) -> None:
        self._progress, self._task = progress, task

    def advance(self, n: int = 1) -> None:
        self._progress.advance(self._task, n)

    def set(self, done: int, total: int) -> None:
        self._progress.update(self._task, completed=done, total=total)


@contextmanager
def progress_bar(label: str, total: int, unit: str = "", status: str = "") -> Iterator[Bar]:
    """A bar with its rate and ETA after `status` (the pipeline's pass), on a terminal
    only: logs and pipes get nothing."""
    progress = Progress(
        TextColumn(f"[dim]{escape(status)}[/]" if status else ""),
        TextColumn(f"[bold]{escape(label)}"),
        BarColumn(),
        MofNCompleteColumn(),
        _Rate(unit or "items"),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
        disable=not stderr.is_terminal,
    )
    with progress:
        yield Bar(progress, progress.add_task(label, total=total))


def summary_table(title: str, rows: list[tuple[str, str, dict[str, float]]]) -> None:
    """One row per run: its name, id and its headline metrics."""
    table = Table(title=title, title_justify="left")
    table.add_column("run")
    table.add_column("id", style="dim")
    table.add_column("metrics")
    for name, run_id, metrics in rows:
        shown = "  ".join(f"{k}={v:.4g}" for k, v in metrics.items())
        table.add_row(name, run_id, shown)
    stderr.print(table)


def differences_table(original: str, new: str, differences: list) -> None:
    """What `reproduce` found: a line saying all is identical, or one row per difference."""
    if not differences:
        stderr.print(
            f"identical: every metric of {new[:12]} equals {original[:12]}'s (timings aside)"
        )
        return
    table = Table(title=f"{len(differences)} metrics differ", title_justify="left")
    for column in ("run", "metric", original[:12], new[:12]):
        table.add_column(column)
    for d in differences:
        table.add_row(d.where, d.key, d.original, d.new)
    stderr.print(table)


def checks_table(rows: list[tuple[str, bool, str, str, bool]]) -> None:
    """`mbrl doctor`: one row per check (ok, a warning or FAIL), with what to do."""
    table = Table(title="mbrl doctor", title_justify="left")
    for column in ("check", "result", "detail", "fix"):
        table.add_column(column, overflow="fold")
    for name, ok, detail, fix, warning in rows:
        result = "[yellow]note[/]" if warning else "[green]ok[/]" if ok else "[bold red]FAIL[/]"
        table.add_row(name, result, detail, fix if warning or not ok else "")
    stderr.print(table)
