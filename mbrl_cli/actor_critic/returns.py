"""Return targets for imagined rollouts."""

from __future__ import annotations

import torch
from torch import Tensor


def lambda_returns(
    rewards: Tensor,
    values: Tensor,
    continues: Tensor,
    discount: float,
    lam: float,
    cut: Tensor | None = None,
) -> Tensor:
    """TD(lambda) targets R_t = r_t + gamma c_t ((1 - lambda) v_{t+1} + lambda R_{t+1}),
    bootstrapped with R_H = v_H. rewards, continues: [H, B]; values: [H+1, B] -> [H, B].
    With lam = 1 this is the discounted reward sum plus gamma^H v_H. `cut` [B] ends each
    row's returns earlier, at R_K = v_K (the returns past K are then those of the row cut
    at H, and mean nothing)."""
    horizon = rewards.shape[0]
    returns = torch.empty_like(rewards)
    last = values[-1]
    for t in reversed(range(horizon)):
        if cut is not None:
            last = torch.where(cut <= t + 1, values[t + 1], last)
        last = rewards[t] + discount * continues[t] * ((1 - lam) * values[t + 1] + lam * last)
        returns[t] = last
    return returns


def truncated_returns(
    rewards: Tensor, continues: Tensor, discount: float, cut: Tensor | None = None
) -> Tensor:
    """Myopic targets: discounted sums of the imagined rewards alone, nothing past H (or
    past each row's `cut` [B])."""
    returns = torch.empty_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        if cut is not None:
            last = torch.where(cut <= t + 1, 0.0, last)
        last = rewards[t] + discount * continues[t] * last
        returns[t] = last
    return returns


class PercentileScale:
    """DreamerV3's return normalizer: an EMA of the 5th-95th percentile range, floored at
    1 so that small returns are not blown up."""

    def __init__(self, decay: float = 0.99) -> None:
        self.decay = decay
        self.range = torch.ones(())

    def update(self, returns: Tensor) -> Tensor:
        flat = returns.detach().flatten().float()
        spread = torch.quantile(flat, 0.95) - torch.quantile(flat, 0.05)
        self.range = self.decay * self.range.to(flat.device) + (1 - self.decay) * spread
        return self.range.clamp_min(1.0)
