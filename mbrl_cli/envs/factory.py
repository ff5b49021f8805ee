"""Builds every task behind one small interface, so stages never touch gymnasium.

Actions are always in [-1, 1] (rescaled to the task's bounds here), observations are a
float32 state vector or a uint8 HxWx3 frame, and `info` carries the low-dimensional
`state`, the `goal` and `success` where the task has them, and `env_steps`: the raw
simulator steps an action took (action repeat included), which is what budgets count.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mbrl_cli.config.schema import EnvConfig
from mbrl_cli.envs.gl import INSTALL_HINT, configure_default_backend
from mbrl_cli.errors import UserError, cause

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


DEFAULT_EPISODE_STEPS = 1000  # a task that states no time limit is cut here (dm_control's own)
DMC_PREFIX = "dm_control/"


def _import_user_module(module_name: str, env_id: str) -> Any:
    """The module a user's `env.id` names, found from the current directory as well (as a
    web server finds its app), so `mbrl run ... env.id=my_envs:Arm` works in a project."""
    import importlib

    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        return importlib.import_module(module_name)
    except Exception as exc:  # a user's module may fail to import in any way
        raise UserError(f"env.id={env_id}: cannot import '{module_name}' ({cause(exc)})") from None


def import_robotics() -> Any:
    """gymnasium_robotics, without the notice it prints on import about Adroit tasks'
    rewards (tasks mbrl never builds): a stray stderr line on every run misleads."""
    import contextlib
    import io

    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics
    return gymnasium_robotics


def registered_id(env_id: str) -> str:
    """The gymnasium registry id for `env.id`, importing or registering what it names:
    a registered id (gymnasium-robotics' and, through shimmy, dm_control's on demand),
    gymnasium's import form `my_pkg:Arm-v0` (the module registers Arm-v0), or an entry
    point `my_pkg.envs:ArmEnv` (a class or function that returns a gymnasium Env)."""
    import gymnasium as gym

    if env_id in gym.registry:
        return env_id
    if ":" in env_id:
        module_name, _, name = env_id.partition(":")
        module = _import_user_module(module_name, env_id)
        if name in gym.registry:
            return name
        target = getattr(module, name, None)
        if not callable(target):
            raise UserError(
                f"env.id={env_id}: '{module_name}' neither registers an env '{name}' nor "
                f"has a class or function '{name}'"
            )
        user_id = f"user/{module_name}.{name}"
        if user_id not in gym.registry:
            gym.register(id=user_id, entry_point=target)
        return user_id
    if env_id.startswith(DMC_PREFIX):
        try:
            import shimmy
        except ImportError as exc:
            raise UserError(
                f"env.id={env_id}: dm_control tasks need shimmy and dm_control "
                f"(pip install -e '.[dmc]'; {cause(exc)})"
            ) from None
        gym.register_envs(shimmy)
    else:
        gym.register_envs(import_robotics())
    if env_id not in gym.registry:
        raise UserError(f"env.id: unknown environment '{env_id}'")
    return env_id


def _gym_make(cfg: EnvConfig, render_mode: str | None, size: int | None) -> Any:
    import gymnasium as gym

    gym_id = registered_id(cfg.id)
    kwargs: dict[str, Any] = dict(cfg.kwargs)
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if size is not None:
        if cfg.id.startswith(DMC_PREFIX):  # shimmy passes these on to dm_control's renderer
            kwargs["render_kwargs"] = {"width": size, "height": size}
        else:
            kwargs.update(width=size, height=size)
    try:
        env = gym.make(gym_id, **kwargs)
    except TypeError as exc:
        if size is not None:
            raise UserError(
                f"env.obs=pixels needs a task that renders frames of a given size; '{cfg.id}' "
                f"cannot render {size}x{size} frames ({exc})"
            ) from None
        raise UserError(f"env.id={cfg.id}: cannot construct the task ({cause(exc)})") from None
    except UserError:
        raise
    except Exception as exc:  # a user's constructor may fail in any way
        raise UserError(f"env.id={cfg.id}: cannot construct the task ({cause(exc)})") from None
    if env.spec is None or env.spec.max_episode_steps is None:
        env = gym.wrappers.TimeLimit(env, DEFAULT_EPISODE_STEPS)
    return env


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
        self._obs_keys = list(space.spaces) if hasattr(space, "spaces") else []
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
        if isinstance(raw_obs, dict):  # e.g. dm_control's named parts: one vector, fixed order
            parts = [np.asarray(raw_obs[k], np.float32).reshape(-1) for k in self._obs_keys]
            return np.concatenate(parts), None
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

    @property
    def raw_dt(self) -> float | None:
        """Seconds of one raw env step, where the task states it (MuJoCo, dm_control,
        Pendulum): what an action repeat is derived from."""
        dt = getattr(self._env.unwrapped, "dt", None)
        return float(dt) if isinstance(dt, (int, float)) and dt > 0 else None

    def render_frame(self) -> np.ndarray:
        """A frame for videos (the observation itself for pixel tasks)."""
        return self._frame()

    def describe(self) -> EnvSpec:
        obs, info = self.reset(seed=0)
        raw_limit = self._env.spec.max_episode_steps if self._env.spec else None
        raw_limit = raw_limit or DEFAULT_EPISODE_STEPS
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


def goal_reward_function(cfg: EnvConfig) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """`MbrlEnv.goal_reward` of one task, its env built once per process (fits call it often)."""
    return _goal_reward_of(cfg.model_dump_json())


@functools.lru_cache(maxsize=4)
def _goal_reward_of(cfg_json: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    # keyed by the JSON: env.kwargs is a dict, so the config itself cannot be hashed
    return make_env(EnvConfig.model_validate_json(cfg_json)).goal_reward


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
