"""Pipelines: ordered stages with a loop block for online learning, tracked in MLflow."""
