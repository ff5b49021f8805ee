"""The one env loop every acting method runs through: collection and evaluation alike."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mbrl_cli.data import Episodes, OpenEpisode
from mbrl_cli.envs import MbrlEnv
from mbrl_cli.policies import BatchPolicy, Policy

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


class _EpisodeRecorder:
    """Accumulates one episode's arrays as it runs, in the layout `Episodes` stores."""

    def __init__(self, obs: np.ndarray, info: dict, frame: np.ndarray | None) -> None:
        self.obs = obs
        self.per_obs: dict[str, list[np.ndarray]] = {
            "observations": [obs],
            "states": [info["state"]],
        }
        if "goal" in info:
            self.per_obs.update(goals=[info["goal"]], achieved=[info["achieved"]])
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminated: list[bool] = []
        self.truncated: list[bool] = []
        self.successes: list[float] = []
        self.frames = [frame] if frame is not None else []
        self.env_steps = 0

    def add(self, action, obs, reward, term, trunc, info, frame: np.ndarray | None) -> None:
        self.obs = obs
        self.env_steps += info["env_steps"]
        self.actions.append(np.asarray(action, dtype=np.float32))
        self.rewards.append(reward)
        self.terminated.append(term)
        self.truncated.append(trunc)
        self.per_obs["observations"].append(obs)
        self.per_obs["states"].append(info["state"])
        if "goal" in info:
            self.per_obs["goals"].append(info["goal"])
            self.per_obs["achieved"].append(info["achieved"])
            self.successes.append(info["success"])
        if frame is not None:
            self.frames.append(frame)

    def result(self) -> EpisodeResult:
        episode = {key: np.stack(values) for key, values in self.per_obs.items()}
        if self.obs.dtype != np.uint8:  # state tasks: the observation is the state, stored once
            del episode["states"]
        episode.update(
            actions=np.stack(self.actions),
            rewards=np.asarray(self.rewards, dtype=np.float32),
            terminated=np.asarray(self.terminated, dtype=bool),
            truncated=np.asarray(self.truncated, dtype=bool),
        )
        if self.successes:
            episode["successes"] = np.asarray(self.successes, dtype=np.float32)
        return EpisodeResult(episode, self.env_steps, self.frames)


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
    recorder = _EpisodeRecorder(obs, info, env.render_frame() if record_frames else None)
    _step_until_end_or_budget(env, policy, recorder, obs, info, explore=explore,
                              budget=max_env_steps, record_frames=record_frames,
                              on_step=on_step)  # fmt: skip
    return recorder.result()


def _step_until_end_or_budget(
    env: MbrlEnv,
    policy: Policy,
    recorder: _EpisodeRecorder,
    obs: np.ndarray,
    info: dict,
    *,
    explore: bool,
    budget: int | None,
    record_frames: bool = False,
    on_step: Callable[[int], None] | None = None,
    taken: list[np.ndarray] | None = None,
) -> tuple[np.ndarray, dict, bool]:
    """Steps the policy from (obs, info) into `recorder` until the episode ends or `budget`
    raw steps are spent (that last step marked truncated); every action also goes to
    `taken` where given. Returns the last (obs, info) and whether the episode ended."""
    while True:
        action = policy.act(obs, info, explore=explore)
        obs, reward, term, trunc, info = env.step(action)
        if taken is not None:
            taken.append(np.array(action, copy=True))
        cut = budget is not None and recorder.env_steps + info["env_steps"] >= budget
        recorder.add(action, obs, reward, term, trunc or cut, info,
                     env.render_frame() if record_frames else None)  # fmt: skip
        if on_step is not None:
            on_step(info["env_steps"])
        if term or trunc or cut:
            return obs, info, bool(term or trunc)


