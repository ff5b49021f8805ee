"""The one module that builds environments: every task, observation kind and wrapper."""

from mbrl_cli.envs.factory import (
    EnvSpec,
    MbrlEnv,
    describe_env,
    effector_positions,
    goal_reward_function,
    has_effector_positions,
    make_env,
)

__all__ = [
    "EnvSpec",
    "MbrlEnv",
    "describe_env",
    "effector_positions",
    "goal_reward_function",
    "has_effector_positions",
    "make_env",
]
