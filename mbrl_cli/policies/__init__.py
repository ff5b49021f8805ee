"""Behaviour policies: whatever acts in an env loop (random, planners, trained actors)."""

from mbrl_cli.policies.base import BatchPolicy, Policy
from mbrl_cli.policies.random import RandomPolicy

__all__ = ["BatchPolicy", "Policy", "RandomPolicy"]
