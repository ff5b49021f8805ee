"""Where a run's wall time went: collection (acting and planning in the env), model
fitting, actor training, evaluation, dreams, checkpoints and MLflow calls. Each stage's
seconds are its wall time less the MLflow calls made inside it, so the parts add up to
the wall time (what is left, opening envs and runs, is small)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from mbrl_cli.tracking import TrackingStore

PARTS = ("collect", "fit", "actor", "evaluate", "dream", "checkpoint", "tracking")


class TimeBudget:
    def __init__(self, store: TrackingStore) -> None:
        self.store = store
        self.started = time.perf_counter()
        self._tracking_at_start = store.tracking_seconds
        self.seconds = dict.fromkeys(PARTS, 0.0)

    @contextmanager
    def spend(self, part: str) -> Iterator[None]:
        started, tracking = time.perf_counter(), self.store.tracking_seconds
        try:
            yield
        finally:
            inside = self.store.tracking_seconds - tracking
            self.seconds[part] += time.perf_counter() - started - inside

    def metrics(self, real_steps: int) -> dict[str, float]:
        """`time/<part>_s`, `time/wall_s` and `time/real_steps_per_s`, as of now."""
        wall = time.perf_counter() - self.started
        in_mlflow = self.store.tracking_seconds - self._tracking_at_start
        spent = dict(self.seconds, tracking=self.seconds["tracking"] + in_mlflow)
        return {
            **{f"time/{part}_s": seconds for part, seconds in spent.items()},
            "time/wall_s": wall,
            "time/real_steps_per_s": real_steps / max(wall, 1e-9),
        }


def share_line(metrics: dict[str, float]) -> str:
    """'61 s: collect 31% · fit 44% · ...' for the end-of-run summary (parts above 0.5%)."""
    wall = metrics["time/wall_s"]
    shares = [(part, metrics[f"time/{part}_s"] / max(wall, 1e-9)) for part in PARTS]
    shown = " · ".join(f"{part} {share:.0%}" for part, share in shares if share >= 0.005)
    return f"time {wall:.1f} s: {shown or 'nothing measured'}"
