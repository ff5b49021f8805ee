"""`mbrl compare`: the sweep summary for any runs, grouped by the config keys that differ."""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mbrl_cli.errors import UserError
from mbrl_cli.sweep import summary
from mbrl_cli.sweep.grid import SEED_KEY
from mbrl_cli.tracking import RunRecord, TrackingStore
from mbrl_cli.tracking import tags as tag

IGNORED_KEYS = {SEED_KEY, "description"}


def expand(store: TrackingStore, ids: list[str]) -> list[RunRecord]:
    """Each id's runs: a sweep stands for its trials, a run for itself."""
    runs: list[RunRecord] = []
    for run_id in ids:
        run = store.get_run(run_id)  # a unique prefix is enough
        if run.kind == tag.SWEEP:
            trials = store.sweep_runs(run.run_id, run.experiment_id)
            runs.extend(t for t in trials if t.run_id != run.run_id)
        else:
            runs.append(run)
    if not runs:
        raise UserError("nothing to compare: the sweeps given have no trials")
    return runs


def differing_keys(runs: list[RunRecord]) -> list[str]:
    keys = sorted({k for run in runs for k in run.params} - IGNORED_KEYS)
    return [k for k in keys if len({run.params.get(k) for run in runs}) > 1]


def differences_table(runs: list[RunRecord], keys: list[str]) -> None:
    from rich.table import Table

    from mbrl_cli.console import stderr

    if not keys:
        stderr.print("config: the runs differ in no key but the seed")
        return
    table = Table(title="config differences", title_justify="left")
    for column in ("run", "name", SEED_KEY, *keys):
        table.add_column(column)
    for run in runs:
        params = run.params
        table.add_row(run.run_id[:12], run.name, params.get(SEED_KEY, "-"),
                      *(params.get(k, "-") for k in keys))  # fmt: skip
    stderr.print(table)


@dataclass(frozen=True)
class Comparison:
    """What `mbrl compare` found: the runs, the keys they differ in, one row per cell."""

    run_ids: list[str]
    keys: list[str]
    cells: list[dict[str, Any]]
    files: list[Path]

    def as_dict(self) -> dict[str, Any]:
        return {
            "runs": self.run_ids,
            "differing_keys": self.keys,
            "cells": [{k: _finite_or_none(v) for k, v in c.items()} for c in self.cells],
            "files": [str(f) for f in self.files],
        }


def _finite_or_none(value: Any) -> Any:
    """Strict JSON has no NaN: a cell with no finished value says null."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _shared_target(runs: list[RunRecord]) -> float | None:
    """The target return every compared run had (a line on the plot), or None."""
    targets = {run.params.get("target_return") for run in runs}
    if len(targets) != 1:
        return None
    try:
        return float(targets.pop())
    except (TypeError, ValueError):  # "None": no target
        return None


def default_folder(root: Path, compared: list[str]) -> Path:
    """One folder per comparison, named from the run and sweep ids compared, so a second
    comparison does not overwrite the first: their short ids, or a digest of many."""
    ids = sorted(set(compared))
    if len(ids) <= 4:
        return root / "+".join(i[:8] for i in ids)
    digest = hashlib.sha256(",".join(ids).encode()).hexdigest()[:8]
    return root / f"{len(ids)}-runs-{digest}"


def compare_runs(
    store: TrackingStore, ids: list[str], out: Path | None, root: Path = Path("runs/compare")
) -> Comparison:
    """`out` None: a folder of its own under `root` (see `default_folder`)."""
    runs = expand(store, ids)
    keys = differing_keys(runs)
    differences_table(runs, keys)
    results = [
        summary.trial_result(
            run, {k: run.params.get(k, "-") for k in keys}, run.params.get(SEED_KEY)
        )
        for run in runs
    ]
    cells = summary.summarize(results)
    title = f"compare {len(runs)} runs"
    summary.print_table(title, cells)
    if out is None:
        out = default_folder(root, [store.get_run(i).run_id for i in ids])
    out.mkdir(parents=True, exist_ok=True)
    files = [summary.write_csv(cells, out / "compare.csv"),
             summary.plot(cells, out / "compare.png", title, _shared_target(runs))]  # fmt: skip
    return Comparison([r.run_id for r in runs], keys, summary.summary_rows(cells), files)
