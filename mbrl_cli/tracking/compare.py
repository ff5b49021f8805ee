"""Comparing logged runs: what `reproduce` checks and what `compare` shows.

Wall-clock figures (`*_per_s`, `*_seconds`, `ms_per_*`, the `time/` budget) and MLflow's
system metrics (`system/`) measure the machine, not the run, and never take part in an
equality check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mbrl_cli.tracking.store import TrackingStore

TIMING_MARKERS = ("_per_s", "_seconds", "ms_per_", "time/", "system/")
PIPELINE = "pipeline"


def is_timing_metric(key: str) -> bool:
    return any(marker in key for marker in TIMING_MARKERS)


def run_tree_metrics(store: TrackingStore, run_id: str) -> dict[str, dict[str, list[float]]]:
    """Every metric's full history, for the run and each of its stage runs (by stage)."""
    tree = {PIPELINE: _histories(store, run_id)}
    for child in store.child_runs(run_id):
        if child.stage:
            tree[child.stage] = _histories(store, child.run_id)
    return tree


def _histories(store: TrackingStore, run_id: str) -> dict[str, list[float]]:
    run = store.get_run(run_id)
    return {
        key: [point.value for point in store.metric_history(run_id, key)]
        for key in sorted(run.metrics)
        if not is_timing_metric(key)
    }


@dataclass(frozen=True)
class Difference:
    where: str
    key: str
    original: str
    new: str


def _same(a: list[float], b: list[float]) -> bool:
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y))
                                    for x, y in zip(a, b, strict=True))  # fmt: skip


def _describe(values: list[float] | None) -> str:
    if values is None:
        return "absent"
    last = f"{values[-1]:.6g}" if values else "-"
    return f"{len(values)} values, last {last}"


def metric_differences(
    original: dict[str, dict[str, list[float]]], new: dict[str, dict[str, list[float]]]
) -> list[Difference]:
    """Every (run, metric) whose history is not bitwise equal in the two trees."""
    found = []
    for where in sorted(set(original) | set(new)):
        a, b = original.get(where, {}), new.get(where, {})
        for key in sorted(set(a) | set(b)):
            if key in a and key in b and _same(a[key], b[key]):
                continue
            found.append(Difference(where, key, _describe(a.get(key)), _describe(b.get(key))))
    return found
