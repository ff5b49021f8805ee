"""Goal relabeling ("future" hindsight, as in HER) for the windows a model trains on.

A sparse goal task rewards almost nothing in early data: FetchReach's random seed steps
hold a handful of rewarding transitions, so reward and value heads learn a constant.
Every episode did reach *somewhere*, though. Replacing a window's goal with a position
the effector reached later in the same episode, and asking the task for the rewards
that goal would have given, turns each episode into a lesson in reaching.

The goal is the last `goal_dim` entries of a state observation (the env factory
appends `desired_goal`), so relabeling rewrites those entries on every row of the
window and the rewards of its transitions; actions and dynamics are untouched.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mbrl_cli.errors import UserError

GoalReward = Callable[[np.ndarray, np.ndarray], np.ndarray]


class GoalRelabeler:
    """Relabels a `fraction` of sampled windows with goals reached later in their episode."""

    def __init__(self, fraction: float, goal_dim: int, reward: GoalReward) -> None:
        self.fraction = fraction
        self.goal_dim = goal_dim
        self.reward = reward

    def apply(
        self,
        arrays: dict[str, np.ndarray],
        achieved: np.ndarray,
        obs_idx: np.ndarray,
        episode_last: np.ndarray,
        rng: np.random.Generator,
    ) -> None:
        """Rewrites `arrays` (obs, states, rewards of one batch) in place.

        `achieved` is the flat per-observation achieved-goal array, `obs_idx` [B, L+1] the
        rows of each window and `episode_last` [B] the last observation row of its episode.
        """
        chosen = np.flatnonzero(rng.random(len(obs_idx)) < self.fraction)
        if chosen.size == 0:
            return
        first_next = obs_idx[chosen, 1]
        span = episode_last[chosen] - first_next + 1
        future = first_next + (rng.random(chosen.size) * span).astype(np.int64)
        goals = achieved[future]
        for key in ("obs", "states"):
            if key in arrays:
                arrays[key][chosen, :, -self.goal_dim :] = goals[:, None, :]
        reached = achieved[obs_idx[chosen, 1:]]
        arrays["rewards"][chosen] = self.reward(reached, goals[:, None, :])


def check_goal_relabel(fraction: float, *, goal_task: bool, pixels: bool, repeat: int) -> None:
    """Config errors, raised before any run opens."""
    if fraction == 0:
        return
    if not goal_task:
        raise UserError(
            "model.goal_relabel needs a goal task (observations with a desired goal, such as "
            "FetchReach); set model.goal_relabel=0"
        )
    if pixels:
        raise UserError("model.goal_relabel needs env.obs=state (a goal drawn in a frame "
                        "cannot be replaced)")  # fmt: skip
    if repeat != 1:
        raise UserError(
            "model.goal_relabel needs env.action_repeat=1 (the rewards of repeated steps "
            "depend on positions the dataset does not keep)"
        )
