"""Sweeps: a grid of overrides run as child pipeline runs of one parent run, by an executor."""
