"""The training env's episode that a loop pass left running, as the loop state keeps it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class OpenEpisode:
    """An episode a loop pass left running when its step budget ran out: the next pass goes
    on with it, so the later steps of episodes longer than a pass reach the data (else
    every pass would start afresh, and a 1,000-step task would only ever show its first
    `collect.steps`). `seed` and `actions` rebuild the env where it stood (a reset with that
    seed, then the same actions) after a resume in a fresh process; `obs` and `info` are the
    live env's, None until then. `reward` sums the rewards of the steps already stored, so
    the episode's return is whole when it ends (a rebuild sums them again)."""

    seed: int
    actions: list[np.ndarray] = field(default_factory=list)
    obs: np.ndarray | None = None
    info: dict | None = None
    reward: float = 0.0

    def to_json(self) -> dict:
        return {"seed": self.seed, "actions": [a.tolist() for a in self.actions]}

    @classmethod
    def from_json(cls, saved: dict) -> OpenEpisode:
        return cls(int(saved["seed"]), [np.asarray(a) for a in saved["actions"]])
