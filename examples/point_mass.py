"""A task of one's own, in pure Python: push a point mass to a target on a plane.

    mbrl run pets env.id=examples.point_mass:PointMassEnv
    mbrl run pets env.id=examples.point_mass:PointMass-v0 env.kwargs.friction=0.5

Any gymnasium Env works the same way: a `Box` action space (mbrl rescales its [-1, 1]
actions to the bounds), a `Box` (or dict of boxes) observation space, `reset(seed=...)`
that makes episodes repeatable, and a time limit (one registered with the task, or
`env.max_episode_steps`; 1,000 steps if neither). For `env.obs=pixels` the task also
takes `render_mode="rgb_array"`, `width` and `height`, and `render()` returns the frame.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

DT = 0.1


class PointMassEnv(gym.Env):
    """State: position (2), velocity (2), target (2). Reward: minus the distance to the
    target, so a return near 0 means it got there fast and stayed. Forces are in [-1, 1]²."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        friction: float = 0.2,
        episode_steps: int = 100,
        render_mode: str | None = None,
        width: int = 64,
        height: int = 64,
    ) -> None:
        self.friction = friction
        self.episode_steps = episode_steps
        self.render_mode = render_mode
        self.width, self.height = width, height
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self._position = np.zeros(2)
        self._velocity = np.zeros(2)
        self._target = np.zeros(2)
        self._steps = 0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._position, self._velocity, self._target]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._position = self.np_random.uniform(-1.0, 1.0, size=2)
        self._velocity = np.zeros(2)
        self._target = self.np_random.uniform(-1.0, 1.0, size=2)
        self._steps = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        force = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._velocity = (1.0 - self.friction * DT) * self._velocity + DT * force
        self._position = np.clip(self._position + DT * self._velocity, -2.0, 2.0)
        self._steps += 1
        reward = -float(np.linalg.norm(self._position - self._target))
        truncated = self._steps >= self.episode_steps
        return self._obs(), reward, False, truncated, {}

    def render(self) -> np.ndarray:
        """The plane seen from above: the mass white, the target red, on a dark floor."""
        frame = np.full((self.height, self.width, 3), 30, dtype=np.uint8)
        for point, color, radius in ((self._target, (220, 40, 40), 3),
                                     (self._position, (240, 240, 240), 2)):  # fmt: skip
            col = int((point[0] + 2.0) / 4.0 * (self.width - 1))
            row = int((2.0 - point[1]) / 4.0 * (self.height - 1))
            frame[max(row - radius, 0) : row + radius + 1,
                  max(col - radius, 0) : col + radius + 1] = color  # fmt: skip
        return frame


# gymnasium's import form: `env.id=examples.point_mass:PointMass-v0` imports this module,
# which registers the id with its time limit.
if "PointMass-v0" not in gym.registry:
    gym.register(id="PointMass-v0", entry_point=PointMassEnv, max_episode_steps=100)
