"""Uniform sampling of fixed-length windows from episodes, as torch batches."""

from __future__ import annotations

import numpy as np
import torch

from mbrl_cli.data.episodes import Episodes
from mbrl_cli.data.relabel import GoalRelabeler
from mbrl_cli.errors import UserError


class SequenceSampler:
    """Windows of `length` transitions (length+1 observations) from whole episodes.

    Batch layout: obs [B, L+1, ...], actions [B, L, A], rewards [B, L], terminated [B, L],
    and with `pad_ends` a mask [B, L] of the transitions that happened.
    Index arrays are built once per dataset version, so sampling is one fancy-index.
    """

    def __init__(
        self,
        episodes: Episodes,
        length: int,
        device: torch.device,
        *,
        shorten: bool = False,
        relabel: GoalRelabeler | None = None,
        end_fraction: float = 0.0,
        pad_ends: bool = False,
        returns_discount: float | None = None,
    ) -> None:
        """With `shorten`, windows shrink to the longest episode when none is long enough
        (early random data on tasks that end fast, such as InvertedPendulum). With
        `relabel`, sampled windows (not `batch` calls without an rng) get hindsight goals.
        `end_fraction` of each sampled batch comes from windows that end in a termination.
        With `pad_ends`, windows also start at every step of an episode that terminated and
        run past its end, padded (last observation repeated) and masked: without them a
        window longer than an episode never sees it, and an agent whose episodes all end
        fast (a pole that falls in 5 steps) never shows its model a fall. With
        `returns_discount`, batches carry `returns` [B, L]: each transition's discounted
        return to the termination that ended its episode (NaN where the episode did not
        terminate, or the window has hindsight goals)."""
        self.device = device
        self.relabel = relabel
        self.end_fraction = end_fraction
        self.pad_ends = pad_ends
        self.flat = episodes.flat()
        lengths = self.flat["episode_lengths"]
        if shorten:
            length = max(1, min(length, int(lengths.max())))
        self.length = length
        obs_offsets = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
        trans_offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        ended = self.flat["terminated"][trans_offsets + lengths - 1]
        obs_starts, trans_starts, episode_last, real_steps = [], [], [], []
        for steps, o, t, end in zip(lengths, obs_offsets, trans_offsets, ended, strict=True):
            count = steps if pad_ends and end else steps - length + 1
            if count > 0:
                starts = np.arange(count)
                obs_starts.append(o + starts)
                trans_starts.append(t + starts)
                episode_last.append(np.full(count, o + steps))
                real_steps.append(np.minimum(steps - starts, length))
        if not obs_starts:
            raise UserError(f"no episode has {length} transitions, the model's sequence length")
        self.obs_starts = np.concatenate(obs_starts)
        self.trans_starts = np.concatenate(trans_starts)
        self.episode_last = np.concatenate(episode_last)
        self.real_steps = np.concatenate(real_steps)  # transitions before a window's end
        self.returns = (
            None
            if returns_discount is None
            else _returns_to_termination(self.flat, trans_offsets, ended, returns_discount)
        )
        last_transition = self.trans_starts + self.real_steps - 1
        self.end_windows = np.flatnonzero(self.flat["terminated"][last_transition])
        if relabel is not None and "achieved" not in self.flat:
            raise UserError("goal relabeling needs episodes that record achieved goals")

    @property
    def num_windows(self) -> int:
        return len(self.obs_starts)

    def batch(
        self, index: np.ndarray, rng: np.random.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        real = self.real_steps[index][:, None]
        obs_idx = self.obs_starts[index][:, None] + np.minimum(np.arange(self.length + 1), real)
        trans_idx = self.trans_starts[index][:, None] + np.minimum(np.arange(self.length), real - 1)
        out = {
            "obs": self.flat["observations"][obs_idx],
            "actions": self.flat["actions"][trans_idx],
            "rewards": self.flat["rewards"][trans_idx],
            "terminated": self.flat["terminated"][trans_idx],
        }
        if self.pad_ends:
            out["mask"] = np.arange(self.length) < real
        if self.returns is not None:
            out["returns"] = self.returns[trans_idx]
        if "states" in self.flat:
            out["states"] = self.flat["states"][obs_idx]
        if self.relabel is not None and rng is not None:
            self.relabel.apply(out, self.flat["achieved"], obs_idx, self.episode_last[index], rng)
            out.pop("returns", None)  # the rewards of other goals: no observed return bounds them
        return {k: torch.as_tensor(v, device=self.device) for k, v in out.items()}

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        index = rng.integers(self.num_windows, size=batch_size)
        if self.end_fraction > 0 and len(self.end_windows):
            ends = int(round(self.end_fraction * batch_size))
            index[:ends] = self.end_windows[rng.integers(len(self.end_windows), size=ends)]
        return self.batch(index, rng)


def _returns_to_go(
    flat: dict[str, np.ndarray], offsets: np.ndarray, discount: float,
    lengths: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Per transition, sum_k discount^k r_{t+k} to the last step of its episode (or of the
    runs of transitions `offsets` and `lengths` give)."""
    rewards = flat["rewards"].astype(np.float64)
    returns = np.zeros(len(rewards))
    lengths = flat["episode_lengths"] if lengths is None else lengths
    for start, steps in zip(offsets, lengths, strict=True):
        ahead = 0.0
        for t in range(start + steps - 1, start - 1, -1):
            ahead = rewards[t] + discount * ahead
            returns[t] = ahead
    return returns


def _returns_to_termination(
    flat: dict[str, np.ndarray], offsets: np.ndarray, ended: np.ndarray, discount: float
) -> np.ndarray:
    """Per transition, the discounted return to the end of an episode that terminated;
    NaN in episodes that did not (what came after their last step is unknown)."""
    returns = _returns_to_go(flat, offsets, discount).astype(np.float32)
    lengths = flat["episode_lengths"]
    returns[~np.repeat(ended.astype(bool), lengths)] = np.nan
    return returns


def observed_returns(
    episodes: Episodes, discount: float, tail: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """The observations whose discounted return the data shows all but `tail` of, and
    those returns: every step of an episode that terminated, and the steps of one cut by
    its time limit at least log(tail)/log(discount) steps before the cut (what lies past
    it would weigh under `tail`). The pieces of one episode that collection passes cut
    (`continued_pieces`) count as that episode. Returns (indices into
    `flat()["observations"]`, returns)."""
    flat = episodes.flat()
    lengths = flat["episode_lengths"]
    if not len(lengths):
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    trans_offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    obs_offsets = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    # whole episodes: runs of adjacent pieces, whose transitions are adjacent in `flat`
    starts = np.flatnonzero(~continued_pieces(flat))
    whole = np.add.reduceat(lengths, starts)
    whole_offsets = trans_offsets[starts]
    ended = flat["terminated"][whole_offsets + whole - 1].astype(bool)
    transitions = np.arange(len(flat["rewards"]))
    remaining = np.repeat(whole_offsets + whole, whole) - transitions  # rewards from here on
    complete = np.repeat(ended, whole) | (discount ** remaining.astype(np.float64) < tail)
    obs_index = transitions + np.repeat(obs_offsets - trans_offsets, lengths)
    returns = _returns_to_go(flat, whole_offsets, discount, whole)
    return obs_index[complete], returns[complete]


def continued_pieces(flat: dict[str, np.ndarray]) -> np.ndarray:
    """Per stored episode, whether it goes on with the one before it: a collection pass
    that ran out of steps stored its episode up to there, marked truncated, and the next
    pass went on from that observation (and state) without a reset. [E] bool."""
    lengths = flat["episode_lengths"]
    obs_offsets = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    last_transition = np.cumsum(lengths) - 1
    cut = flat["truncated"][last_transition] & ~flat["terminated"][last_transition]
    linked = np.zeros(len(lengths), dtype=bool)
    linked[1:] = cut[:-1]
    for key in ("observations", "states"):
        if key in flat and len(lengths) > 1:
            first, last = flat[key][obs_offsets[1:]], flat[key][obs_offsets[:-1] + lengths[:-1]]
            linked[1:] &= (first == last).reshape(len(first), -1).all(1)
    return linked


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """The mean over a padded window's real entries (`mask` broadcast over x; all of them
    without a mask)."""
    if mask is None:
        return x.mean()
    mask = mask.expand_as(x)
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def masked_step_means(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """`masked_mean` of each step: x [..., B, H] -> [H], over the real entries of each
    (`mask` [B, H] broadcast over x)."""
    if mask is None:
        return x.flatten(0, -2).mean(0)
    mask = mask.expand_as(x)
    return (x * mask).flatten(0, -2).sum(0) / mask.flatten(0, -2).sum(0).clamp_min(1.0)


def observation_mask(mask: torch.Tensor) -> torch.Tensor:
    """A padded window's transition mask [B, L] -> its observations that happened [B, L+1]
    (the first always did)."""
    return torch.cat([torch.ones_like(mask[:, :1]), mask], 1)


def split_episodes(
    episodes: Episodes, fraction: float, rng: np.random.Generator
) -> tuple[Episodes, Episodes]:
    """Held-out whole episodes (never windows of a training episode); with too few
    episodes to spare, validation falls back to the training set."""
    count = len(episodes)
    n_val = int(round(fraction * count))
    if fraction == 0 or n_val == 0 or n_val >= count:
        return episodes, episodes
    order = rng.permutation(count)
    train, val = Episodes(), Episodes()
    for rank, index in enumerate(order):
        (val if rank < n_val else train).add(episodes[int(index)])
    return train, val
