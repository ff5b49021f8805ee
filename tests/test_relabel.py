"""Hindsight goal relabeling of sampled windows, on a 1-D reaching task built by hand."""

from __future__ import annotations

import numpy as np
import torch

from mbrl_cli.data import Episodes
from mbrl_cli.data.relabel import GoalRelabeler
from mbrl_cli.data.sequences import SequenceSampler

THRESHOLD = 0.05


def sparse_reward(achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    achieved, goal = np.broadcast_arrays(achieved, goal)
    return -(np.linalg.norm(achieved - goal, axis=-1) > THRESHOLD).astype(np.float32)


def reaching_episodes(count: int = 6, steps: int = 30) -> Episodes:
    """A point walks randomly; its goal (the last obs entry) is far away, never reached.
    The position is scaled by the episode index so each episode's positions are its own."""
    rng = np.random.default_rng(0)
    episodes = Episodes()
    for e in range(count):
        pos = np.cumsum(rng.uniform(-0.1, 0.1, steps + 1)) + 10.0 * e
        achieved = pos[:, None].astype(np.float32)
        goal = np.full((steps + 1, 1), 100.0, np.float32)
        obs = np.concatenate([achieved, goal], axis=1)
        episodes.add(
            {
                "observations": obs,
                "states": obs.copy(),
                "goals": goal,
                "achieved": achieved,
                "actions": rng.uniform(-1, 1, (steps, 1)).astype(np.float32),
                "rewards": sparse_reward(achieved[1:], goal[1:]),
                "terminated": np.zeros(steps, bool),
                "truncated": np.zeros(steps, bool),
            }
        )
    return episodes


def test_relabeled_windows_carry_a_later_goal_of_their_episode_and_its_rewards() -> None:
    episodes = reaching_episodes()
    relabel = GoalRelabeler(1.0, goal_dim=1, reward=sparse_reward)
    sampler = SequenceSampler(episodes, 4, torch.device("cpu"), relabel=relabel)
    rng = np.random.default_rng(1)
    index = rng.integers(sampler.num_windows, size=256)
    plain = sampler.batch(index)
    relabeled = sampler.batch(index, np.random.default_rng(2))
    assert (plain["rewards"] == -1).all()  # the real goal is never reached
    obs = relabeled["obs"].numpy()
    goals = obs[:, :, 1]
    assert (goals == goals[:, :1]).all()  # one goal for the whole window
    assert np.isin(goals[:, 0], episodes.flat()["achieved"][:, 0]).all()
    torch.testing.assert_close(relabeled["obs"][:, :, 0], plain["obs"][:, :, 0])
    torch.testing.assert_close(relabeled["actions"], plain["actions"])
    for row in range(len(index)):
        start = sampler.obs_starts[index[row]]
        later = episodes.flat()["achieved"][start + 1 : sampler.episode_last[index[row]] + 1, 0]
        assert goals[row, 0] in later  # reached after the window's first step, same episode
    expected = sparse_reward(obs[:, 1:, :1], obs[:, 1:, 1:])
    np.testing.assert_array_equal(relabeled["rewards"].numpy(), expected)
    np.testing.assert_array_equal(relabeled["states"].numpy(), obs)
    assert (relabeled["rewards"] == 0).any()  # hindsight goals are sometimes reached


def test_relabel_fraction_and_plain_batches() -> None:
    episodes = reaching_episodes()
    sampler = SequenceSampler(
        episodes, 4, torch.device("cpu"), relabel=GoalRelabeler(0.5, 1, sparse_reward)
    )
    batch = sampler.sample(2000, np.random.default_rng(0))
    changed = (batch["obs"][:, 0, 1] != 100.0).float().mean().item()
    assert 0.45 < changed < 0.55
