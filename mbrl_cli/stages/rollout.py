"""The one env loop every acting method runs through: collection and evaluation alike."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mbrl_cli.data import Episodes
from mbrl_cli.envs import MbrlEnv
from mbrl_cli.policies import Policy

SEED_RANGE = 2**31 - 1


@dataclass
class EpisodeResult:
    episode: dict[str, np.ndarray]
    env_steps: int
    frames: list[np.ndarray] = field(default_factory=list)

    @property
    def total_reward(self) -> float:
        return float(self.episode["rewards"].sum())

    @property
    def success(self) -> float | None:
        return float(self.episode["successes"][-1]) if "successes" in self.episode else None


def run_episode(
    env: MbrlEnv,
    policy: Policy,
    *,
    seed: int,
    explore: bool,
    max_env_steps: int | None = None,
    record_frames: bool = False,
    on_step: Callable[[int], None] | None = None,
) -> EpisodeResult:
    """Runs until the episode ends or `max_env_steps` raw steps are spent (then truncated)."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    per_obs: dict[str, list[np.ndarray]] = {"observations": [obs], "states": [info["state"]]}
    if "goal" in info:
        per_obs.update(goals=[info["goal"]], achieved=[info["achieved"]])
    actions, rewards, terminated, truncated, successes = [], [], [], [], []
    frames = [env.render_frame()] if record_frames else []
    env_steps = 0
    while True:
        action = policy.act(obs, info, explore=explore)
        obs, reward, term, trunc, info = env.step(action)
        env_steps += info["env_steps"]
        if max_env_steps is not None and env_steps >= max_env_steps:
            trunc = True
        actions.append(np.asarray(action, dtype=np.float32))
        rewards.append(reward)
        terminated.append(term)
        truncated.append(trunc)
        per_obs["observations"].append(obs)
        per_obs["states"].append(info["state"])
        if "goal" in info:
            per_obs["goals"].append(info["goal"])
            per_obs["achieved"].append(info["achieved"])
            successes.append(info["success"])
        if record_frames:
            frames.append(env.render_frame())
        if on_step is not None:
            on_step(info["env_steps"])
        if term or trunc:
            break
    episode = {key: np.stack(values) for key, values in per_obs.items()}
    if obs.dtype != np.uint8:  # state tasks: the observation is the state, stored once
        del episode["states"]
    episode.update(
        actions=np.stack(actions),
        rewards=np.asarray(rewards, dtype=np.float32),
        terminated=np.asarray(terminated, dtype=bool),
        truncated=np.asarray(truncated, dtype=bool),
    )
    if successes:
        episode["successes"] = np.asarray(successes, dtype=np.float32)
    return EpisodeResult(episode, env_steps, frames)


def collect_steps(
    env: MbrlEnv,
    policy: Policy,
    env_steps: int,
    rng: np.random.Generator,
    *,
    explore: bool = True,
    on_step: Callable[[int], None] | None = None,
) -> tuple[Episodes, int]:
    """Whole episodes until `env_steps` raw steps are spent; the last one may be cut."""
    episodes, spent = Episodes(), 0
    while spent < env_steps:
        result = run_episode(
            env,
            policy,
            seed=int(rng.integers(SEED_RANGE)),
            explore=explore,
            max_env_steps=env_steps - spent,
            on_step=on_step,
        )
        episodes.add(result.episode)
        spent += result.env_steps
    return episodes, spent
