"""Every tag name mbrl writes on a run, in one place: what dashboards, `compare`, resume
and the stage cache read back. Values are strings, as MLflow stores them."""

from __future__ import annotations

PARENT = "mlflow.parentRunId"  # MLflow's own: the UI nests a run under this one
NOTE = "mlflow.note.content"  # MLflow's own: the run's description in the UI
SOURCE_NAME = "mlflow.source.name"  # MLflow's own: the UI's Source column
SOURCE_TYPE = "mlflow.source.type"
SOURCE_GIT_COMMIT = "mlflow.source.git.commit"
DATASET_CONTEXT = "mlflow.data.context"  # MLflow's own tag on a run's dataset input

KIND = "mbrl.kind"  # one of the kinds below
PIPELINE, STAGE_RUN, SWEEP = "pipeline", "stage", "sweep"
STAGE = "mbrl.stage"  # the stage a run holds (a stage run, nested or alone)
ERROR = "mbrl.error"  # why a run failed, one line

# provenance
PRESET = "mbrl.preset"
PIPELINE_NAME = "mbrl.pipeline"
CONFIG_HASH = "mbrl.config_hash"
CODE_DIGEST = "mbrl.code_digest"
GIT_COMMIT = "mbrl.git_commit"
GIT_DIRTY = "mbrl.git_dirty"
VERSION = "mbrl.version"  # mbrl's own; `VERSION.<package>` for the others
INPUT_PREFIX = "mbrl.input."  # + artifact name: the URI a run was given
REPRODUCES = "mbrl.reproduces"
THREADS = "mbrl.threads"  # torch's intra-op threads: float reductions depend on them
CPU = "mbrl.cpu"  # the CPU model: its float kernels round a seed's numbers their own way
EVAL_OVERLAP = "mbrl.eval_overlap"  # in-loop evaluations in a worker: how the threads split
DERIVED = "mbrl.derived"  # the config addresses derived from the task ("auto"), space-separated

# checkpoints and outcomes
CHECKPOINT_DIR = "mbrl.checkpoint_dir"
LAST_CHECKPOINT = "mbrl.last_checkpoint"
RESUMED_FROM = "mbrl.resumed_from"
WRITER_LEASE = "mbrl.writer_lease"  # JSON: who writes the run, until when (tracking servers)
TARGET_REACHED = "mbrl.target_reached"

# the stage cache
STAGE_KEY = "mbrl.stage_key"
OUTPUTS = "mbrl.outputs"
REUSED_FROM = "mbrl.reused_from"

# sweeps
SWEEP_ID = "mbrl.sweep_id"
SWEEP_TRIAL = "mbrl.sweep_trial"
SWEEP_CELL = "mbrl.sweep_cell"
SWEEP_GRID = "mbrl.sweep_grid"


def version_tag(package: str) -> str:
    return f"{VERSION}.{package}"


def input_tag(name: str) -> str:
    return f"{INPUT_PREFIX}{name}"