def run_episodes_side_by_side(
    envs: list[MbrlEnv],
    policy: BatchPolicy,
    seeds: list[int],
    *,
    explore: bool,
    record_first: bool = False,
    on_step: Callable[[int], None] | None = None,
) -> list[EpisodeResult]:
    """One episode per env, all stepping together: the policy acts for every episode still
    running in one batched call per step; an episode that ends leaves the batch."""
    policy.reset()
    recorders = []
    for i, (env, seed) in enumerate(zip(envs, seeds, strict=True)):
        obs, info = env.reset(seed=seed)
        frame = env.render_frame() if record_first and i == 0 else None
        recorders.append(_EpisodeRecorder(obs, info, frame))
    running = list(range(len(envs)))
    while running:
        actions = policy.act_batch(np.stack([recorders[i].obs for i in running]), explore=explore)
        still, spent = [], 0
        for row, i in enumerate(running):
            obs, reward, term, trunc, info = envs[i].step(actions[row])
            frame = envs[i].render_frame() if record_first and i == 0 else None
            recorders[i].add(actions[row], obs, reward, term, trunc, info, frame)
            spent += info["env_steps"]
            if not (term or trunc):
                still.append(row)
        if on_step is not None:
            on_step(spent)
        if len(still) < len(running):
            policy.keep(np.asarray(still, dtype=np.int64))
            running = [running[row] for row in still]
    return [recorder.result() for recorder in recorders]


@dataclass
class CollectionPass:
    """What one collection pass gathered: the episodes and pieces of episodes it stored,
    the raw steps spent, the episode it left running, and the whole return of each episode
    that ended in it (pieces stored by earlier passes included)."""

    episodes: Episodes
    env_steps: int
    open_episode: OpenEpisode | None
    finished_returns: list[float]


def collect_pass(
    env: MbrlEnv,
    policy: Policy,
    env_steps: int,
    rng: np.random.Generator,
    open_episode: OpenEpisode | None,
    *,
    explore: bool = True,
    on_step: Callable[[int], None] | None = None,
) -> CollectionPass:
    """`env_steps` raw steps that go on where the last pass stopped. The episode the budget
    cuts is stored up to there, its last step marked truncated (a model's windows end
    there and bootstrap), and returned open for the next pass instead of being dropped."""
    episodes, spent, finished = Episodes(), 0, []
    policy.reset()
    while spent < env_steps:
        if open_episode is None:
            seed = int(rng.integers(SEED_RANGE))
            obs, info = env.reset(seed=seed)
            open_episode = OpenEpisode(seed, [], obs, info)
            policy.reset()
        elif open_episode.obs is None:  # resumed: the env is rebuilt where it stood
            _replay(env, open_episode)
        recorder = _EpisodeRecorder(open_episode.obs, open_episode.info, None)
        obs, info, ended = _step_until_end_or_budget(
            env, policy, recorder, open_episode.obs, open_episode.info, explore=explore,
            budget=env_steps - spent, on_step=on_step, taken=open_episode.actions,
        )  # fmt: skip
        piece = recorder.result()
        episodes.add(piece.episode)
        spent += recorder.env_steps
        for reward in piece.episode["rewards"]:  # step by step: a rebuild sums the same
            open_episode.reward += float(reward)
        if ended:
            finished.append(open_episode.reward)
            open_episode = None
        else:
            open_episode.obs, open_episode.info = obs, info
    return CollectionPass(episodes, spent, open_episode, finished)


def _replay(env: MbrlEnv, episode: OpenEpisode) -> None:
    """The env's reset with the episode's seed, then its actions: where it stood, and the
    rewards it had gathered."""
    obs, info = env.reset(seed=episode.seed)
    episode.reward = 0.0
    for action in episode.actions:
        obs, reward, term, trunc, info = env.step(action)
        episode.reward += float(np.float32(reward))  # as the stored rewards are
        if term or trunc:
            raise RuntimeError(f"the replay of episode seed {episode.seed} ended early")
    episode.obs, episode.info = obs, info


def collect_steps(
    env: MbrlEnv,
    policy: Policy,
    env_steps: int,
    rng: np.random.Generator,
    *,
    explore: bool = True,
    on_step: Callable[[int], None] | None = None,
) -> tuple[Episodes, int]:
    """Episodes from fresh resets until `env_steps` raw steps are spent; the last one may be
    cut (and is not gone on with): a dataset of its own, outside an online loop."""
    gathered = collect_pass(env, policy, env_steps, rng, None, explore=explore, on_step=on_step)
    return gathered.episodes, gathered.env_steps
