"""The one interface every acting method offers to the env loop."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    """Maps an observation to an action in [-1, 1]; `reset` starts a new episode."""

    def reset(self) -> None: ...

    def act(self, obs: np.ndarray, info: dict[str, Any], *, explore: bool) -> np.ndarray: ...
