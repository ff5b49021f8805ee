"""The one world-model interface that `dream`, `train-actor` and `plan` consume.

Every kind keeps its belief about the world in a flat latent tensor of shape
[batch, latent_dim]: the state itself for `mlp`, the SimNorm code for `tdmpc`, the
deterministic GRU state concatenated with the stochastic state for `rssm`. Acting code
only ever calls the methods below, so a planner runs on an RSSM and an actor trains in
a TD-MPC latent space without knowing which kind it holds.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor, nn

from mbrl_cli.data import Episodes


class WorldModel(nn.Module, ABC):
    kind: str = ""
    latent_dim: int
    action_dim: int
    has_value: bool = False
    has_action_value: bool = False  # whether `action_value` Q(z, a) is learned
    has_policy_prior: bool = False
    has_decoder: bool = False
    has_continue: bool = False  # whether continue_prob is learned (else always 1)
    end_fraction: float = 0.0  # share of training windows that should end in a termination
    # Whether training windows run past terminations (padded, with a mask the loss honours):
    # for kinds whose windows are long beside the episodes an agent has early on.
    pads_episode_ends: bool = False
    # The discount of the observed returns-to-go a training batch should carry ("returns",
    # to the termination that ended each episode), or None for none.
    returns_discount: float | None = None
    # Real steps a latent should have filtered before it is a good start for imagination:
    # 1 for kinds that encode one observation; more for a recurrent filter, whose latent
    # carries what earlier observations told it.
    context_steps: int = 1
    # How a fit runs: epochs over the data with early stopping on held-out episodes, or
    # `model.updates` gradient steps on sampled windows.
    fits_by_epochs: bool = False
    has_jacobian_norm: bool = False  # whether `jacobian_spectral_norm` measures smoothness

    # -- perception -----------------------------------------------------------------
    @abstractmethod
    def initial_latent(self, obs: Tensor) -> Tensor:
        """The latent at the first observation of an episode."""

    def filter_latent(self, latent: Tensor, action: Tensor, obs: Tensor) -> Tensor:
        """The latent after acting and then seeing `obs` (memoryless kinds just encode)."""
        return self.initial_latent(obs)

    def observe(self, obs: Tensor, actions: Tensor) -> Tensor:
        """Latents for real sequences: obs [B, T+1, ...], actions [B, T, A] -> [B, T+1, D]."""
        latent = self.initial_latent(obs[:, 0])
        latents = [latent]
        for t in range(actions.shape[1]):
            latent = self.filter_latent(latent, actions[:, t], obs[:, t + 1])
            latents.append(latent)
        return torch.stack(latents, dim=1)

    # -- imagination ----------------------------------------------------------------
    @abstractmethod
    def imagine_step(self, latent: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Next latent and the predicted reward of the transition, without observing."""

    def continue_prob(self, latent: Tensor) -> Tensor:
        """Probability the episode goes on from `latent` (1 for kinds without the head)."""
        return torch.ones(latent.shape[0], device=latent.device)

    def value(self, latent: Tensor) -> Tensor:
        """Learned value of a latent, for kinds that have one (`has_value`)."""
        raise TypeError(f"the {self.kind} world model has no value function")

    def action_value(self, latent: Tensor, action: Tensor) -> Tensor:
        """Learned value of taking `action` in a latent (`has_action_value`)."""
        raise TypeError(f"the {self.kind} world model has no action value")

    def policy_prior(self, latent: Tensor, *, sample: bool = True) -> Tensor:
        """Actions in [-1, 1] from the model's own policy (`has_policy_prior`)."""
        raise TypeError(f"the {self.kind} world model has no policy prior")

    def decode(self, latent: Tensor) -> Tensor:
        """The observation a latent predicts (`has_decoder`): a state or a [0,1] frame."""
        raise TypeError(f"the {self.kind} world model has no decoder")

    def jacobian_spectral_norm(self, obs: Tensor, actions: Tensor) -> float:
        """Mean spectral norm of d(prediction)/d(obs, action): how jagged the model is
        (`has_jacobian_norm`)."""
        raise TypeError(f"the {self.kind} world model does not measure its smoothness")

    def head_inputs(self, latent: Tensor) -> Tensor:
        """What an actor or critic on this model reads of a latent: the latent itself
        where its entries share a scale (SimNorm codes, RSSM states), else a rescaled
        view (a raw state's velocities are 60x its goal offsets on Reacher)."""
        return latent

    def target_features(self, obs: Tensor) -> Tensor:
        """What open-loop predictions are compared with, for kinds without a decoder."""
        return self.initial_latent(obs)

    # -- learning -------------------------------------------------------------------
    @abstractmethod
    def loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Training loss on a batch of real sequences and its named components."""

    def prepare_fit(self, episodes: Episodes) -> None:
        """Hook before a fit sees its training episodes (e.g. fitting input statistics)."""

    def after_update(self) -> None:
        """Hook after each optimizer step (e.g. slow-moving target networks)."""

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device
