"""Known systems for tests: data whose true dynamics we can write down."""

from __future__ import annotations

import numpy as np
import torch

from mbrl_cli.data import Episodes
from mbrl_cli.envs import EnvSpec
from mbrl_cli.models.interface import WorldModel

A = np.array([[1.0, 0.1], [-0.1, 0.95]])
B = np.array([[0.0], [0.1]])


def linear_spec(horizon: int = 50) -> EnvSpec:
    return EnvSpec("linear", "state", (2,), "float32", 1, 2, 0, 1, horizon)


def linear_episodes(count: int, steps: int, seed: int = 0) -> Episodes:
    """x' = A x + B u, reward -|x|^2, random actions in [-1, 1]."""
    rng = np.random.default_rng(seed)
    episodes = Episodes()
    for _ in range(count):
        x = rng.uniform(-1, 1, size=2)
        xs, us, rs = [x], [], []
        for _ in range(steps):
            u = rng.uniform(-1, 1, size=1)
            rs.append(-float(x @ x))
            x = A @ x + B @ u
            xs.append(x)
            us.append(u)
        episodes.add(
            {
                "observations": np.array(xs, dtype=np.float32),
                "actions": np.array(us, dtype=np.float32),
                "rewards": np.array(rs, dtype=np.float32),
                "terminated": np.zeros(steps, dtype=bool),
                "truncated": np.eye(1, steps, steps - 1, dtype=bool)[0],
            }
        )
    return episodes


class KnownModel(WorldModel):
    """A world model we wrote down: x' = x + step * u, reward and value given as functions.
    The latent is the state itself."""

    kind = "known"

    def __init__(self, dim: int, reward_fn, value_fn=None, step: float = 0.5, q_fn=None) -> None:
        super().__init__()
        self.latent_dim = self.action_dim = dim
        self.step = step
        self.reward_fn = reward_fn
        self.value_fn = value_fn
        self.q_fn = q_fn
        self.has_value = value_fn is not None
        self.has_action_value = q_fn is not None
        self._anchor = torch.nn.Parameter(torch.zeros(()))  # gives the model a device

    def initial_latent(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.float()

    def imagine_step(self, latent, action):
        nxt = latent + self.step * action
        return nxt, self.reward_fn(nxt, action)

    def value(self, latent):
        return self.value_fn(latent)

    def action_value(self, latent, action):
        return self.q_fn(latent, action)

    def loss(self, batch):
        return self._anchor * 0.0, {}


def walled_spec() -> EnvSpec:
    return EnvSpec("walled", "state", (1,), "float32", 1, 1, 0, 1, 100)


def walled_episodes(count: int, seed: int = 0, steps: int = 100) -> Episodes:
    """x' = x + 0.3 u from |x| < 0.5; the episode ends (reward 0) once |x| > 1, else
    reward 1: InvertedPendulum's shape on one number."""
    rng = np.random.default_rng(seed)
    episodes = Episodes()
    for _ in range(count):
        x = rng.uniform(-0.5, 0.5, size=1)
        xs, us, rs, ends = [x], [], [], []
        for _ in range(steps):
            u = rng.uniform(-1, 1, size=1)
            x = x + 0.3 * u
            ended = bool(abs(x[0]) > 1.0)
            xs.append(x)
            us.append(u)
            rs.append(0.0 if ended else 1.0)
            ends.append(ended)
            if ended:
                break
        n = len(us)
        episodes.add(
            {
                "observations": np.array(xs, dtype=np.float32),
                "actions": np.array(us, dtype=np.float32),
                "rewards": np.array(rs, dtype=np.float32),
                "terminated": np.array(ends, dtype=bool),
                "truncated": np.eye(1, n, n - 1, dtype=bool)[0] & ~np.array(ends, dtype=bool),
            }
        )
    return episodes
