"""Actor and critic heads on world-model latents."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from mbrl_cli.models.layers import mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


class Actor(nn.Module):
    """A tanh-squashed Gaussian policy; `rsample` keeps gradients for dynamics backprop."""

    def __init__(self, latent_dim: int, action_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = mlp([latent_dim, *[hidden] * layers, 2 * action_dim], nn.SiLU, norm=True)

    def forward(self, latent: Tensor, *, sample: bool = True) -> tuple[Tensor, Tensor]:
        """Action in [-1, 1] and its log-probability."""
        mean, log_std = self.net(latent).chunk(2, -1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        eps = torch.randn_like(mean) if sample else torch.zeros_like(mean)
        pre = mean + eps * log_std.exp()
        action = torch.tanh(pre)
        log_prob = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - torch.log((1 - action**2).clamp_min(1e-6)).sum(-1)
        return action, log_prob


class Critic(nn.Module):
    def __init__(self, latent_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = mlp([latent_dim, *[hidden] * layers, 1], nn.SiLU, norm=True)

    def forward(self, latent: Tensor) -> Tensor:
        return self.net(latent)[..., 0]
