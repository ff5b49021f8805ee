"""MLflow store access: experiments, (nested) runs, batched metrics, artifacts, URIs.

Only this module imports mlflow. Runs are driven through `MlflowClient` rather than the
fluent API so that a pipeline can hold its parent run and several stage runs open at
once, and so that nothing global leaks between runs in one process.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mbrl_cli.errors import UserError, cause
from mbrl_cli.tracking import tags as tag
from mbrl_cli.tracking.records import MetricPoint, RunRecord, run_record

DEFAULT_STORE_DIR = Path("runs")
MAX_METRICS_PER_BATCH = 1000
FLUSH_EVERY_S = 15.0  # so that the MLflow UI shows a long run's progress as it goes
MAX_PARAMS_PER_BATCH = 100
SAMPLING_INTERVAL_ENV = "MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL"
MAX_PARAM_CHARS = 6000
FINISHED, FAILED, KILLED = "FINISHED", "FAILED", "KILLED"


def default_tracking_uri() -> str:
    """`sqlite:///runs/mlflow.db` under the current directory (absolute, for subprocesses)."""
    return f"sqlite:///{(DEFAULT_STORE_DIR / 'mlflow.db').resolve()}"


def _is_local_store(uri: str) -> bool:
    return uri.startswith("sqlite:")


RUN_ID_CHARS = 32
MIN_PREFIX = 6
KNOWN_SCHEMES = ("sqlite", "http", "https", "postgresql", "mysql", "mssql", "databricks")
SERVER_TRIES = 3
SERVER_TIMEOUT_S = 4.0


SCRATCH_PREFIX = "mbrl-"


def _remove_dead_scratch() -> None:
    """Scratch folders of mbrl processes that died without removing theirs (a SIGKILL)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*-*"):
        pid = folder.name.removeprefix(SCRATCH_PREFIX).split("-", 1)[0]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except PermissionError:  # another user's live process
            pass


def _check_local_store(db: Path) -> None:
    """A sqlite store's file and folder must be a writable file and folder."""
    folder = db.parent
    for parent in (folder, *folder.parents):
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"tracking store {db}: {parent} is a file, not a folder")
            try:  # a real write: permission bits say nothing to root or of a read-only mount
                tempfile.TemporaryFile(dir=parent).close()
            except OSError as exc:
                raise UserError(
                    f"tracking store {db}: the folder {parent} is not writable "
                    f"({exc.strerror or exc})"
                ) from None
            break
    if db.exists() and not (db.is_file() and os.access(db, os.R_OK | os.W_OK)):
        raise UserError(f"tracking store {db} is not a writable file")


def _wait_for_server(uri: str) -> None:
    """A tracking server that does not answer fails the command in seconds, naming it; one
    that is merely slow gets a few tries, each said on stderr."""
    import urllib.error
    import urllib.request

    url = uri.rstrip("/") + "/health"
    problem = ""
    for attempt in range(1, SERVER_TRIES + 1):
        try:
            with urllib.request.urlopen(url, timeout=SERVER_TIMEOUT_S):
                return
        except urllib.error.HTTPError:
            return  # it answers (a server without /health, or behind a proxy)
        except (OSError, ValueError) as exc:
            problem = str(getattr(exc, "reason", exc))[:120]
        if attempt < SERVER_TRIES:
            print(f"tracking server {uri} does not answer ({problem}); "
                  f"trying again ({attempt + 1}/{SERVER_TRIES})", file=sys.stderr)  # fmt: skip
            time.sleep(1.0)
    raise UserError(f"tracking server {uri} does not answer ({problem}): is it running?")


LOCK_RETRIES = 40
LOCK_BACKOFF_S = (0.05, 2.0)
RACE_RETRIES = 3  # attempts at an insert that lost a race (a real duplicate fails each time)


def _is_lock_error(exc: BaseException) -> bool:
    text = str(exc).lower()
    return "database is locked" in text or "database table is locked" in text


