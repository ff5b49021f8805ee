"""Everything a person reads goes to stderr through rich; stdout is for scripts."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

stderr = Console(stderr=True)


@contextmanager
def progress_bar(label: str, total: int) -> Iterator[Callable[[int], None]]:
    """Yields `advance(n)`; the bar is drawn only on a terminal."""
    progress = Progress(
        TextColumn(f"[bold]{label}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
        disable=not stderr.is_terminal,
    )
    with progress:
        task = progress.add_task(label, total=total)
        yield lambda n=1: progress.advance(task, n)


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
