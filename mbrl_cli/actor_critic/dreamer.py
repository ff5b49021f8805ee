"""The actor-critic update in imagination, Dreamer-style.

From real latents, the actor imagines `horizon` steps through the world model. Targets
are lambda-returns bootstrapped by the slow critic (or, with the value off, truncated
reward sums: the myopic agent). The actor maximizes the normalized targets by
backpropagating through the model's dynamics (continuous actions), plus an entropy
bonus; the critic regresses the targets and is tracked by a slow copy. With
`actor.gradient_horizon` K below the horizon, the actor's returns stop at step K on the
critic's value, so its gradient crosses at most K model steps, while the critic's targets
still cover the whole rollout. The world model itself is never updated here. The
actor's gradient is clipped tightly (`actor.actor_grad_clip`): through an unstable task's
dynamics, a rare rollout's gradient is hundreds of times the usual, and one Adam step on
it can undo a balancing policy.
Actor and critic read the model's `head_inputs`, not the raw latent: on a raw state, the
features a goal-reaching policy needs can be 60x smaller than the velocities beside them.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch import Tensor

from mbrl_cli.actor_critic.networks import Actor, Critic
from mbrl_cli.actor_critic.returns import PercentileScale, lambda_returns, truncated_returns
from mbrl_cli.config.schema import ActorConfig
from mbrl_cli.errors import NonFiniteLossError
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.models.layers import symlog

PROBE_SIZE = 1e-3  # the probe's change, in units of the start latents' spread
PROBE_SCALE_FLOOR = 1e-3  # a spread for latent dims the starts do not vary in


def _spread(start: Tensor) -> Tensor:
    """Per latent dim, how much the starts vary: the probe's unit, so its growth is the
    same whatever the units of the state."""
    return start.std(0, correction=0).clamp_min(PROBE_SCALE_FLOOR)


@contextmanager
def frozen(model: WorldModel) -> Iterator[None]:
    """Gradients flow through the model to the actions, but never into its weights."""
    flags = [p.requires_grad for p in model.parameters()]
    model.requires_grad_(False)
    try:
        yield
    finally:
        for param, flag in zip(model.parameters(), flags, strict=True):
            param.requires_grad_(flag)


@dataclass
class Imagined:
    latents: Tensor  # [H+1, B, D]
    rewards: Tensor  # [H, B]
    continues: Tensor  # [H, B]
    log_probs: Tensor  # [H, B]


class ActorCritic:
    def __init__(
        self, cfg: ActorConfig, latent_dim: int, action_dim: int, device: torch.device
    ) -> None:
        self.cfg = cfg
        self.actor = Actor(latent_dim, action_dim, cfg.hidden, cfg.layers).to(device)
        self.critic = Critic(latent_dim, cfg.hidden, cfg.layers, cfg.critic_symlog).to(device)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.scale = PercentileScale()
        self.updates = 0
        # Checkpoints from before head inputs existed were trained on raw latents.
        self.reads_head_inputs = True

    def _inputs(self, model: WorldModel, latent: Tensor) -> Tensor:
        return model.head_inputs(latent) if self.reads_head_inputs else latent

    def act(
        self, model: WorldModel, latent: Tensor, *, sample: bool = True
    ) -> tuple[Tensor, Tensor]:
        """Actions in [-1, 1] for latents of `model`, and their log-probabilities."""
        return self.actor(self._inputs(model, latent), sample=sample)

    def value(self, model: WorldModel, latent: Tensor) -> Tensor:
        """The critic's value of latents of `model`, in reward units."""
        return self.critic(self._inputs(model, latent))

    @property
    def gradient_steps(self) -> int:
        """Imagined steps the actor's objective covers (the rest feed the critic only)."""
        return self.cfg.gradient_horizon or self.cfg.horizon

    def imagine(self, model: WorldModel, start: Tensor) -> Imagined:
        latents, rewards, continues, log_probs = [start], [], [], []
        z, cut = start, self.gradient_steps
        for t in range(self.cfg.horizon):
            if t == cut:  # past the actor's returns: nothing to carry back
                z = z.detach()
            action, log_prob = self.act(model, z)
            z, reward = model.imagine_step(z, action)
            latents.append(z)
            rewards.append(reward)
            continues.append(model.continue_prob(z))
            log_probs.append(log_prob)
        return Imagined(
            torch.stack(latents),
            torch.stack(rewards),
            torch.stack(continues),
            torch.stack(log_probs),
        )

    def targets(self, imagined: Imagined, values: Tensor, cut: Tensor | None = None) -> Tensor:
        """Returns [H, B] bootstrapped with the value at H, or at each row's `cut` [B]."""
        cfg = self.cfg
        if cfg.use_value:
            return lambda_returns(
                imagined.rewards,
                values,
                imagined.continues,
                cfg.discount,
                cfg.return_lambda,
                cut,
            )
        return truncated_returns(imagined.rewards, imagined.continues, cfg.discount, cut)

    def probe(self, model: WorldModel, start: Tensor) -> Tensor | None:
        """With `actor.gradient_growth`: latents [H+1, B, D] of the rollout that `imagine`
        is about to draw, from starts moved by a small change. The random stream is put
        back after it, so the rollout replays the same draws and the two paths differ by
        that change alone."""
        if self.cfg.gradient_growth is None:
            return None
        generator = torch.Generator(start.device).manual_seed(self.updates)
        direction = torch.randn(start.shape, generator=generator, device=start.device)
        direction = direction / torch.linalg.vector_norm(direction, dim=-1, keepdim=True)
        devices = [] if start.device.type == "cpu" else [start.device.index or 0]
        with torch.no_grad(), torch.random.fork_rng(devices, device_type=start.device.type):
            return self.imagine(model, start + PROBE_SIZE * _spread(start) * direction).latents

    def gradient_cut(self, imagined: Imagined, moved: Tensor | None) -> Tensor | None:
        """Imagined steps [B] each row's actor objective runs back through the model; None:
        the whole horizon. A probe's change that grew past `actor.gradient_growth` along a
        row's path says the actor's gradient through it grew alike: the row stops at the
        last step within the bound (at least one)."""
        cfg = self.cfg
        steps = self.gradient_steps
        if moved is None:
            return None if steps == cfg.horizon else torch.full_like(imagined.rewards[0], steps)
        base = imagined.latents.detach()
        drift = torch.linalg.vector_norm((base - moved) / _spread(base[0]), dim=-1)  # [H+1, B]
        growth = torch.cummax(drift[1:] / drift[:1], dim=0).values
        within = (growth <= cfg.gradient_growth).sum(0).clamp(1, steps)
        return within.to(imagined.rewards.dtype)

    def update(self, model: WorldModel, start: Tensor) -> dict[str, Tensor]:
        """One actor and one critic step from start latents [B, D]. Its figures come back
        as 0-d tensors on the device, for the caller to read once after many updates."""
        cfg = self.cfg
        with frozen(model):
            start = start.detach()
            moved = self.probe(model, start)
            imagined = self.imagine(model, start)
            cut = self.gradient_cut(imagined, moved)
            heads = self._inputs(model, imagined.latents)  # what both critics read
            values = self.slow_critic(heads)  # [H+1, B]
            returns = self.targets(imagined, values)
            # Weight each step by the probability the episode is still going.
            weights = torch.cumprod(
                torch.cat([torch.ones_like(imagined.continues[:1]), imagined.continues[:-1]]), 0
            ).detach()
            scale = self.scale.update(returns)
            entropy = -imagined.log_probs
            objective = weights * (
                (returns if cut is None else self.targets(imagined, values, cut)) / scale
                + cfg.entropy_coef * entropy
            )
            if cut is None:
                actor_loss = -objective.mean()
            else:  # each row's steps before its cut
                ahead = torch.arange(cfg.horizon, device=cut.device)[:, None] < cut
                actor_loss = -(objective * ahead).sum() / ahead.sum()
        self._check_finite("actor", actor_loss)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        actor_grad = torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.actor_grad_clip)
        self.actor_opt.step()

        predicted = self.critic.raw(heads[:-1].detach())
        target, slow = returns.detach(), values[:-1].detach()
        if cfg.critic_symlog:  # regress in the space the critic predicts in
            target, slow = symlog(target), symlog(slow)
        critic_loss = (weights * ((predicted - target) ** 2 + (predicted - slow) ** 2)).mean()
        self._check_finite("critic", critic_loss)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.grad_clip)
        self.critic_opt.step()
        with torch.no_grad():
            for slow, fast in zip(
                self.slow_critic.parameters(), self.critic.parameters(), strict=True
            ):
                slow.lerp_(fast, cfg.slow_critic_tau)
        self.updates += 1
        return {
            "actor/imagined_return": imagined.rewards.detach().sum(0).mean(),
            "actor/target_mean": returns.detach().mean(),
            "actor/actor_loss": actor_loss.detach(),
            "actor/critic_loss": critic_loss.detach(),
            "actor/entropy": entropy.detach().mean(),
            "actor/actor_grad_norm": actor_grad.detach(),  # before clipping
            "actor/return_scale": scale.detach(),
            "actor/gradient_steps": (
                torch.full_like(scale, cfg.horizon) if cut is None else cut.mean()
            ).detach(),
        }

    def _check_finite(self, name: str, loss: Tensor) -> None:
        """Before its optimizer steps, so the weights a checkpoint holds stay finite."""
        if not torch.isfinite(loss):
            raise NonFiniteLossError(
                f"{name} loss is {loss.item()} at actor update {self.updates + 1}; "
                f"lower actor.{name}_lr"
            )

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "slow_critic": self.slow_critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "return_range": self.scale.range.detach().cpu(),
            "updates": self.updates,
            "reads_head_inputs": self.reads_head_inputs,
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.slow_critic.load_state_dict(state["slow_critic"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.scale.range = state["return_range"]
        self.updates = int(state["updates"])
        self.reads_head_inputs = bool(state.get("reads_head_inputs", False))