def _lost_insert_race(exc: BaseException) -> bool:
    """Two writers inserting the same shared row at once: two sweep trials logging the one
    dataset they share as an input. The loser's transaction is rolled back whole, and its
    retry finds the winner's row and links to it."""
    text = str(exc).lower()
    return any(m in text for m in ("unique constraint", "duplicate key", "duplicate entry"))


class _RetryingClient:
    """MlflowClient whose calls wait out sqlite's writer lock: several `mbrl run` processes
    (or sweep workers) share one sqlite file, and a writer that finds it locked retries
    with backoff instead of losing the values it was logging. A lost race to insert a
    shared row is retried too, a few times (a real duplicate fails the same way again)."""

    def __init__(self, client: Any) -> None:
        self._client = client
        self.seconds = 0.0  # wall time spent in MLflow calls, for a run's time budget

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._client, name)
        if not callable(attr):
            return attr

        def call(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return self._with_retries(attr, args, kwargs)
            finally:
                self.seconds += time.perf_counter() - started

        return call

    @staticmethod
    def _with_retries(attr: Any, args: tuple, kwargs: dict) -> Any:
        delay = LOCK_BACKOFF_S[0]
        for attempt in range(LOCK_RETRIES):
            try:
                return attr(*args, **kwargs)
            except Exception as exc:
                race = _lost_insert_race(exc) and attempt < RACE_RETRIES - 1
                if not (_is_lock_error(exc) or race) or attempt == LOCK_RETRIES - 1:
                    raise
                time.sleep(delay)
                delay = min(delay * 2, LOCK_BACKOFF_S[1])
        raise AssertionError("unreachable")


@contextmanager
def _file_lock(path: Path):
    """An exclusive lock across processes (creating a fresh sqlite store is not safe to race)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


SCHEMA_CACHE = "MBRL_CACHE_DIR"  # where the migrated empty store is kept (default ~/.cache/mbrl)


def _cache_dir() -> Path:
    if os.environ.get(SCHEMA_CACHE):
        return Path(os.environ[SCHEMA_CACHE])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mbrl"


def _schema_template() -> Path | None:
    """An empty sqlite store at this mlflow's schema, migrated once per machine and schema.

    MLflow builds a new sqlite store by running every schema migration in turn (about 2 s
    more than a copy here, on every new store); a copy takes milliseconds. The
    copy holds tables only: MLflow adds the default experiment, with the new store's own
    artifact folder, when it opens it. None when the cache cannot be written or this mlflow
    lacks the initializer (the store is then migrated the usual way). The file is named
    by mlflow's version and its set of migrations, so another build never reuses it."""
    import hashlib

    import mlflow
    import sqlalchemy

    migrations = Path(mlflow.__file__).parent / "store" / "db_migrations" / "versions"
    names = sorted(p.name for p in migrations.glob("*.py")) if migrations.is_dir() else []
    schema = hashlib.sha256("\n".join(names).encode()).hexdigest()[:12]
    template = _cache_dir() / f"mlflow-{mlflow.__version__}-{schema}.db"
    if template.is_file():
        return template
    try:
        from mlflow.store.db.utils import _initialize_tables

        with _file_lock(template.with_name(template.name + ".lock")):
            if not template.is_file():
                partial = template.with_name(f"{template.name}.{os.getpid()}.partial")
                engine = sqlalchemy.create_engine(f"sqlite:///{partial}")
                try:
                    _initialize_tables(engine)
                    os.replace(partial, template)
                finally:
                    engine.dispose()
                    partial.unlink(missing_ok=True)
    except Exception:  # an unwritable cache, another mlflow: migrate in place instead
        return None
    return template


def _create_from_template(db: Path) -> None:
    """A new sqlite store starts as a copy of the migrated template (under the store's lock)."""
    if db.exists() and db.stat().st_size > 0:
        return
    template = _schema_template()
    if template is None:
        return
    partial = db.with_name(f"{db.name}.{os.getpid()}.partial")
    shutil.copyfile(template, partial)
    os.replace(partial, db)


class RunLog:
    """One MLflow run: params, tags, batched metrics, artifacts; finished exactly once."""

    def __init__(self, store: TrackingStore, run_id: str, name: str) -> None:
        self.store = store
        self.run_id = run_id
        self.name = name
        self.last_metrics: dict[str, float] = {}
        self.metric_counts: dict[str, int] = {}
        self._skip: dict[str, int] = {}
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
            self.last_metrics[key] = float(value)
            self.metric_counts[key] = self.metric_counts.get(key, 0) + 1
            if self._skip.get(key, 0) > 0:  # already in the store from before a resume
                self._skip[key] -= 1
                continue
            self._pending.append(Metric(key, float(value), now, int(step)))
        stale = time.monotonic() - self._flushed_at > FLUSH_EVERY_S
        if stale or len(self._pending) >= MAX_METRICS_PER_BATCH:
            self.flush()

    def resume_after(self, counts: dict[str, int], last: dict[str, float]) -> None:
        """Continues a run from a checkpoint that had logged `counts` values per metric: the
        values the store holds beyond those were logged after the checkpoint, and the same
        values come again as the run replays from it, so that many are not sent twice."""
        stored = self.store.metric_counts(self.run_id)
        self._skip = {k: n - counts.get(k, 0) for k, n in stored.items() if n > counts.get(k, 0)}
        self.metric_counts = dict(counts)
        self.last_metrics = dict(last)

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

    def log_files(self, root: Path, files: list[Path], under: str) -> None:
        """Each of `files` as an artifact at its path relative to `root`, in folder `under`."""
        for path in files:
            folder = path.parent.relative_to(root).as_posix()
            place = under if folder == "." else f"{under}/{folder}"
            self.store.client.log_artifact(self.run_id, str(path), artifact_path=place)

    def list_artifacts(self, folder: str) -> list[str]:
        """The names of the files in artifact folder `folder` (none when it is missing)."""
        return [Path(a.path).name for a in self.store.client.list_artifacts(self.run_id, folder)
                if not a.is_dir]  # fmt: skip

    def delete_artifacts(self, path: str) -> bool:
        """Removes artifact `path` where the artifact store allows it; whether it could."""
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

        try:
            uri = self.store.client.get_run(self.run_id).info.artifact_uri
            get_artifact_repository(uri, tracking_uri=self.store.uri).delete_artifacts(path)
        except Exception:  # a store that keeps everything: the files stay, nothing breaks
            return False
        return True

    def log_text(self, text: str, file_name: str) -> None:
        self.store.client.log_text(self.run_id, text, file_name)

    def log_dataset(
        self, name: str, uri: str, digest: str, context: str, profile: dict[str, Any]
    ) -> None:
        """The dataset as an MLflow input of this run, so the UI's Datasets show it and link
        the runs that share it (same name and digest): where it lives, its size, and how this
        run used it (`context`: collected, training, ...)."""
        from mlflow.entities import Dataset, DatasetInput, InputTag

        dataset = Dataset(name=name, digest=digest[:16], source_type="mbrl-episodes",
                          source=json.dumps({"uri": uri}), profile=json.dumps(profile))  # fmt: skip
        entry = DatasetInput(dataset, tags=[InputTag(tag.DATASET_CONTEXT, context)])
        self.store.client.log_inputs(self.run_id, datasets=[entry])

    def log_model(self, name: str, local_dir: Path, kind: str, params: dict[str, Any]) -> str:
        """The folder also as an MLflow logged model of this run (the UI's Models), loadable
        by its `models:/<model_id>` URI; returns that URI. No flavour: mbrl loads it back."""
        from mlflow.entities import LoggedModelOutput, LoggedModelStatus

        client = self.store.client
        experiment_id = client.get_run(self.run_id).info.experiment_id
        model = client.create_logged_model(
            experiment_id, name=name, source_run_id=self.run_id, model_type=kind,
            params={k: _param_text(v) for k, v in params.items()},
        )  # fmt: skip
        client.log_model_artifacts(model.model_id, str(local_dir))
        client.finalize_logged_model(model.model_id, LoggedModelStatus.READY)
        client.log_outputs(self.run_id, [LoggedModelOutput(model.model_id, step=0)])
        return f"models:/{model.model_id}"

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
        # nor its download bars (a checkpoint fetched from a server): ours say what happens
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        # Its sqlite layer logs schema migrations and every failed statement with a
        # traceback; a failure reaches the user as one line of ours instead.
        logging.getLogger("mlflow.store.db.utils").setLevel(logging.CRITICAL)
        from mlflow.tracking import MlflowClient

        self.uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or default_tracking_uri()
        scheme = self.uri.split(":", 1)[0].split("+", 1)[0] if ":" in self.uri else ""
        if scheme not in KNOWN_SCHEMES:
            raise UserError(
                f"tracking URI {self.uri[:120]}: unknown scheme '{scheme[:20]}' (use "
                "sqlite:///PATH for a local store or http://HOST:PORT for a tracking server)"
            )
        if _is_local_store(self.uri):
            db = Path(self.uri.removeprefix("sqlite:///"))
            _check_local_store(db)
            try:
                with _file_lock(db.with_name(db.name + ".lock")):  # creating, migrating the db
                    _create_from_template(db)
                    self.client = _RetryingClient(MlflowClient(tracking_uri=self.uri))
                    self.client.search_experiments(max_results=1)
            except UserError:
                raise
            except Exception as exc:
                raise UserError(
                    f"tracking store {db} is unreadable ({cause(exc, 100)}); to start a new "
                    f"store, move it aside: mv {db} {db}.broken"
                ) from None
        else:
            if scheme in ("http", "https"):
                _wait_for_server(self.uri)
            self.client = _RetryingClient(MlflowClient(tracking_uri=self.uri))
        _remove_dead_scratch()
        self.scratch = tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-")

    @property
    def local_root(self) -> Path:
        """Where local-only files (checkpoints) live: beside a sqlite store, else `runs/`."""
        if _is_local_store(self.uri):
            return Path(self.uri.removeprefix("sqlite:///")).parent.resolve()
        return DEFAULT_STORE_DIR.resolve()

    @property
    def tracking_seconds(self) -> float:
        """Wall seconds this store has spent talking to MLflow so far."""
        return self.client.seconds

    def run_address(self, experiment_id: str, run_id: str) -> str:
        """Where the MLflow UI shows a run: on the tracking server, or under `mbrl ui`."""
        page = f"#/experiments/{experiment_id}/runs/{run_id}"
        if self.uri.startswith(("http://", "https://")):
            return f"{self.uri.rstrip('/')}/{page}"
        return f"http://127.0.0.1:5000/{page} (start it with `mbrl ui`)"

    def checkpoint_dir(self, run_id: str) -> Path:
        return self.local_root / "checkpoints" / run_id

    @property
    def is_remote(self) -> bool:
        """A tracking server: other machines reach its runs, so checkpoints go there too."""
        return self.uri.startswith(("http://", "https://"))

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
            all_tags[tag.PARENT] = parent.run_id
        run = self.client.create_run(experiment_id, run_name=name, tags=all_tags)
        return RunLog(self, run.info.run_id, name)

    def start_system_metrics(self, run_id: str, *, resume: bool) -> Callable[[], None]:
        """MLflow's monitor sampling CPU, memory, disk, network (and GPU) use into the run as
        `system/...` metrics from a background thread; returns its stop. The interval is
        MLflow's own setting (MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL, 10 s)."""
        # its start and stop notices (and "Skip logging GPU metrics") would sit in every
        # run's terminal output
        logging.getLogger("mlflow.system_metrics").setLevel(logging.WARNING)
        try:
            from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

            monitor = SystemMetricsMonitor(
                run_id,
                sampling_interval=float(os.environ.get(SAMPLING_INTERVAL_ENV, "10")),
                resume_logging=resume,
                tracking_uri=self.uri,
            )
            monitor.start()
        except Exception as exc:  # e.g. psutil missing: the run goes on without them
            logging.getLogger(__name__).warning("no system metrics: %s", cause(exc))
            return lambda: None

        def stop() -> None:  # bounded: a monitor stuck in a store call must not hold the run
            stopping = threading.Thread(target=monitor.finish, daemon=True)
            stopping.start()
            stopping.join(timeout=15)

        return stop

    def run_status(self, run_id: str) -> str:
        return self.get_run(run_id).status

    def experiment_name(self, experiment_id: str) -> str:
        return self.client.get_experiment(experiment_id).name

    def run_tag(self, run_id: str, key: str) -> str | None:
        return self.client.get_run(run_id).data.tags.get(key)

    def set_run_tag(self, run_id: str, key: str, value: str) -> None:
        self.client.set_tag(run_id, key, value)

    def delete_run_tag(self, run_id: str, key: str) -> None:
        from mlflow.exceptions import MlflowException

        with contextlib.suppress(MlflowException):  # already gone
            self.client.delete_tag(run_id, key)

    def set_status(self, run_id: str, status: str) -> None:
        """Ends a run another process left open (a sweep trial it interrupted)."""
        self.client.set_terminated(run_id, status=status)

    def fail_unfinished(self, run_id: str, reason: str) -> None:
        """Marks a run and its stage runs that still read RUNNING FAILED, naming `reason`:
        for a process that could not (its disk was full) and has ended."""
        root = self.get_run(run_id)
        for run in [root, *self.child_runs(run_id)]:
            if run.status == "RUNNING":
                if tag.ERROR not in run.tags:
                    self.client.set_tag(run.run_id, tag.ERROR, reason[:4000])
                self.client.set_terminated(run.run_id, status=FAILED)

    def delete_run(self, run_id: str) -> None:
        self.client.delete_run(run_id)

    def resolve_run_id(self, given: str) -> str:
        """A full run id from a unique prefix of at least MIN_PREFIX characters (the short
        ids tables print); ambiguous or unknown prefixes are UserErrors naming them."""
        given = given.strip()
        if len(given) == RUN_ID_CHARS or not given:
            return given
        if len(given) < MIN_PREFIX:
            raise UserError(f"run id '{given}' is too short: give at least {MIN_PREFIX} characters")
        ids = [e.experiment_id for e in self.client.search_experiments()]
        found = [] if not ids else [
            run.info.run_id for run in self.client.search_runs(ids, max_results=50_000)
            if run.info.run_id.startswith(given)
        ]  # fmt: skip
        if not found:
            raise UserError(f"run {given} not found in {self.uri}")
        if len(found) > 1:
            shown = ", ".join(sorted(found)[:5])
            raise UserError(f"run id '{given}' is ambiguous: {len(found)} runs start so ({shown})")
        return found[0]

    def resolve_uri(self, uri: str) -> str:
        """`runs:/<prefix>/path` with the full run id; any other URI or path as it is."""
        if not uri.startswith("runs:/"):
            return uri
        run_id, sep, rest = uri.removeprefix("runs:/").partition("/")
        try:
            return f"runs:/{self.resolve_run_id(run_id)}{sep}{rest}"
        except UserError as exc:
            raise UserError(f"artifact not found: {uri[:200]} ({exc})") from None

    def get_run(self, run_id: str) -> RunRecord:
        """The run (`run_id` may be a unique prefix), or a UserError naming the id when the
        store has none."""
        from mlflow.exceptions import MlflowException

        run_id = self.resolve_run_id(run_id)
        try:
            return run_record(self.client.get_run(run_id))
        except MlflowException:
            raise UserError(f"run {run_id} not found in {self.uri}") from None

    def reopen_run(self, run_id: str, name: str) -> RunLog:
        """A run to go on logging into (a resumed pipeline): RUNNING again."""
        self.client.update_run(run_id, status="RUNNING")
        if tag.ERROR in self.get_run(run_id).tags:  # a crash it recovers from
            self.client.delete_tag(run_id, tag.ERROR)
        return RunLog(self, run_id, name)

    def metric_history(self, run_id: str, key: str) -> list[MetricPoint]:
        """Every value logged for `key`, in step order (then time)."""
        history = self.client.get_metric_history(run_id, key)
        points = [MetricPoint(int(m.step), float(m.value), int(m.timestamp)) for m in history]
        return sorted(points, key=lambda p: (p.step, p.timestamp))

    def metric_counts(self, run_id: str) -> dict[str, int]:
        keys = self.get_run(run_id).metrics.keys()
        return {key: len(self.client.get_metric_history(run_id, key)) for key in keys}

    # -- queries: the only place MLflow's filter syntax is written -------------------
    def _search(
        self, filter_string: str, experiment_ids: list[str] | None = None
    ) -> list[RunRecord]:
        """Runs matching an MLflow filter, across every experiment unless ids are given."""
        ids = experiment_ids or [e.experiment_id for e in self.client.search_experiments()]
        if not ids:
            return []
        found = self.client.search_runs(ids, filter_string, max_results=50_000)
        return [run_record(run) for run in found]

    def child_runs(self, parent_id: str) -> list[RunRecord]:
        parent = self.get_run(parent_id)
        return self._search(f"tags.`{tag.PARENT}` = '{parent_id}'", [parent.experiment_id])

    def finished_stage_run(self, stage_key: str) -> RunRecord | None:
        """A FINISHED stage run whose result the stage cache can reuse for this key."""
        hits = self._search(
            f"tags.`{tag.STAGE_KEY}` = '{stage_key}' and attributes.status = 'FINISHED'"
        )
        return hits[0] if hits else None

    def recent_runs(self, experiment: str | None = None, limit: int = 20) -> list[RunRecord]:
        """The newest top-level runs (pipelines, stages run alone, sweeps), newest first."""
        if experiment is not None:
            found = self.client.get_experiment_by_name(experiment)
            if found is None:
                raise UserError(f"--experiment: no experiment '{experiment}' in {self.uri}")
            ids = [found.experiment_id]
        else:
            ids = [e.experiment_id for e in self.client.search_experiments()]
        if not ids:
            return []
        runs = self.client.search_runs(ids, "", max_results=max(limit * 10, 200),
                                       order_by=["attributes.start_time DESC"])  # fmt: skip
        records = [run_record(run) for run in runs]
        return [r for r in records if r.parent_id is None and r.kind is not None][:limit]

    def runs_tagged(self, key: str, value: str) -> list[RunRecord]:
        """Runs whose tag `key` (a user's `--tag`, say) is `value`, newest first."""
        runs = self._search(f"tags.`{key}` = '{value}'")
        return sorted(runs, key=lambda run: run.start_time, reverse=True)

    def sweep_runs(self, sweep_id: str, experiment_id: str) -> list[RunRecord]:
        """The sweep's own run and every trial run tagged with its id."""
        return self._search(f"tags.`{tag.SWEEP_ID}` = '{sweep_id}'", [experiment_id])

    def read_text_artifact(self, run_id: str, path: str) -> str:
        local = self.fetch_artifact(f"runs:/{run_id}/{path}")
        return local.read_text()

    def fetch_artifact(self, uri: str) -> Path:
        """A local path for an input: `runs:/<id>/<path>`, a logged model's `models:/<id>`,
        any MLflow artifact URI, or a file."""
        if "://" not in uri and not uri.startswith(("runs:/", "models:/")):
            path = Path(uri)
            if not path.exists():
                raise UserError(f"input not found: {uri}")
            return path
        from mlflow.artifacts import download_artifacts
        from mlflow.exceptions import MlflowException

        uri = self.resolve_uri(uri)
        source = uri
        if uri.startswith("models:/"):  # a logged model: its own artifact location
            try:
                model = self.client.get_logged_model(uri.removeprefix("models:/"))
            except MlflowException as exc:
                raise UserError(f"artifact not found: {uri} ({cause(exc, 200)})") from None
            source = model.artifact_location

        destination = tempfile.mkdtemp(prefix="input-", dir=self.scratch)
        try:
            local = download_artifacts(
                artifact_uri=source, dst_path=destination, tracking_uri=self.uri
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
