"""Uniform random actions: the seed-data policy and the baseline to beat."""

from __future__ import annotations

from typing import Any

import numpy as np


class RandomPolicy:
    def __init__(self, action_dim: int, rng: np.random.Generator) -> None:
        self.action_dim = action_dim
        self.rng = rng

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any], *, explore: bool) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=self.action_dim).astype(np.float32)

    def act_batch(self, obs: np.ndarray, *, explore: bool) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(len(obs), self.action_dim)).astype(np.float32)

    def keep(self, rows: np.ndarray) -> None:
        pass
