"""Actor and critic heads on world-model latents."""

from __future__ import annotations

from torch import Tensor, nn

from mbrl_cli.models.layers import mlp, squashed_gaussian, symexp


class Actor(nn.Module):
    """A tanh-squashed Gaussian policy; `rsample` keeps gradients for dynamics backprop."""

    def __init__(self, latent_dim: int, action_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = mlp([latent_dim, *[hidden] * layers, 2 * action_dim], nn.SiLU, norm=True)

    def forward(self, latent: Tensor, *, sample: bool = True) -> tuple[Tensor, Tensor]:
        """Action in [-1, 1] and its log-probability."""
        return squashed_gaussian(self.net(latent), sample)


class Critic(nn.Module):
    """Value of a latent. With `symlog`, the net regresses symlog(return) (DreamerV3's
    scale-free targets, without the two-hot bins) and `forward` gives it back in reward
    units, so planners and lambda-returns read it alike."""

    def __init__(self, latent_dim: int, hidden: int, layers: int, symlog: bool = False) -> None:
        super().__init__()
        self.net = mlp([latent_dim, *[hidden] * layers, 1], nn.SiLU, norm=True)
        self.symlog = symlog

    def raw(self, latent: Tensor) -> Tensor:
        """The regression output: symlog space with `symlog`, reward units without."""
        return self.net(latent)[..., 0]

    def forward(self, latent: Tensor) -> Tensor:
        value = self.raw(latent)
        return symexp(value) if self.symlog else value
