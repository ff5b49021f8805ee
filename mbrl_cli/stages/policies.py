"""Builds the behaviour policy a stage's config names, from what the loop state holds."""

from __future__ import annotations

import numpy as np

from mbrl_cli.errors import UserError
from mbrl_cli.pipeline.context import StageContext
from mbrl_cli.policies import Policy, RandomPolicy


def build_policy(ctx: StageContext, name: str, rng: np.random.Generator) -> Policy:
    if name == "random":
        return RandomPolicy(ctx.spec.action_dim, rng)
    raise UserError(f"{ctx.stage}.policy: policy '{name}' is not available")
