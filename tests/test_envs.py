"""The env factory on every family: state, goal tasks, pixels, action repeat."""

from __future__ import annotations

import numpy as np
import pytest

from mbrl_cli.config.schema import EnvConfig
from mbrl_cli.envs import describe_env, make_env
from mbrl_cli.errors import UserError


def test_pendulum_state() -> None:
    spec = describe_env(EnvConfig(id="Pendulum-v1"))
    assert spec.obs_shape == (3,) and spec.obs_dtype == "float32"
    assert spec.action_dim == 1 and not spec.is_goal_task
    assert spec.max_episode_steps == 200


def test_reacher_actions_are_rescaled_and_bounded() -> None:
    with make_env(EnvConfig(id="Reacher-v5")) as env:
        obs, info = env.reset(seed=1)
        assert obs.shape == (10,)
        obs, reward, terminated, truncated, info = env.step(np.array([5.0, -5.0]))  # clipped
        assert np.isfinite(reward) and info["env_steps"] == 1


def test_fetchreach_goal_is_flattened_and_success_reported() -> None:
    spec = describe_env(EnvConfig(id="FetchReach-v4"))
    assert spec.is_goal_task and spec.goal_dim == 3
    assert spec.obs_shape == (13,)  # observation (10) + desired goal (3)
    with make_env(EnvConfig(id="FetchReach-v4")) as env:
        obs, info = env.reset(seed=0)
        np.testing.assert_allclose(obs[-3:], info["goal"])
        _, _, _, _, info = env.step(np.zeros(4))
        assert info["success"] in (0.0, 1.0)
        assert info["achieved"].shape == (3,)


def test_fetchreach_goal_reward_matches_the_rewards_the_task_gave() -> None:
    """Relabeling scores new goals with `goal_reward`: it must agree with real steps."""
    rng = np.random.default_rng(0)
    with make_env(EnvConfig(id="FetchReach-v4")) as env:
        _, info = env.reset(seed=0)
        achieved, rewards = [], []
        for _ in range(20):
            _, reward, _, _, info = env.step(rng.uniform(-1, 1, 4))
            achieved.append(info["achieved"])
            rewards.append(reward)
        goal = info["goal"]
        np.testing.assert_array_equal(env.goal_reward(np.stack(achieved), goal), rewards)
        # a goal where the gripper is is reached; one 10 cm away is not (threshold 5 cm)
        here = achieved[-1]
        assert env.goal_reward(here, here) == 0.0
        assert env.goal_reward(here, here + np.array([0.1, 0.0, 0.0])) == -1.0


def test_pixel_frames_are_64x64x3_uint8_with_state_kept() -> None:
    cfg = EnvConfig(id="InvertedPendulum-v5", obs="pixels")
    spec = describe_env(cfg)
    assert spec.obs_shape == (64, 64, 3) and spec.obs_dtype == "uint8"
    with make_env(cfg) as env:
        obs, info = env.reset(seed=0)
        assert obs.dtype == np.uint8 and obs.shape == (64, 64, 3)
        assert obs.std() > 0  # a real render, not a blank frame
        assert info["state"].shape == (4,)


def test_frame_stack_shows_the_last_frames_newest_last() -> None:
    """One frame holds no velocity: a stack of 3 does (a reset repeats its first frame)."""
    cfg = EnvConfig(id="InvertedPendulum-v5", obs="pixels", frame_stack=3)
    assert describe_env(cfg).obs_shape == (64, 64, 9)
    with make_env(cfg) as env:
        first, _ = env.reset(seed=0)
        np.testing.assert_array_equal(first[..., :3], first[..., 6:])
        second, *_ = env.step(np.array([1.0]))
        np.testing.assert_array_equal(second[..., 3:6], first[..., 6:])
        assert not np.array_equal(second[..., 6:], first[..., 6:])  # the pole moved


def test_action_repeat_counts_raw_steps() -> None:
    cfg = EnvConfig(id="Pendulum-v1", action_repeat=4)
    assert describe_env(cfg).max_episode_steps == 50
    with make_env(cfg) as env:
        env.reset(seed=0)
        *_, info = env.step(np.zeros(1))
        assert info["env_steps"] == 4


def test_same_seed_same_episode_start() -> None:
    with make_env(EnvConfig(id="Reacher-v5")) as env:
        first, _ = env.reset(seed=7)
        second, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first, second)


def test_unknown_env_id_is_a_user_error() -> None:
    with pytest.raises(UserError, match="env.id"):
        describe_env(EnvConfig(id="NoSuchEnv-v0"))


def test_frame_stack_without_pixels_is_a_user_error() -> None:
    with pytest.raises(UserError, match="env.obs=pixels"):
        describe_env(EnvConfig(id="InvertedPendulum-v5", frame_stack=3))


def test_pixels_on_a_non_mujoco_task_is_a_user_error() -> None:
    with pytest.raises(UserError, match="env.obs=pixels"):
        describe_env(EnvConfig(id="Pendulum-v1", obs="pixels"))


