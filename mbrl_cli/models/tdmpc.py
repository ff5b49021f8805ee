"""`tdmpc`: a TD-MPC2-style latent model, trained jointly over a short horizon.

encoder (MLP for state, CNN for pixels) -> SimNorm latent z; dynamics d(z, a) -> z';
reward R(z, a); an ensemble of Q(z, a) with slow targets (two sampled for the min) and,
as TD-MPC2's, a LayerNorm after each hidden layer (`q_norm`);
a tanh-Gaussian policy prior pi(z). Losses over H steps, weighted rho^t: latent
consistency with the encoder of the real next observation, reward regression, TD
targets for Q (one-step, or lambda-returns over the window's real rewards with
`td_lambda`), and a policy that maximizes Q with an entropy bonus. Reward and Q heads
regress in symlog space, so returns of hundreds are learned as fast as rewards of one:
by squared error, or with `bins` as TD-MPC2's discrete heads (a softmax over bins,
cross-entropy against the target's two-hot encoding). TD targets are clamped to the range of
discounted returns that the rewards seen so far allow, so a fast target Q (large `tau`)
cannot run away on its own extrapolation. With `episodic`, a termination head
T(z') learns where episodes end (binary cross-entropy, end windows oversampled): plans
count rewards and the end value only while the episode is predicted to go on. With
`return_floor`, no TD target is below the discounted return that was observed from that
step to the termination that ended its episode: a bound that carries an end a hundred
steps away back at once, where slow targets take a hundred updates per step of it. Windows
run past an episode's end, padded and masked, so a termination sits at every window step
and Q of an encoded state learns the target of the step that ends its episode. (SiLU
stands in for TD-MPC2's Mish: the same shape at a sixth of the CPU cost, which planning
pays often.)
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mbrl_cli.config.schema import ModelConfig
from mbrl_cli.data import Episodes
from mbrl_cli.data.sequences import masked_mean, masked_step_means
from mbrl_cli.envs import EnvSpec
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.models.layers import (
    ConvEncoder,
    EnsembleMLP,
    Members,
    ShiftedConvEncoder,
    SimNorm,
    bin_values,
    bins_mean,
    mlp,
    squashed_gaussian,
    symexp,
    symlog,
    two_hot_loss,
)

TERMINATION_COEF = 1.0  # TD-MPC2's weight of the termination loss


def lambda_returns(rewards: Tensor, next_values: Tensor, discounts: Tensor, lam: float) -> Tensor:
    """G_t = r_t + d_t ((1 - lam) V_{t+1} + lam G_{t+1}) over a window [B, H], G past its
    end being V of its last next state: lam = 0 gives one-step TD targets, lam = 1 the
    window's real rewards then one bootstrap. (A window lies inside one episode: only its
    last step can end it, where d_t is 0.)"""
    if lam == 0.0:
        return rewards + discounts * next_values
    returns, ahead = [], next_values[:, -1]
    for t in reversed(range(rewards.shape[1])):
        ahead = rewards[:, t] + discounts[:, t] * ((1 - lam) * next_values[:, t] + lam * ahead)
        returns.append(ahead)
    return torch.stack(returns[::-1], 1)


class TDMPCModel(WorldModel):
    kind = "tdmpc"
    has_value = True
    has_action_value = True
    has_policy_prior = True
    # A window must lie inside its episode, so without padding a termination is only ever
    # at a window's last step: Q of the encoded state before a fall never sees its target,
    # and the termination head learns "ends come at rollout step H" (measured on
    # InvertedPendulum: 0.97 there, 0.001 one step after the real encoded state).
    pads_episode_ends = True

    def __init__(self, cfg: ModelConfig, spec: EnvSpec) -> None:
        super().__init__()
        tc = cfg.tdmpc
        self.cfg = cfg
        self.latent_dim = cfg.latent_dim
        self.action_dim = spec.action_dim
        self.sequence_length = tc.horizon
        self.pixels = spec.is_pixels
        hidden = [cfg.hidden] * max(cfg.layers - 1, 1)
        latent, act = cfg.latent_dim, spec.action_dim
        spatial = self.pixels and tc.pixel_encoder == "spatial"
        if spatial:
            body: nn.Module = ShiftedConvEncoder(latent, spec.obs_shape[0], spec.obs_shape[-1])
        elif self.pixels:
            body = ConvEncoder(32, latent, spec.obs_shape[0], spec.obs_shape[-1])
        else:
            body = mlp([spec.obs_shape[0], *hidden, latent], nn.SiLU, norm=True)
        # A conv map's groups are neighbouring cells of one channel (consecutive entries).
        self.encoder = nn.Sequential(body, SimNorm(tc.simnorm_group, consecutive_input=spatial))
        self.dynamics = nn.Sequential(
            mlp([latent + act, *hidden, latent], nn.SiLU, norm=True), SimNorm(tc.simnorm_group)
        )
        # One output per head, or (`bins`) the logits of a discrete regression over bins.
        outputs = tc.bins or 1
        self.reward_head = mlp([latent + act, *hidden, outputs], nn.SiLU, norm=True)
        self.pi = mlp([latent, *hidden, 2 * act], nn.SiLU, norm=True)
        self.q = EnsembleMLP(tc.num_q, [latent + act, *hidden, outputs], norm=tc.q_norm)
        self.bins = tc.bins
        if self.bins:  # as TD-MPC2: zero last layers, so every head starts at a uniform 0
            self.register_buffer("bin_values", bin_values(self.bins))
            with torch.no_grad():
                self.reward_head[-1].weight.zero_()
                self.reward_head[-1].bias.zero_()
                self.q.layers[-1].weight.zero_()
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.register_buffer("q_scale", torch.ones(()))
        # The reward range seen in training: no discounted return can leave the range it
        # allows, so TD targets are clamped to it (a fast target Q cannot run away).
        self.register_buffer("reward_low", torch.tensor(float("inf")))
        self.register_buffer("reward_high", torch.tensor(float("-inf")))
        # Observation standardizer (state obs, `normalize_obs`), fixed by the first fit.
        self.normalize_obs = tc.normalize_obs and not self.pixels
        self.squash_obs = tc.squash_obs and not self.pixels
        obs_dim = 0 if self.pixels else spec.obs_shape[0]
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.register_buffer("obs_stats_fixed", torch.tensor(False))
        self.has_continue = tc.episodic
        self.returns_discount = cfg.discount if tc.return_floor else None
        self.end_fraction = tc.end_fraction if tc.episodic else 0.0
        self.termination_head = (
            mlp([latent, *hidden, 1], nn.SiLU, norm=True) if tc.episodic else None
        )

    # -- pieces ---------------------------------------------------------------------
    def _q_out(
        self, z: Tensor, a: Tensor, net: EnsembleMLP | None = None, frozen: bool = False,
        heads: Members = None,
    ) -> Tensor:  # fmt: skip
        """The Q heads' outputs, [num_q, B, 1] or (`bins`) [num_q, B, bins] logits (the
        first `heads` of them only, or those indices, where given)."""
        x = torch.cat([z, a], dim=-1)
        net = net or self.q
        heads_run = self.cfg.tdmpc.num_q if heads is None else heads
        count = heads_run if isinstance(heads_run, int) else len(heads_run)
        return net(x.expand(count, *x.shape), frozen, heads)

    def _symlog_value(self, out: Tensor) -> Tensor:
        """A head's outputs [..., 1 or bins] -> its prediction in symlog space [...]."""
        return bins_mean(out, self.bin_values) if self.bins else out[..., 0]

    def _symlog_error(self, out: Tensor, target: Tensor) -> Tensor:
        """A head's loss against symlog-space targets, per prediction: squared error, or
        (`bins`) cross-entropy against the targets' two-hot encoding."""
        if self.bins:
            return two_hot_loss(out, target, self.bin_values)
        return (out[..., 0] - target) ** 2

    def _q_raw(
        self, z: Tensor, a: Tensor, net: EnsembleMLP | None = None, frozen: bool = False,
        heads: Members = None,
    ) -> Tensor:  # fmt: skip
        """Q heads in symlog space, [num_q, B]: returns of any scale regress alike."""
        return self._symlog_value(self._q_out(z, a, net, frozen, heads))

    def _q_all(
        self, z: Tensor, a: Tensor, net: EnsembleMLP | None = None, frozen: bool = False,
        heads: Members = None,
    ) -> Tensor:  # fmt: skip
        return symexp(self._q_raw(z, a, net, frozen, heads))

    def _pi(self, z: Tensor, sample: bool) -> tuple[Tensor, Tensor]:
        return squashed_gaussian(self.pi(z), sample)

    @torch.no_grad()
    def _bounded(self, td_target: Tensor, rewards: Tensor) -> Tensor:
        """Clamps targets to [min(lo, lo/(1-g)), max(hi, hi/(1-g))] of the rewards seen."""
        low = torch.minimum(self.reward_low, rewards.min())
        high = torch.maximum(self.reward_high, rewards.max())
        if self.training:
            self.reward_low.copy_(low)
            self.reward_high.copy_(high)
        if self.cfg.discount >= 1.0:
            return td_target
        horizon_sum = 1.0 / (1.0 - self.cfg.discount)
        return td_target.clamp(
            torch.minimum(low, low * horizon_sum), torch.maximum(high, high * horizon_sum)
        )

    def _encode(self, obs: Tensor) -> Tensor:
        if self.pixels:
            return self.encoder(obs)
        obs = obs.float()
        if self.normalize_obs:
            obs = (obs - self.obs_mean) / self.obs_std
        if self.squash_obs:
            obs = symlog(obs)
        return self.encoder(obs)

    # -- the world-model interface --------------------------------------------------
    def initial_latent(self, obs: Tensor) -> Tensor:
        return self._encode(obs)

    def imagine_step(self, latent: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        x = torch.cat([latent, action], dim=-1)
        return self.dynamics(x), symexp(self._symlog_value(self.reward_head(x)))

    def continue_prob(self, latent: Tensor) -> Tensor:
        if self.termination_head is None:
            return super().continue_prob(latent)
        return torch.sigmoid(-self.termination_head(latent)[:, 0])

    def value(self, latent: Tensor) -> Tensor:
        action, _ = self._pi(latent, sample=False)
        return self._q_all(latent, action).mean(0)

    def action_value(self, latent: Tensor, action: Tensor) -> Tensor:
        """The mean of the first two Q heads, as TD-MPC2 plans on the mean of two: a
        plan's H in-horizon estimates (`plan.value_at=every_step`) then cost the model
        two heads at each step, not all of them."""
        return self._q_all(latent, action, heads=2).mean(0)

    def policy_prior(self, latent: Tensor, *, sample: bool = True) -> Tensor:
        return self._pi(latent, sample)[0]

    # -- learning -------------------------------------------------------------------
    def loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        tc, gamma = self.cfg.tdmpc, self.cfg.discount
        obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
        not_done = 1.0 - batch["terminated"].float()
        horizon = actions.shape[1]
        # Windows that run past an episode's end (padded): the steps after it count for
        # nothing. A batch without one takes the plain means (the same numbers as before).
        mask = batch.get("mask")
        steps = None if mask is None or bool(mask.all()) else mask.float()  # [B, H]
        with torch.no_grad():
            targets_z = self._encode(obs[:, 1:].flatten(0, 1)).unflatten(
                0, obs.shape[:1] + (horizon,)
            )
            next_a, _ = self._pi(targets_z.flatten(0, 1), sample=True)
            # TD-MPC2's target: the least of a random pair of target heads (only those run)
            pick = torch.randperm(tc.num_q, device=next_a.device)[:2]
            q_next = self._q_all(targets_z.flatten(0, 1), next_a, self.q_target, heads=pick)
            v_next = q_next.min(0).values.unflatten(0, (obs.shape[0], horizon))
            seen = rewards if steps is None else rewards[steps > 0]
            td_target = self._bounded(
                lambda_returns(rewards, v_next, gamma * not_done, tc.td_lambda), seen
            )
            if "returns" in batch:  # the return observed to a termination bounds Q below
                td_target = torch.fmax(td_target, batch["returns"])
        # Only the dynamics step by step; the heads read every step's latent in one call each.
        z = self.initial_latent(obs[:, 0])
        zs = [z]
        for t in range(horizon):
            z = self.dynamics(torch.cat([z, actions[:, t]], dim=-1))
            zs.append(z)
        before = torch.stack(zs[:-1], 1)  # [B, H, D]: z_t, from which a_t is taken
        after = torch.stack(zs[1:], 1)  # [B, H, D]: z_t+1 as the dynamics predict it
        inputs = torch.cat([before, actions], dim=-1)
        weights = tc.rho ** torch.arange(horizon, device=z.device, dtype=z.dtype)
        q_out = self._q_out(before.flatten(0, 1), actions.flatten(0, 1)).unflatten(
            1, before.shape[:2]
        )
        q_err = self._symlog_error(q_out, symlog(td_target))  # [num_q, B, H]
        value_loss = (weights * masked_step_means(q_err, steps)).sum()
        z_err = ((after - targets_z) ** 2).mean(-1)  # [B, H]
        consistency = (weights * masked_step_means(z_err, steps)).sum()
        reward_err = self._symlog_error(self.reward_head(inputs), symlog(rewards))
        reward_loss = (weights * masked_step_means(reward_err, steps)).sum()
        end_loss = 0.0
        if self.termination_head is not None:
            end_logit = self.termination_head(after)[..., 0]
            ended = batch["terminated"].float()
            end_err = F.binary_cross_entropy_with_logits(end_logit, ended, reduction="none")
            end_loss = masked_step_means(end_err, steps).sum()
        # Policy prior: maximize Q (scaled by its running range) plus entropy, on detached
        # latents, through detached Q weights so only pi learns from this term.
        pz = before.detach().flatten(0, 1)
        pi_a, log_prob = self._pi(pz, sample=True)
        q_pi = self._q_all(pz, pi_a, frozen=True).mean(0)
        real_pz = None if steps is None else steps.flatten()
        if self.training:
            seen_q = q_pi if real_pz is None else q_pi[real_pz > 0]
            q_range = torch.quantile(seen_q, 0.95) - torch.quantile(seen_q, 0.05)
            self.q_scale.lerp_(q_range.detach().clamp_min(1.0), 0.01)
        pi_loss = masked_mean(-(q_pi / self.q_scale) + tc.entropy_coef * log_prob, real_pz)
        total = (
            tc.consistency_coef * consistency
            + tc.reward_coef * reward_loss
            + tc.value_coef * value_loss
            + TERMINATION_COEF * end_loss
            + pi_loss
        ) / horizon
        # Over every target latent of the batch: a batch of one window has a spread too.
        spread = targets_z.flatten(0, 1).var(0, correction=0).mean().clamp_min(1e-8)
        parts = {"termination_loss": end_loss.item() / horizon} if self.termination_head else {}
        return total, {
            **parts,
            "consistency_loss": consistency.item() / horizon,
            # The same error relative to how spread out the latents are: a raw error can
            # shrink by collapsing every latent onto one point.
            "consistency_relative": consistency.item() / horizon / spread.item(),
            "reward_loss": reward_loss.item() / horizon,
            "value_loss": value_loss.item() / horizon,
            "pi_loss": pi_loss.item(),
        }

    @torch.no_grad()
    def prepare_fit(self, episodes: Episodes) -> None:
        """Fixes the standardizer on the first fit: later fits see the same encoder inputs."""
        if not self.normalize_obs or bool(self.obs_stats_fixed) or not len(episodes):
            return
        obs = torch.as_tensor(episodes.flat()["observations"], dtype=torch.float32)
        self.obs_mean.copy_(obs.mean(0))
        self.obs_std.copy_(obs.std(0).clamp_min(1e-3))
        self.obs_stats_fixed.fill_(True)

    @torch.no_grad()
    def after_update(self) -> None:
        tau = self.cfg.tdmpc.tau
        for target, source in zip(self.q_target.parameters(), self.q.parameters(), strict=True):
            target.lerp_(source, tau)
