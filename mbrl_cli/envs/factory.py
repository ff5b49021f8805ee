"""Builds every task behind one small interface, so stages never touch gymnasium.

Actions are always in [-1, 1] (rescaled to the task's bounds here), observations are a
float32 state vector or a uint8 HxWx3 frame, and `info` carries the low-dimensional
`state`, the `goal` and `success` where the task has them, and `env_steps`: the raw
simulator steps an action took (action repeat included), which is what budgets count.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mbrl_cli.config.schema import EnvConfig
from mbrl_cli.envs.gl import INSTALL_HINT, configure_default_backend
from mbrl_cli.errors import UserError

configure_default_backend()


@dataclass(frozen=True)
class EnvSpec:
    """Shapes and facts derived from the task: the config never carries them."""

    env_id: str
    obs_kind: str
    obs_shape: tuple[int, ...]
    obs_dtype: str
    action_dim: int
    state_dim: int
    goal_dim: int
    action_repeat: int
    max_episode_steps: int

    @property
    def is_goal_task(self) -> bool:
        return self.goal_dim > 0

    @property
    def is_pixels(self) -> bool:
        return self.obs_kind == "pixels"


def _gym_make(cfg: EnvConfig, render_mode: str | None, size: int | None) -> Any:
    import gymnasium as gym

    if cfg.id not in gym.registry:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
    if cfg.id not in gym.registry:
        raise UserError(f"env.id: unknown environment '{cfg.id}'")
    kwargs: dict[str, Any] = {}
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if size is not None:
        kwargs.update(width=size, height=size)
    try:
        return gym.make(cfg.id, **kwargs)
    except TypeError as exc:
        if size is not None:
            raise UserError(
                f"env.obs=pixels needs a MuJoCo task; '{cfg.id}' cannot render {size}x{size} "
                f"frames ({exc})"
            ) from None
        raise
    except gym.error.Error as exc:
        raise UserError(f"env.id: cannot make '{cfg.id}': {exc}") from None


class MbrlEnv:
    """One episode-based task: reset(seed) -> (obs, info); step(action) -> 5-tuple."""

    def __init__(self, cfg: EnvConfig, *, render_video: bool = False) -> None:
        self.cfg = cfg
        pixels = cfg.obs == "pixels"
        if cfg.frame_stack > 1 and not pixels:
            raise UserError(
                f"env.frame_stack={cfg.frame_stack} stacks camera frames; it needs env.obs=pixels"
            )
        wants_frames = pixels or render_video
        size = cfg.image_size if pixels else None
        self._env = _gym_make(cfg, "rgb_array" if wants_frames else None, size)
        space = self._env.observation_space
        self._goal_keys = hasattr(space, "spaces") and "desired_goal" in space.spaces
        self._low = np.asarray(self._env.action_space.low, dtype=np.float64)
        self._high = np.asarray(self._env.action_space.high, dtype=np.float64)
        self._pixels = pixels
        self._render_video = render_video
        self._stack: list[np.ndarray] = []

    # -- observations -------------------------------------------------------------
    def _state_and_goal(self, raw_obs: Any) -> tuple[np.ndarray, np.ndarray | None]:
        if self._goal_keys:
            goal = np.asarray(raw_obs["desired_goal"], dtype=np.float32)
            state = np.concatenate([np.asarray(raw_obs["observation"], np.float32), goal])
            return state, goal
        return np.asarray(raw_obs, dtype=np.float32).reshape(-1), None

    def _frame(self) -> np.ndarray:
        try:
            frame = self._env.render()
        except Exception as exc:  # mujoco raises several kinds when no GL context exists
            raise UserError(f"{INSTALL_HINT} ({type(exc).__name__}: {exc})") from None
        if frame is None:
            raise UserError(f"{self.cfg.id} rendered no frame. {INSTALL_HINT}")
        return np.ascontiguousarray(frame, dtype=np.uint8)

    def _observe(self, raw_obs: Any, info: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        state, goal = self._state_and_goal(raw_obs)
        out: dict[str, Any] = {"state": state}
        if goal is not None:
            out["goal"] = goal
            out["achieved"] = np.asarray(raw_obs["achieved_goal"], dtype=np.float32)
            out["success"] = float(info.get("is_success", 0.0))
        if not self._pixels:
            return state, out
        frame = self._frame()
        if self.cfg.frame_stack == 1:
            return frame, out
        self._stack = (self._stack or [frame] * self.cfg.frame_stack)[1:] + [frame]
        return np.concatenate(self._stack, axis=-1), out

    # -- the episode API ------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        raw_obs, info = self._env.reset(seed=seed)
        self._stack = []
        return self._observe(raw_obs, info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One agent action: `action_repeat` raw steps, rewards summed."""
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        scaled = self._low + (action + 1.0) * 0.5 * (self._high - self._low)
        total_reward, steps = 0.0, 0
        terminated = truncated = False
        raw_obs, info = None, {}
        for _ in range(self.cfg.action_repeat):
            raw_obs, reward, terminated, truncated, info = self._env.step(scaled)
            total_reward += float(reward)
            steps += 1
            if terminated or truncated:
                break
        obs, out = self._observe(raw_obs, info)
        out["env_steps"] = steps
        return obs, total_reward, bool(terminated), bool(truncated), out

    def goal_reward(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The task's own reward for reaching `goal` when at `achieved` ([..., G] each,
        broadcast): what goal relabeling needs to score goals the episode never had."""
        if not self._goal_keys:
            raise ValueError(f"{self.cfg.id} has no goals")
        achieved, goal = np.broadcast_arrays(
            np.asarray(achieved, np.float64), np.asarray(goal, np.float64)
        )
        reward = self._env.unwrapped.compute_reward(achieved, goal, None)
        return np.asarray(reward, dtype=np.float32)

    def render_frame(self) -> np.ndarray:
        """A frame for videos (the observation itself for pixel tasks)."""
        return self._frame()

    def describe(self) -> EnvSpec:
        obs, info = self.reset(seed=0)
        raw_limit = self._env.spec.max_episode_steps if self._env.spec else None
        raw_limit = raw_limit or 1000
        return EnvSpec(
            env_id=self.cfg.id,
            obs_kind=self.cfg.obs,
            obs_shape=tuple(obs.shape),
            obs_dtype=str(obs.dtype),
            action_dim=int(self._low.shape[0]),
            state_dim=int(info["state"].shape[0]),
            goal_dim=int(info["goal"].shape[0]) if "goal" in info else 0,
            action_repeat=self.cfg.action_repeat,
            max_episode_steps=math.ceil(raw_limit / self.cfg.action_repeat),
        )

    def close(self) -> None:
        self._env.close()

    def __enter__(self) -> MbrlEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_env(cfg: EnvConfig, *, render_video: bool = False) -> MbrlEnv:
    return MbrlEnv(cfg, render_video=render_video)


@functools.lru_cache(maxsize=4)
def goal_reward_function(cfg: EnvConfig) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """`MbrlEnv.goal_reward` of one task, its env built once per process (fits call it often)."""
    return make_env(cfg).goal_reward


def describe_env(cfg: EnvConfig) -> EnvSpec:
    """Shapes of the task, found by building it once: also the check that `env.id` exists."""
    with make_env(cfg) as env:
        return env.describe()


EFFECTOR_TASKS = ("Reacher", "Fetch")


def has_effector_positions(env_id: str) -> bool:
    """Whether `effector_positions` knows where this task's effector and goal are."""
    return env_id.startswith(EFFECTOR_TASKS)


def effector_positions(env_id: str, states: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Where the robot's effector is and where its goal is, from low-dimensional states
    [T, S] -> (positions [T, 2], goal [2]) in the task's x-y plane; None for other tasks."""
    if env_id.startswith("Reacher"):
        # obs: cos q (2), sin q (2), target xy (2), qvel (2), fingertip - target (2)
        return states[:, 8:10] + states[:, 4:6], states[0, 4:6]
    if env_id.startswith("Fetch"):
        # flattened obs: grip position first, desired goal appended last
        return states[:, 0:2], states[0, -3:-1]
    return None
