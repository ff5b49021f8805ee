"""Behaviour policies: whatever acts in an env loop (random now; actors and planners later)."""

from mbrl_cli.policies.base import Policy
from mbrl_cli.policies.random import RandomPolicy

__all__ = ["Policy", "RandomPolicy"]
