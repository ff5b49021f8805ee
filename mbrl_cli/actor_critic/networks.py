"""Actor and critic heads on world-model latents."""

from __future__ import annotations

from torch import Tensor, nn

from mbrl_cli.models.layers import mlp, squashed_gaussian


class Actor(nn.Module):
    """A tanh-squashed Gaussian policy; `rsample` keeps gradients for dynamics backprop."""

    def __init__(self, latent_dim: int, action_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = mlp([latent_dim, *[hidden] * layers, 2 * action_dim], nn.SiLU, norm=True)

    def forward(self, latent: Tensor, *, sample: bool = True) -> tuple[Tensor, Tensor]:
        """Action in [-1, 1] and its log-probability."""
        return squashed_gaussian(self.net(latent), sample)


class Critic(nn.Module):
    def __init__(self, latent_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = mlp([latent_dim, *[hidden] * layers, 1], nn.SiLU, norm=True)

    def forward(self, latent: Tensor) -> Tensor:
        return self.net(latent)[..., 0]
