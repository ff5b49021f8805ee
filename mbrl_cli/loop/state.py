"""All loop state of a pipeline in one place, so a checkpoint can capture it at once."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mbrl_cli.data import OpenEpisode


@dataclass
class Evaluation:
    env_steps: int
    return_mean: float
    success_rate: float | None = None


@dataclass
class LoopState:
    """Counters, the shared RNG, the in-memory artifacts (replay data, models, actors),
    which stage produced each and its cache identity, and the evaluation history the
    parent run summarizes."""

    seed: int
    rng: np.random.Generator
    env_steps: int = 0
    iteration: int = 0
    artifacts: dict[str, Any] = field(default_factory=dict)
    producers: dict[str, str] = field(default_factory=dict)
    artifact_keys: dict[str, str | None] = field(default_factory=dict)
    """Identity of each artifact for the stage cache; None when no key can vouch for it."""
    evaluations: list[Evaluation] = field(default_factory=list)
    pending_evaluations: list[int] = field(default_factory=list)
    """Real-step counts of evaluations running in the background on the current artifacts."""
    versions: dict[str, int] = field(default_factory=dict)
    """How many times each artifact was produced: which model a background job has."""
    open_episode: OpenEpisode | None = None
    """The training env's episode that the last collection left running (next pass's)."""

    @classmethod
    def fresh(cls, seed: int) -> LoopState:
        return cls(seed=seed, rng=np.random.default_rng(seed))

    def produce(self, name: str, value: Any, stage: str) -> None:
        self.artifacts[name] = value
        self.producers[name] = stage
        self.versions[name] = self.versions.get(name, 0) + 1

    def add_evaluation(self, evaluation: Evaluation) -> None:
        """In real-step order: a background evaluation may come back after a later one ran."""
        self.evaluations.append(evaluation)
        self.evaluations.sort(key=lambda e: e.env_steps)

    @property
    def last_evaluation(self) -> Evaluation | None:
        return self.evaluations[-1] if self.evaluations else None
