"""The stages of mbrl. Importing this package registers every stage."""

from mbrl_cli.stages import (  # noqa: F401  (registration)
    collect,
    dream,
    evaluate,
    fit_model,
    plan,
    train_actor,
)
from mbrl_cli.stages.registry import STAGES, StageDef

__all__ = ["STAGES", "StageDef"]
