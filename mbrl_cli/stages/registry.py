"""Stages registered by name; each reads its own config section through the context."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mbrl_cli.config.schema import RunConfig
    from mbrl_cli.loop.context import StageContext


@dataclass(frozen=True)
class StageDef:
    name: str
    run: Callable[[StageContext], None]
    description: str
    inputs: tuple[str, ...] = ()
    """Artifact names the stage reads (from memory in a pipeline, from a URI on its own)."""
    required_inputs: tuple[str, ...] = ()
    """Those of `inputs` it cannot run without."""
    summary_metrics: tuple[str, ...] = ()
    reads: Callable[[RunConfig], tuple[str, ...]] = lambda config: ()
    """Config sections its result depends on (with `seed`, `device`, `env`), for the cache
    key; a function, since e.g. collect reads `plan` only when it plans."""
    time_part: str = "collect"
    """Which part of a run's time budget (`time/<part>_s`) its wall time counts towards."""


STAGES: dict[str, StageDef] = {}


def register_stage(
    name: str,
    *,
    inputs: tuple[str, ...] = (),
    required_inputs: tuple[str, ...] = (),
    summary_metrics: tuple[str, ...] = (),
    reads: tuple[str, ...] | Callable[[RunConfig], tuple[str, ...]] = (),
    time_part: str,
) -> Callable[[Callable[[StageContext], None]], Callable[[StageContext], None]]:
    def decorate(run: Callable[[StageContext], None]) -> Callable[[StageContext], None]:
        doc = (run.__doc__ or "").strip().splitlines()
        sections = reads if callable(reads) else lambda config, fixed=tuple(reads): fixed
        STAGES[name] = StageDef(name, run, doc[0] if doc else name, inputs, required_inputs,
                                summary_metrics, sections, time_part)  # fmt: skip
        return run

    return decorate
