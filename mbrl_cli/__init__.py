"""mbrl: learn a world model of a robot task, then act inside it; every run tracked in MLflow."""

__version__ = "0.1.0"