class _RecordingRandomPolicy:
    """Random actions, batched; remembers the batch sizes it was asked for."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.batch_sizes: list[int] = []
        self.kept: list[list[int]] = []

    def reset(self) -> None:
        pass

    def act_batch(self, obs: np.ndarray, *, explore: bool) -> np.ndarray:
        self.batch_sizes.append(len(obs))
        return self.rng.uniform(-1, 1, size=(len(obs), 1)).astype(np.float32)

    def keep(self, rows: np.ndarray) -> None:
        self.kept.append(rows.tolist())


def test_episodes_side_by_side_route_each_action_to_its_own_env() -> None:
    """InvertedPendulum under random actions falls at different times: an ended episode
    leaves the batch, and each recorded episode replays exactly in a fresh env."""
    from mbrl_cli.policies.rollout import run_episodes_side_by_side

    cfg = EnvConfig(id="InvertedPendulum-v5")
    envs = [make_env(cfg) for _ in range(4)]
    policy = _RecordingRandomPolicy()
    results = run_episodes_side_by_side(envs, policy, [10, 11, 12, 13], explore=False)
    lengths = [len(r.episode["actions"]) for r in results]
    assert len(set(lengths)) > 1  # they really ended apart
    assert policy.batch_sizes[0] == 4 and policy.batch_sizes[-1] == 1
    assert len(policy.batch_sizes) == max(lengths)
    for seed, result in zip([10, 11, 12, 13], results, strict=True):
        assert result.episode["terminated"][-1] and result.env_steps == len(
            result.episode["actions"]
        )
        with make_env(cfg) as env:
            obs, _ = env.reset(seed=seed)
            replayed = [obs] + [env.step(a)[0] for a in result.episode["actions"]]
        np.testing.assert_allclose(np.stack(replayed), result.episode["observations"])
    for env in envs:
        env.close()


def test_a_collection_pass_goes_on_with_the_episode_the_last_pass_left_running() -> None:
    """Pendulum's episodes are 200 steps and each pass 150: the second pass continues the
    first one's episode where it stood (no reset, no new seed), so the data holds its steps
    past 150, and its return counts both passes' steps; an episode left open survives a
    resume in a fresh env by its seed and actions."""
    from mbrl_cli.data import OpenEpisode
    from mbrl_cli.policies.random import RandomPolicy
    from mbrl_cli.policies.rollout import collect_pass

    cfg = EnvConfig(id="Pendulum-v1")
    rng = np.random.default_rng(0)
    policy = RandomPolicy(1, np.random.default_rng(1))
    with make_env(cfg) as env:
        first = collect_pass(env, policy, 150, rng, None)
        assert first.env_steps == 150 and len(first.episodes) == 1
        assert first.finished_returns == []  # a piece is not an episode's return
        opened = first.open_episode
        assert opened is not None and len(opened.actions) == 150
        assert first.episodes[0]["truncated"][-1]
        draws = rng.bit_generator.state
        saved = OpenEpisode.from_json(opened.to_json())
        policy_draws = policy.rng.bit_generator.state
        second = collect_pass(env, policy, 150, rng, opened)
    head, tail = second.episodes[0], second.episodes[1]
    np.testing.assert_array_equal(head["observations"][0], first.episodes[0]["observations"][-1])
    assert len(head["actions"]) == 50 and head["truncated"][-1]  # the time limit at 200
    assert len(tail["actions"]) == 100 and second.open_episode is not None
    assert len(second.open_episode.actions) == 100 and second.open_episode.seed != saved.seed
    whole = np.concatenate([first.episodes[0]["rewards"], head["rewards"]]).astype(np.float64)
    assert second.finished_returns == [pytest.approx(whole.sum(), rel=1e-6)]
    # a fresh process: the env is rebuilt where it stood and the pass comes out the same
    rng.bit_generator.state, policy.rng.bit_generator.state = draws, policy_draws
    with make_env(cfg) as env:
        resumed = collect_pass(env, policy, 150, rng, saved)
    assert resumed.finished_returns == second.finished_returns
    for live, again in zip(second.episodes, resumed.episodes, strict=True):
        for key in live:
            np.testing.assert_array_equal(live[key], again[key])


def test_the_pieces_of_an_episode_that_passes_cut_show_its_whole_return() -> None:
    """Passes of 150 steps on 200-step episodes store pieces of 150, 50 (the time limit)
    and 100: the first two are one episode, so the return observed from its first step
    runs through both, and steps near the first cut are observed too; pieces of fresh
    resets are not joined."""
    from mbrl_cli.data import Episodes
    from mbrl_cli.data.sequences import continued_pieces, observed_returns
    from mbrl_cli.policies.random import RandomPolicy
    from mbrl_cli.policies.rollout import collect_pass, collect_steps

    rng = np.random.default_rng(0)
    policy = RandomPolicy(1, np.random.default_rng(1))
    with make_env(EnvConfig(id="Pendulum-v1")) as env:
        first = collect_pass(env, policy, 150, rng, None)
        second = collect_pass(env, policy, 150, rng, first.open_episode)
        fresh, _ = collect_steps(env, policy, 300, rng)
    pieces = Episodes()
    pieces.extend(first.episodes)
    pieces.extend(second.episodes)
    np.testing.assert_array_equal(continued_pieces(pieces.flat()), [False, True, False])
    assert not continued_pieces(fresh.flat()).any()
    discount = 0.9  # a step is observed with 29 or more steps after it (0.9^29 < 0.05)
    index, returns = observed_returns(pieces, discount)
    rewards = np.concatenate([first.episodes[0]["rewards"], second.episodes[0]["rewards"]])
    whole = sum(discount**k * float(r) for k, r in enumerate(rewards))
    assert index[0] == 0 and returns[0] == pytest.approx(whole)
    # the first piece's 150 steps and the second's first 22, then the third's first 72:
    # obs rows 0-149, 151-172 (after the first piece's 151 rows), 202-273
    expected = [*range(150), *range(151, 173), *range(202, 274)]
    np.testing.assert_array_equal(index, expected)
