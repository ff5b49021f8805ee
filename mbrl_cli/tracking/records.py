"""What the store hands back: small records of our own, so that no caller sees MLflow's
`Run` objects (`.info`, `.data`) or its filter syntax."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from mbrl_cli.tracking import tags as tag


@dataclass(frozen=True)
class RunRecord:
    run_id: str
    name: str
    status: str
    experiment_id: str
    params: Mapping[str, str] = field(default_factory=dict)
    metrics: Mapping[str, float] = field(default_factory=dict)  # the last value of each
    tags: Mapping[str, str] = field(default_factory=dict)
    start_time: int = 0  # ms since the epoch

    @property
    def parent_id(self) -> str | None:
        return self.tags.get(tag.PARENT)

    @property
    def kind(self) -> str | None:
        """pipeline, stage or sweep (None for runs mbrl did not make)."""
        return self.tags.get(tag.KIND)

    @property
    def stage(self) -> str | None:
        return self.tags.get(tag.STAGE)

    @property
    def inputs(self) -> dict[str, str]:
        """Artifact name -> the URI the run was given for it."""
        return {k.removeprefix(tag.INPUT_PREFIX): v for k, v in self.tags.items()
                if k.startswith(tag.INPUT_PREFIX)}  # fmt: skip


@dataclass(frozen=True)
class MetricPoint:
    step: int
    value: float
    timestamp: int


def run_record(run) -> RunRecord:
    """From an MLflow `Run` (only the store calls this)."""
    info, data = run.info, run.data
    return RunRecord(
        run_id=info.run_id,
        name=info.run_name or "",
        status=info.status,
        experiment_id=info.experiment_id,
        params=dict(data.params),
        metrics=dict(data.metrics),
        tags=dict(data.tags),
        start_time=int(info.start_time or 0),
    )
