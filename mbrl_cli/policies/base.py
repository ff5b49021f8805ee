"""The one interface every acting method offers to the env loop."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    """Maps an observation to an action in [-1, 1]; `reset` starts a new episode."""

    def reset(self) -> None: ...

    def act(self, obs: np.ndarray, info: dict[str, Any], *, explore: bool) -> np.ndarray: ...


class BatchPolicy(Policy, Protocol):
    """A policy that acts for several episodes side by side, in one batched call per step:
    observations [B, ...] -> actions [B, A]. `reset` starts a new set of episodes."""

    def act_batch(self, obs: np.ndarray, *, explore: bool) -> np.ndarray: ...

    def keep(self, rows: np.ndarray) -> None:
        """Carry on with these rows only: the other episodes ended."""
