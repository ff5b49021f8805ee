"""`mlp`: a state dynamics model of the PETS / MBPO family.

An MLP (optionally an ensemble) maps a normalized (state, action) to the normalized
state delta and the reward. The latent is the state itself. Because low error does not
make a model controllable, it offers spectral normalization and a Jacobian penalty,
and it measures its own jaggedness: the mean spectral norm of its Jacobian. With
`episodic`, a termination head on the (normalized) next state learns where episodes end,
as the tdmpc and rssm kinds' do.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mbrl_cli.config.schema import ModelConfig
from mbrl_cli.data import Episodes
from mbrl_cli.data.sequences import SequenceSampler
from mbrl_cli.envs import EnvSpec
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.models.layers import EnsembleMLP, mlp


class StateDynamicsModel(WorldModel):
    kind = "mlp"
    has_decoder = True
    sequence_length = 1
    fits_by_epochs = True
    has_jacobian_norm = True

    def __init__(self, cfg: ModelConfig, spec: EnvSpec) -> None:
        super().__init__()
        if spec.is_pixels:
            raise ValueError("model.kind=mlp models states; use tdmpc or rssm for pixels")
        self.state_dim = spec.obs_shape[0]
        self.action_dim = spec.action_dim
        self.latent_dim = self.state_dim
        self.members = cfg.mlp.ensemble
        self.jacobian_penalty = cfg.mlp.jacobian_penalty
        sizes = [self.state_dim + self.action_dim, *[cfg.hidden] * cfg.layers, self.state_dim + 1]
        self.net = EnsembleMLP(self.members, sizes, spectral_norm=cfg.mlp.spectral_norm)
        self.has_continue = cfg.mlp.episodic
        self.termination_head = (
            mlp([self.state_dim, cfg.hidden, cfg.hidden, 1], nn.SiLU, norm=True)
            if cfg.mlp.episodic
            else None
        )
        for name, dim in (("state", self.state_dim), ("delta", self.state_dim), ("reward", 1)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
        # Imagined rewards stay within the rewards the fit saw (hindsight goals give rewards
        # the stored episodes need not hold, so those are left unbounded): an mlp that
        # extrapolates -40 a step off its data taught Dreamer that a pole falling at once
        # (reward 0 after the end) beats one that stays up (docs/history.md).
        self.bounds_rewards = cfg.goal_relabel == 0
        self.register_buffer("reward_low", torch.tensor(-torch.inf))
        self.register_buffer("reward_high", torch.tensor(torch.inf))
        self.register_load_state_dict_pre_hook(_unbounded_if_older)

    # -- normalization --------------------------------------------------------------
    def prepare_fit(self, episodes: Episodes) -> None:
        """Normalizes by the statistics of every transition of the fit's training episodes."""
        sampler = SequenceSampler(episodes, 1, self.device, shorten=True)
        self.fit_normalizer(sampler.batch(np.arange(sampler.num_windows)))

    def fit_normalizer(self, batch: dict[str, Tensor]) -> None:
        """Statistics of the data a fit sees; recomputed as the replay grows."""
        states, nexts, rewards = batch["obs"][:, 0], batch["obs"][:, 1], batch["rewards"][:, :1]
        for name, values in (("state", states), ("delta", nexts - states), ("reward", rewards)):
            getattr(self, f"{name}_mean").copy_(values.mean(0))
            getattr(self, f"{name}_std").copy_(values.std(0).clamp_min(1e-4))
        if self.bounds_rewards:
            self.reward_low.copy_(rewards.min())
            self.reward_high.copy_(rewards.max())

    def _normalized(self, state: Tensor) -> Tensor:
        return (state - self.state_mean) / self.state_std

    def _inputs(self, state: Tensor, action: Tensor) -> Tensor:
        return torch.cat([self._normalized(state), action], dim=-1)

    def _members_forward(self, inputs: Tensor) -> Tensor:
        """inputs [B, in] -> [B, out], particle i fixed to member i // ceil(B / E) (the
        TS-inf propagation of PETS); the batch is padded to a multiple of E so that every
        particle costs one member's forward pass, not E of them."""
        batch = inputs.shape[0]
        per_member = -(-batch // self.members)
        padding = per_member * self.members - batch
        if padding:
            inputs = torch.cat([inputs, inputs.new_zeros(padding, inputs.shape[1])])
        out = self.net(inputs.view(self.members, per_member, -1))
        return out.reshape(per_member * self.members, -1)[:batch]

    # -- the world-model interface --------------------------------------------------
    def initial_latent(self, obs: Tensor) -> Tensor:
        return obs.float()

    def imagine_step(self, latent: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        out = self._members_forward(self._inputs(latent, action))
        next_state = latent + out[:, :-1] * self.delta_std + self.delta_mean
        reward = out[:, -1] * self.reward_std[0] + self.reward_mean[0]
        return next_state, reward.clamp(self.reward_low, self.reward_high)

    def continue_prob(self, latent: Tensor) -> Tensor:
        if self.termination_head is None:
            return super().continue_prob(latent)
        return torch.sigmoid(-self._end_logit(latent))

    def _end_logit(self, state: Tensor) -> Tensor:
        return self.termination_head(self._normalized(state))[:, 0]

    def decode(self, latent: Tensor) -> Tensor:
        return latent

    def head_inputs(self, latent: Tensor) -> Tensor:
        """The state standardized by the fit's statistics, as the dynamics net reads it."""
        return self._normalized(latent)

    def loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        state, next_state = batch["obs"][:, 0], batch["obs"][:, 1]
        inputs = self._inputs(state, batch["actions"][:, 0])
        target = torch.cat(
            [
                (next_state - state - self.delta_mean) / self.delta_std,
                ((batch["rewards"][:, :1] - self.reward_mean) / self.reward_std),
            ],
            dim=-1,
        )
        if self.jacobian_penalty > 0:
            inputs = inputs.detach().requires_grad_(True)
        out = self.net(inputs.expand(self.members, *inputs.shape))  # every member, every sample
        errors = (out - target) ** 2
        dynamics_loss = errors[..., :-1].mean()
        reward_loss = errors[..., -1].mean()
        total = dynamics_loss + reward_loss
        parts = {"dynamics_loss": dynamics_loss.item(), "reward_loss": reward_loss.item()}
        if self.termination_head is not None:  # from the real next state, as it is imagined
            ended = batch["terminated"][:, 0].float()
            end_loss = F.binary_cross_entropy_with_logits(self._end_logit(next_state), ended)
            total = total + end_loss
            parts["termination_loss"] = end_loss.item()
        if self.jacobian_penalty > 0:
            # Hutchinson estimate of ||J||_F^2: E_v ||v^T J||^2 with v ~ N(0, I).
            probe = torch.randn_like(out[..., :-1])
            (vjp,) = torch.autograd.grad((out[..., :-1] * probe).sum(), inputs, create_graph=True)
            penalty = (vjp**2).sum(-1).mean() / self.members
            total = total + self.jacobian_penalty * penalty
            parts["jacobian_penalty"] = penalty.item()
        return total, parts

    def jacobian_spectral_norm(self, states: Tensor, actions: Tensor) -> float:
        """Mean over samples of the largest singular value of d(normalized delta)/d(input),
        averaged over members: the lecture's 'accurate but too jagged to control' figure.

        Each sample's output depends on its own input only, so row s of every sample's
        Jacobian is one backward pass of output s summed over the batch: S passes in all
        (a vmap of jacrev over the samples took seconds per fit)."""
        was_training = self.training
        self.eval()
        inputs = self._inputs(states, actions).detach()
        x = inputs.expand(self.members, -1, -1).clone().requires_grad_(True)  # [E, B, S+A]
        with torch.enable_grad():
            out = self.net(x)[..., :-1]  # [E, B, S]
            size = out.shape[-1]
            rows = [
                torch.autograd.grad(out[..., s].sum(), x, retain_graph=s < size - 1)[0]
                for s in range(size)
            ]
        jac = torch.stack(rows, dim=-2)  # [E, B, S, S+A]
        norms = torch.linalg.matrix_norm(jac, ord=2)
        self.train(was_training)
        return float(norms.mean())


def _unbounded_if_older(module, state_dict, prefix, *args) -> None:
    """Checkpoints written before the reward bounds were kept load without bounds."""
    for name, value in (("reward_low", -torch.inf), ("reward_high", torch.inf)):
        state_dict.setdefault(prefix + name, torch.tensor(value))
