"""The one package that talks to MLflow. Stages only see a `RunLog` handle."""

from mbrl_cli.tracking.store import RunLog, TrackingStore, default_tracking_uri

__all__ = ["RunLog", "TrackingStore", "default_tracking_uri"]
