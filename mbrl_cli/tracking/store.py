"""MLflow store access: experiments, (nested) runs, batched metrics, artifacts, URIs.

Only this module imports mlflow. Runs are driven through `MlflowClient` rather than the
fluent API so that a pipeline can hold its parent run and several stage runs open at
once, and so that nothing global leaks between runs in one process.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from mbrl_cli.errors import UserError

DEFAULT_STORE_DIR = Path("runs")
MAX_METRICS_PER_BATCH = 1000
FLUSH_EVERY_S = 15.0  # so that the MLflow UI shows a long run's progress as it goes
MAX_PARAMS_PER_BATCH = 100
MAX_PARAM_CHARS = 6000
FINISHED, FAILED, KILLED = "FINISHED", "FAILED", "KILLED"


def default_tracking_uri() -> str:
    """`sqlite:///runs/mlflow.db` under the current directory (absolute, for subprocesses)."""
    return f"sqlite:///{(DEFAULT_STORE_DIR / 'mlflow.db').resolve()}"


def _is_local_store(uri: str) -> bool:
    return uri.startswith("sqlite:")


class RunLog:
    """One MLflow run: params, tags, batched metrics, artifacts; finished exactly once."""

    def __init__(self, store: TrackingStore, run_id: str, name: str) -> None:
        self.store = store
        self.run_id = run_id
        self.name = name
        self.last_metrics: dict[str, float] = {}
        self.artifacts: dict[str, str] = {}
        self._pending: list[Any] = []
        self._flushed_at = time.monotonic()
        self.status: str | None = None

    # -- values -------------------------------------------------------------------
    def log_params(self, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k, _param_text(v)) for k, v in params.items()]
        for start in range(0, len(items), MAX_PARAMS_PER_BATCH):
            self.store.client.log_batch(
                self.run_id, params=items[start : start + MAX_PARAMS_PER_BATCH]
            )

    def set_tags(self, tags: dict[str, Any]) -> None:
        from mlflow.entities import RunTag

        self.store.client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Buffered; sent in batches (one log_batch call is ~60x cheaper than one per value)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        for key, value in metrics.items():
            self._pending.append(Metric(key, float(value), now, int(step)))
            self.last_metrics[key] = float(value)
        stale = time.monotonic() - self._flushed_at > FLUSH_EVERY_S
        if stale or len(self._pending) >= MAX_METRICS_PER_BATCH:
            self.flush()

    def flush(self) -> None:
        self._flushed_at = time.monotonic()
        while self._pending:
            batch = self._pending[:MAX_METRICS_PER_BATCH]
            self.store.client.log_batch(self.run_id, metrics=batch)
            del self._pending[: len(batch)]

    # -- artifacts ----------------------------------------------------------------
    def log_artifact_dir(self, local_dir: Path, name: str) -> str:
        """Logs a folder as artifact `name`; returns its `runs:/<id>/<name>` URI."""
        self.store.client.log_artifacts(self.run_id, str(local_dir), artifact_path=name)
        uri = f"runs:/{self.run_id}/{name}"
        self.artifacts[name] = uri
        return uri

    def log_file(self, local_file: Path, folder: str | None = None) -> str:
        self.store.client.log_artifact(self.run_id, str(local_file), artifact_path=folder)
        rel = f"{folder}/{local_file.name}" if folder else local_file.name
        return f"runs:/{self.run_id}/{rel}"

    def log_text(self, text: str, file_name: str) -> None:
        self.store.client.log_text(self.run_id, text, file_name)

    def scratch_dir(self) -> Path:
        """A temporary folder to write artifacts into before logging them."""
        return Path(tempfile.mkdtemp(prefix="artifact-", dir=self.store.scratch))

    # -- end ------------------------------------------------------------------------
    def finish(self, status: str = FINISHED) -> None:
        if self.status is not None:
            return
        try:
            self.flush()
        finally:
            self.store.client.set_terminated(self.run_id, status=status)
            self.status = status


def _param_text(value: Any) -> str:
    text = (
        "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
    )
    return text[:MAX_PARAM_CHARS]


class TrackingStore:
    """An MLflow tracking store: the default sqlite file under `runs/`, or an http server."""

    def __init__(self, tracking_uri: str | None = None) -> None:
        # MLflow prints run URLs to stdout for http stores; stdout is for scripts here.
        os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
        from mlflow.tracking import MlflowClient

        self.uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or default_tracking_uri()
        if self.uri.startswith("sqlite:///"):
            Path(self.uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        self.client = MlflowClient(tracking_uri=self.uri)
        self.scratch = tempfile.mkdtemp(prefix="mbrl-")

    def close(self) -> None:
        shutil.rmtree(self.scratch, ignore_errors=True)

    def experiment_id(self, name: str) -> str:
        found = self.client.get_experiment_by_name(name)
        if found is not None:
            return found.experiment_id
        location = None
        if _is_local_store(self.uri):
            db_dir = Path(self.uri.removeprefix("sqlite:///")).parent
            location = (db_dir / "artifacts" / name).resolve().as_uri()
        try:
            return self.client.create_experiment(name, artifact_location=location)
        except Exception:  # another process created it first
            found = self.client.get_experiment_by_name(name)
            if found is None:
                raise
            return found.experiment_id

    def start_run(
        self,
        experiment_id: str,
        name: str,
        *,
        parent: RunLog | None = None,
        tags: dict[str, Any] | None = None,
    ) -> RunLog:
        all_tags = {str(k): str(v) for k, v in (tags or {}).items()}
        if parent is not None:
            all_tags["mlflow.parentRunId"] = parent.run_id
        run = self.client.create_run(experiment_id, run_name=name, tags=all_tags)
        return RunLog(self, run.info.run_id, name)

    def run_status(self, run_id: str) -> str:
        return self.client.get_run(run_id).info.status

    def fetch_artifact(self, uri: str) -> Path:
        """A local path for an input: `runs:/<id>/<path>`, any MLflow artifact URI, or a file."""
        if "://" not in uri and not uri.startswith("runs:/"):
            path = Path(uri)
            if not path.exists():
                raise UserError(f"input not found: {uri}")
            return path
        from mlflow.artifacts import download_artifacts
        from mlflow.exceptions import MlflowException

        destination = tempfile.mkdtemp(prefix="input-", dir=self.scratch)
        try:
            local = download_artifacts(
                artifact_uri=uri, dst_path=destination, tracking_uri=self.uri
            )
        except (MlflowException, OSError) as exc:
            first_line = (
                str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            )
            raise UserError(f"artifact not found: {uri} ({first_line[:200]})") from None
        path = Path(local)
        if not path.exists() or (path.is_dir() and not any(path.iterdir())):
            raise UserError(f"artifact not found: {uri}")
        return path
