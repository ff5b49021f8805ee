"""The one package that talks to MLflow. Stages only see a `RunLog` handle; the rest of
the code reads runs as `RunRecord`s and names tags through `tracking.tags`."""

from mbrl_cli.tracking.records import MetricPoint, RunRecord
from mbrl_cli.tracking.store import RunLog, TrackingStore, default_tracking_uri

__all__ = ["MetricPoint", "RunLog", "RunRecord", "TrackingStore", "default_tracking_uri"]
