"""`rssm`: a Dreamer recurrent state-space model.

Deterministic GRU state h plus a stochastic state z of `stoch` categoricals with
`classes` classes (straight-through samples, 1% uniform mix). The posterior q(z|h, e)
sees the frame's embedding e; the prior p(z|h) imagines without it. Heads on
feat = [h, z]: decoder (the frame), reward, continue. KL balancing with free nats:
dynamics loss KL(sg(post) || prior) and representation loss KL(post || sg(prior)).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mbrl_cli.config.schema import ModelConfig
from mbrl_cli.data.sequences import masked_mean, observation_mask
from mbrl_cli.envs import EnvSpec
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.models.layers import ConvDecoder, ConvEncoder, frames_to_unit, mlp, symexp, symlog


class RSSM(WorldModel):
    kind = "rssm"
    has_decoder = True
    has_continue = True
    pads_episode_ends = True  # windows of 32-50 steps beside falls of 5
    context_steps = 16

    def __init__(self, cfg: ModelConfig, spec: EnvSpec) -> None:
        super().__init__()
        rc = cfg.rssm
        self.cfg = cfg
        self.action_dim = spec.action_dim
        self.pixels = spec.is_pixels
        self.deter, self.stoch, self.classes = rc.deter, rc.stoch, rc.classes
        self.stoch_dim = rc.stoch * rc.classes
        self.latent_dim = rc.deter + self.stoch_dim
        self.sequence_length = rc.seq_len
        hidden = cfg.hidden
        if self.pixels:
            size, channels = spec.obs_shape[0], spec.obs_shape[-1]
            self.encoder: nn.Module = ConvEncoder(rc.cnn_depth, hidden, size, channels)
            self.decoder: nn.Module = ConvDecoder(self.latent_dim, rc.cnn_depth, size, channels)
        else:
            self.encoder = mlp([spec.obs_shape[0], hidden, hidden], norm=True)
            self.decoder = mlp([self.latent_dim, hidden, hidden, spec.obs_shape[0]], norm=True)
        self.img_in = nn.Sequential(
            nn.Linear(self.stoch_dim + self.action_dim, hidden), nn.LayerNorm(hidden), nn.SiLU()
        )
        self.gru = nn.GRUCell(hidden, rc.deter)
        self.prior_net = mlp([rc.deter, hidden, self.stoch_dim], norm=True)
        self.post_net = mlp([rc.deter + hidden, hidden, self.stoch_dim], norm=True)
        self.reward_head = mlp([self.latent_dim, hidden, hidden, 1], norm=True)
        self.continue_head = mlp([self.latent_dim, hidden, 1], norm=True)

    # -- pieces ---------------------------------------------------------------------
    def _embed(self, obs: Tensor) -> Tensor:
        return self.encoder(obs if self.pixels else symlog(obs.float()))

    def _probs(self, logits: Tensor) -> Tensor:
        probs = F.softmax(logits.unflatten(-1, (self.stoch, self.classes)), dim=-1)
        return (1 - self.cfg.rssm.unimix) * probs + self.cfg.rssm.unimix / self.classes

    def _sample(self, probs: Tensor) -> Tensor:
        index = torch.multinomial(probs.reshape(-1, self.classes), 1)
        onehot = F.one_hot(index[:, 0], self.classes).reshape(probs.shape).to(probs.dtype)
        return (onehot + probs - probs.detach()).flatten(-2)  # straight-through

    def _split(self, latent: Tensor) -> tuple[Tensor, Tensor]:
        return latent[..., : self.deter], latent[..., self.deter :]

    def _advance(self, latent: Tensor, action: Tensor) -> Tensor:
        h, z = self._split(latent)
        return self.gru(self.img_in(torch.cat([z, action], -1)), h)

    def _posterior(self, h: Tensor, embed: Tensor) -> tuple[Tensor, Tensor]:
        probs = self._probs(self.post_net(torch.cat([h, embed], -1)))
        return torch.cat([h, self._sample(probs)], -1), probs

    # -- the world-model interface --------------------------------------------------
    def initial_latent(self, obs: Tensor) -> Tensor:
        embed = self._embed(obs)
        h = torch.zeros(embed.shape[0], self.deter, device=embed.device)
        return self._posterior(h, embed)[0]

    def filter_latent(self, latent: Tensor, action: Tensor, obs: Tensor) -> Tensor:
        return self._posterior(self._advance(latent, action), self._embed(obs))[0]

    def imagine_step(self, latent: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h = self._advance(latent, action)
        z = self._sample(self._probs(self.prior_net(h)))
        next_latent = torch.cat([h, z], -1)
        return next_latent, symexp(self.reward_head(next_latent)[:, 0])

    def continue_prob(self, latent: Tensor) -> Tensor:
        return torch.sigmoid(self.continue_head(latent)[:, 0])

    def decode(self, latent: Tensor) -> Tensor:
        out = self.decoder(latent)
        return out if self.pixels else symexp(out)

    # -- learning -------------------------------------------------------------------
    def loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        rc = self.cfg.rssm
        obs, actions = batch["obs"], batch["actions"]
        embeds = self._embed(obs)  # [B, T+1, E], one batched pass
        h = torch.zeros(obs.shape[0], self.deter, device=embeds.device)
        latent, _ = self._posterior(h, embeds[:, 0])
        latents, kl_dyn, kl_rep = [latent], [], []
        for t in range(actions.shape[1]):
            h = self._advance(latent, actions[:, t])
            prior = self._probs(self.prior_net(h))
            latent, post = self._posterior(h, embeds[:, t + 1])
            latents.append(latent)
            kl_dyn.append(_categorical_kl(post.detach(), prior))
            kl_rep.append(_categorical_kl(post, prior.detach()))
        feats = torch.stack(latents, 1)
        # Steps past an episode's end (padded windows) count for nothing.
        mask = batch.get("mask")
        steps = None if mask is None else mask.float()
        seen = None if steps is None else observation_mask(steps)
        recon = self.decoder(feats)
        if self.pixels:
            recon_err = ((recon - frames_to_unit(obs)) ** 2).sum((-3, -2, -1))
        else:
            recon_err = ((recon - symlog(obs.float())) ** 2).sum(-1)
        recon_loss = masked_mean(recon_err, seen)
        reward_err = (self.reward_head(feats[:, 1:])[..., 0] - symlog(batch["rewards"])) ** 2
        reward_loss = masked_mean(reward_err, steps)
        continues = 1.0 - batch["terminated"].float()
        continue_err = F.binary_cross_entropy_with_logits(
            self.continue_head(feats[:, 1:])[..., 0], continues, reduction="none"
        )
        continue_loss = masked_mean(continue_err, steps)
        dyn = torch.stack(kl_dyn, 1)
        rep = torch.stack(kl_rep, 1)
        dyn_loss = masked_mean(dyn.clamp_min(rc.free_nats), steps)
        rep_loss = masked_mean(rep.clamp_min(rc.free_nats), steps)
        total = (
            recon_loss
            + reward_loss
            + continue_loss
            + rc.kl_dynamics * dyn_loss
            + rc.kl_representation * rep_loss
        )
        return total, {
            "reconstruction_loss": recon_loss.item(),
            "reward_loss": reward_loss.item(),
            "continue_loss": continue_loss.item(),
            "kl": masked_mean(dyn, steps).item(),
        }


def _categorical_kl(p: Tensor, q: Tensor) -> Tensor:
    """KL(p || q) summed over the categoricals: [B, stoch, classes] -> [B]."""
    return (p * (torch.log(p) - torch.log(q))).sum((-2, -1))
