"""Building blocks shared by the world models: MLPs, ensembles, SimNorm, conv nets."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def mlp(
    sizes: list[int], activation: type[nn.Module] = nn.ELU, norm: bool = False
) -> nn.Sequential:
    """Linear layers with LayerNorm+activation between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            if norm:
                layers.append(nn.LayerNorm(fan_out))
            layers.append(activation())
    return nn.Sequential(*layers)


class SimNorm(nn.Module):
    """TD-MPC2's simplicial normalization: softmax over groups of `group` entries, which
    keeps latents bounded and stops the dynamics from drifting over long rollouts.

    The groups are strided: entry i of a D-vector belongs to group i mod (D / group), so
    every reduction runs down contiguous rows. Groups of consecutive entries (TD-MPC2's
    layout) reduce over an innermost axis of 8, which costs 4x as much on a CPU and made
    SimNorm as slow as the matmul before it. Fed by a linear layer, which order the groups
    take is a permutation of the layer's rows: the same model. An input whose consecutive
    entries belong together (a conv map's neighbouring cells) says `consecutive_input`, and
    is regrouped first; the output is in the strided order either way.
    """

    def __init__(self, group: int = 8, consecutive_input: bool = False) -> None:
        super().__init__()
        self.group = group
        self.consecutive_input = consecutive_input

    def forward(self, x: Tensor) -> Tensor:
        lead, dim = x.shape[:-1], x.shape[-1]
        if self.consecutive_input:
            x = x.reshape(*lead, dim // self.group, self.group).transpose(-1, -2)
        groups = x.reshape(*lead, self.group, dim // self.group)
        groups = (groups - groups.amax(-2, keepdim=True)).exp()
        return (groups / groups.sum(-2, keepdim=True)).reshape(*lead, dim)


Members = int | Tensor | None  # all members, the first n, or these indices


def some_members(stacked: Tensor, members: Members) -> Tensor:
    """The rows of a per-member tensor [E, ...] that `members` names."""
    if members is None:
        return stacked
    return stacked[:members] if isinstance(members, int) else stacked[members]


class EnsembleLinear(nn.Module):
    """E independent linear layers applied as one batched matmul: input [E, B, in].

    With `spectral_norm`, each member's weight is divided by its largest singular value,
    estimated by one power iteration per training step (Miyato et al.), which bounds
    the layer's Lipschitz constant by 1 and so the model's jaggedness.
    """

    def __init__(
        self, members: int, fan_in: int, fan_out: int, spectral_norm: bool = False
    ) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(fan_in)
        self.weight = nn.Parameter(torch.empty(members, fan_in, fan_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.zeros(members, 1, fan_out))
        self.spectral_norm = spectral_norm
        if spectral_norm:
            self.register_buffer("_u", F.normalize(torch.randn(members, fan_out), dim=-1))

    def effective_weight(self) -> Tensor:
        if not self.spectral_norm:
            return self.weight
        w = self.weight  # [E, in, out]
        u = self._u
        if self.training:
            with torch.no_grad():
                v = F.normalize(torch.einsum("eio,eo->ei", w, u), dim=-1)
                u = F.normalize(torch.einsum("eio,ei->eo", w, v), dim=-1)
                self._u.copy_(u)
        v = F.normalize(torch.einsum("eio,eo->ei", w, u.detach()), dim=-1).detach()
        sigma = torch.einsum("eo,eio,ei->e", u.detach(), w, v)
        return w / sigma.clamp_min(1e-6)[:, None, None]

    def forward(self, x: Tensor, frozen: bool = False, members: Members = None) -> Tensor:
        """`frozen`: detached weights, so gradients reach the input only. `members`: the
        first that many members only, or those indices (x [members, B, in])."""
        bias, weight = self.bias, self.effective_weight()
        if frozen:
            bias, weight = bias.detach(), weight.detach()
        return torch.baddbmm(some_members(bias, members), x, some_members(weight, members))


class EnsembleMLP(nn.Module):
    """E independent MLPs run as batched matmuls: input [E, B, in] -> [E, B, out].

    With `norm`, each hidden layer is followed by a per-member LayerNorm (TD-MPC2's Q
    layers: Linear, LayerNorm, Mish), which keeps TD-trained heads from extrapolating
    wildly off the data."""

    def __init__(
        self, members: int, sizes: list[int], spectral_norm: bool = False, norm: bool = False
    ) -> None:
        super().__init__()
        self.members = members
        self.layers = nn.ModuleList(
            EnsembleLinear(members, a, b, spectral_norm)
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        hidden = sizes[1:-1]
        self.norm_weight = nn.ParameterList(
            nn.Parameter(torch.ones(members, 1, width)) for width in (hidden if norm else [])
        )
        self.norm_bias = nn.ParameterList(
            nn.Parameter(torch.zeros(members, 1, width)) for width in (hidden if norm else [])
        )

    def forward(self, x: Tensor, frozen: bool = False, members: Members = None) -> Tensor:
        """`frozen` runs on detached weights: gradients reach the input only (a critic
        that an actor climbs without moving it). `members`: run the first that many only,
        or those indices, x [members, B, in] (where the full ensemble's is not needed)."""
        for i, layer in enumerate(self.layers):
            x = layer(x, frozen, members)
            if i < len(self.layers) - 1:
                if self.norm_weight:
                    weight = some_members(self.norm_weight[i], members)
                    bias = some_members(self.norm_bias[i], members)
                    if frozen:
                        weight, bias = weight.detach(), bias.detach()
                    x = torch.addcmul(bias, F.layer_norm(x, x.shape[-1:]), weight)
                x = F.silu(x)
        return x


class ConvEncoder(nn.Module):
    """64x64 uint8 frames (3 channels per stacked frame) -> a feature vector (4 stride-2
    convs, DreamerV1 shape)."""

    def __init__(self, depth: int, out_dim: int, image_size: int = 64, channels: int = 3) -> None:
        super().__init__()
        chans = [channels, depth, 2 * depth, 4 * depth, 8 * depth]
        layers: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(a, b, 4, stride=2, padding=1), nn.SiLU()]
        self.net = nn.Sequential(*layers, nn.Flatten())
        side = image_size // 16
        self.out = nn.Linear(8 * depth * side * side, out_dim)

    def forward(self, frames: Tensor) -> Tensor:
        lead = frames.shape[:-3]
        x = frames.reshape(-1, *frames.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        return self.out(self.net(x)).reshape(*lead, -1)


class ShiftedConvEncoder(nn.Module):
    """TD-MPC2's pixel encoder: 64x64 frames -> conv features that *are* the latent (no
    linear layer; SimNorm after it turns each channel's 8 neighbouring cells into a
    spatial softmax, so a latent group says where in the frame something is). Training
    batches are shifted by up to `shift` pixels (replicate padding, one random offset per
    frame), the augmentation that keeps a small pixel dataset from being memorized."""

    def __init__(
        self, latent_dim: int, image_size: int = 64, channels: int = 3, shift: int = 3
    ) -> None:
        super().__init__()
        width = 32
        side = image_size
        for kernel, stride in [(7, 2), (5, 2), (3, 2), (3, 1)]:
            side = (side - kernel) // stride + 1
        if side < 1 or latent_dim % (side * side):
            raise ValueError(
                f"model.latent_dim must be a multiple of {side * side} for this pixel encoder "
                f"({image_size}x{image_size} frames end as {side}x{side} feature maps)"
            )
        self.shift = shift
        self.net = nn.Sequential(
            nn.Conv2d(channels, width, 7, stride=2),
            nn.ReLU(),
            nn.Conv2d(width, width, 5, stride=2),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(width, latent_dim // (side * side), 3, stride=1),
            nn.Flatten(),
        )

    def _shifted(self, x: Tensor) -> Tensor:
        n, _, h, w = x.shape
        padded = F.pad(x, (self.shift,) * 4, mode="replicate")
        offsets = torch.randint(0, 2 * self.shift + 1, (2, n, 1), device=x.device)
        rows = offsets[0] + torch.arange(h, device=x.device)  # [n, h]
        cols = offsets[1] + torch.arange(w, device=x.device)  # [n, w]
        batch = torch.arange(n, device=x.device)[:, None, None]
        # advanced indices around a slice: the result is [n, h, w, C]
        return padded[batch, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)

    def forward(self, frames: Tensor) -> Tensor:
        lead = frames.shape[:-3]
        x = frames.reshape(-1, *frames.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        if self.training and self.shift:
            x = self._shifted(x)
        return self.net(x).reshape(*lead, -1)


class ConvDecoder(nn.Module):
    """A feature vector -> a 64x64 frame (3 channels per stacked frame) in [0, 1]: the
    mirror of the encoder."""

    def __init__(self, in_dim: int, depth: int, image_size: int = 64, channels: int = 3) -> None:
        super().__init__()
        self.side = image_size // 16
        self.depth = depth
        self.inp = nn.Linear(in_dim, 8 * depth * self.side * self.side)
        chans = [8 * depth, 4 * depth, 2 * depth, depth]
        layers: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.ConvTranspose2d(a, b, 4, stride=2, padding=1), nn.SiLU()]
        layers.append(nn.ConvTranspose2d(depth, channels, 4, stride=2, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, features: Tensor) -> Tensor:
        lead = features.shape[:-1]
        x = self.inp(features.reshape(-1, features.shape[-1]))
        x = x.view(-1, 8 * self.depth, self.side, self.side)
        frames = self.net(x).permute(0, 2, 3, 1) + 0.5
        return frames.reshape(*lead, *frames.shape[1:])


def frames_to_unit(frames: Tensor) -> Tensor:
    return frames.float() / 255.0


LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


def squashed_gaussian(params: Tensor, sample: bool) -> tuple[Tensor, Tensor]:
    """A tanh-squashed Gaussian from [mean, raw log-std] -> (action in [-1, 1], log-prob).
    Sampling is reparameterized, so gradients reach the network that made `params`."""
    mean, log_std = params.chunk(2, dim=-1)
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
    eps = torch.randn_like(mean) if sample else torch.zeros_like(mean)
    action = torch.tanh(mean + eps * log_std.exp())
    log_prob = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    return action, log_prob - torch.log((1 - action**2).clamp_min(1e-6)).sum(-1)


def symlog(x: Tensor) -> Tensor:
    """sign(x) log(1 + |x|): regression targets of any scale land in a narrow range."""
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: Tensor) -> Tensor:
    return torch.sign(x) * torch.expm1(x.abs())


SYMLOG_BINS_RANGE = 10.0  # TD-MPC2's: bins on [-10, 10] in symlog space (|x| up to ~2e4)


def bin_values(bins: int) -> Tensor:
    """The symlog-space value of each bin of a discrete regression head."""
    return torch.linspace(-SYMLOG_BINS_RANGE, SYMLOG_BINS_RANGE, bins)


def two_hot(x: Tensor, values: Tensor) -> Tensor:
    """Symlog-space targets [...] -> [..., K]: the weight split between the two bins around
    each target (clamped to the range), so the encoding's mean is the target itself."""
    bins = values.shape[0]
    width = (values[-1] - values[0]) / (bins - 1)
    position = ((x.clamp(values[0], values[-1]) - values[0]) / width).clamp(0, bins - 1)
    low = position.floor().clamp(max=bins - 2)
    upper = position - low  # in [0, 1]
    encoded = torch.zeros(*x.shape, bins, device=x.device, dtype=x.dtype)
    encoded.scatter_(-1, low.long()[..., None], (1 - upper)[..., None])
    encoded.scatter_add_(-1, low.long()[..., None] + 1, upper[..., None])
    return encoded


def bins_mean(logits: Tensor, values: Tensor) -> Tensor:
    """[..., K] logits -> the symlog-space value they predict, [...]."""
    return (logits.softmax(-1) * values).sum(-1)


def two_hot_loss(logits: Tensor, target: Tensor, values: Tensor) -> Tensor:
    """Cross-entropy of [..., K] logits against symlog-space targets [...] -> [...]."""
    return -(two_hot(target, values) * logits.log_softmax(-1)).sum(-1)
