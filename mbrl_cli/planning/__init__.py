"""Sampling-based planning (MPPI, CEM) in the latent space of any world model."""

from mbrl_cli.planning.planner import Plan, Planner, TrajectoryScorer

__all__ = ["Plan", "Planner", "TrajectoryScorer"]
