"""The stages of mbrl. Importing this package registers every stage."""

from mbrl_cli.stages import collect, dream, evaluate, fit_model  # noqa: F401  (registration)
from mbrl_cli.stages.registry import STAGES, StageDef

__all__ = ["STAGES", "StageDef"]
