"""`device=auto` picks CUDA when present; asking for CUDA without it is a config error."""

from __future__ import annotations

import torch

from mbrl_cli.errors import UserError


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("device: cuda was asked for, but torch sees no CUDA device")
    return torch.device(name)
