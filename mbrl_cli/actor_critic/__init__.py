"""Dreamer's actor-critic, trained only on imagined rollouts of any world model."""
