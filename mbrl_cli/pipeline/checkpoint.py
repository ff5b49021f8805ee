"""Pipeline checkpoints: everything a killed run needs to go on as if it had never stopped.

A checkpoint is a folder `ckpt-<n>/` holding each in-memory artifact saved by its own
class (model with optimizer, actor-critic with optimizers), and `state.json`:
loop counters, where in the pipeline to go on, the evaluation history, every RNG state
(python, numpy global and loop generator, torch) and how many values of each metric every
run had logged. It is written under a temporary name, fsynced, then renamed; `LATEST`
names the newest and is itself replaced atomically, so a kill at any instant leaves the
previous checkpoint loadable. `manifest.json` holds a sha256 per file, checked on load.

Episodes (the replay) are append-only, and so is their copy: `chunks/` beside the
checkpoints holds one file per checkpoint with the episodes that are new since the one
before, and a checkpoint lists (with digests) the chunks that make up its episodes. A
checkpoint so costs what changed since the last one, not the whole buffer.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mbrl_cli.data import Episodes, OpenEpisode
from mbrl_cli.data.digests import check_format, file_digest, format_stamp
from mbrl_cli.data.episodes import Chunk
from mbrl_cli.errors import UserError, cause
from mbrl_cli.loop.state import Evaluation, LoopState
from mbrl_cli.pipeline.artifacts import load_artifact

if TYPE_CHECKING:
    from mbrl_cli.tracking import TrackingStore
    from mbrl_cli.tracking.store import RunLog

LATEST = "LATEST"
MANIFEST = "manifest.json"
STATE = "state.json"
CHUNKS = "chunks"  # the folder of episode chunks, beside the checkpoints
CHUNK_LIST = "chunks.json"  # in a checkpoint's artifacts/<name>/: the chunks of those episodes


@dataclass
class Position:
    """The next pipeline step to run: `block` indexes the pipeline's steps, `inner` the
    loop block's steps when `block` is the loop."""

    block: int = 0
    inner: int = 0


@dataclass
class Written:
    """A checkpoint just written: its folder and every file that is new with it (its own
    and the new episode chunks), which is all a copy elsewhere needs to add."""

    folder: Path
    new_files: list[Path]
    removed: list[str] = field(default_factory=list)  # relative to the checkpoints' root


@dataclass
class Restored:
    state: LoopState
    position: Position
    metric_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    last_metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    last_checkpoint_steps: int = 0
    name: str = ""


def capture_rng() -> dict[str, Any]:
    """The process-wide RNG states (the loop's own generator travels with the LoopState)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "python": _to_json(random.getstate()),
        "numpy": [kind, keys.tolist(), pos, has_gauss, gauss],
        "torch": torch.get_rng_state().tolist(),
    }


def restore_rng(states: dict[str, Any]) -> None:
    random.setstate(_to_tuple(states["python"]))
    kind, keys, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, gauss))
    torch.set_rng_state(torch.tensor(states["torch"], dtype=torch.uint8))


def _to_json(value: Any) -> Any:
    return [_to_json(v) for v in value] if isinstance(value, tuple | list) else value


def _to_tuple(value: Any) -> Any:
    return tuple(_to_tuple(v) for v in value) if isinstance(value, list) else value


def _fsync_tree(folder: Path) -> None:
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            _fsync_file(path)
    _fsync_dir(folder)


def _fsync_file(path: Path) -> None:
    with path.open("rb") as handle:
        os.fsync(handle.fileno())


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_staged(
    staging: Path,
    state: LoopState,
    position: Position,
    metric_counts: dict[str, dict[str, int]],
    last_metrics: dict[str, dict[str, float]],
) -> list[Path]:
    """The checkpoint's files and manifest, under a name no reader looks at, synced; the
    episodes' new chunks beside it. Returns the chunk files it wrote."""
    staging.mkdir()
    new_chunks: list[Path] = []
    for artifact, value in state.artifacts.items():
        if isinstance(value, Episodes):
            chunks, written = value.write_chunks(staging.parent / CHUNKS)
            new_chunks += written
            folder = staging / "artifacts" / artifact
            folder.mkdir(parents=True)
            (folder / CHUNK_LIST).write_text(json.dumps([c.to_json() for c in chunks]))
        else:
            value.save(staging / "artifacts" / artifact)
    for chunk in new_chunks:
        _fsync_file(chunk)
    payload = {
        **format_stamp(),
        "position": asdict(position),
        "seed": state.seed,
        "env_steps": state.env_steps,
        "iteration": state.iteration,
        "producers": state.producers,
        "artifact_keys": state.artifact_keys,
        "artifact_kinds": {k: v.kind for k, v in state.artifacts.items()},
        "evaluations": [asdict(e) for e in state.evaluations],
        "pending_evaluations": state.pending_evaluations,
        "loop_rng": state.rng.bit_generator.state,
        "rng": capture_rng(),
        "open_episode": state.open_episode and state.open_episode.to_json(),
        "metric_counts": metric_counts,
        "last_metrics": last_metrics,
    }
    (staging / STATE).write_text(json.dumps(payload))
    files = sorted(p for p in staging.rglob("*") if p.is_file())
    manifest = {str(p.relative_to(staging)): file_digest(p) for p in files}
    (staging / MANIFEST).write_text(json.dumps(manifest, indent=1))
    _fsync_tree(staging)
    return new_chunks


def referenced_chunks(folder: Path) -> set[str]:
    """The chunk files a checkpoint's episodes are made of."""
    return set(_chunk_digests(folder))


def _chunk_digests(folder: Path) -> dict[str, str]:
    digests: dict[str, str] = {}
    for listing in folder.glob(f"artifacts/*/{CHUNK_LIST}"):
        digests.update({e["file"]: e["sha256"] for e in json.loads(listing.read_text())})
    return digests


def write_checkpoint(
    root: Path,
    state: LoopState,
    position: Position,
    *,
    metric_counts: dict[str, dict[str, int]],
    last_metrics: dict[str, dict[str, float]],
) -> Written:
    """Writes checkpoint n+1 beside the others, then points LATEST at it; keeps it and the
    one before (and the chunks those two use), removes the rest."""
    root.mkdir(parents=True, exist_ok=True)
    previous = latest_checkpoint(root)
    number = checkpoint_number(previous.name) + 1 if previous else 1
    name = f"ckpt-{number:06d}"
    staging = root / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        new_chunks = _write_staged(staging, state, position, metric_counts, last_metrics)
    except BaseException:  # a full disk, a kill: no half-written folder stays behind
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / name
    # A writer killed between this rename and LATEST's left a folder nothing points at.
    shutil.rmtree(final, ignore_errors=True)
    os.rename(staging, final)
    point_latest(root, name)
    keep = {name, previous.name if previous else name}  # the new one and its predecessor
    removed = []
    for old in root.glob("ckpt-*"):
        if old.name not in keep:
            shutil.rmtree(old, ignore_errors=True)
            removed.append(old.name)
    used = set().union(*(referenced_chunks(root / kept) for kept in keep))
    for chunk in (root / CHUNKS).glob("*.npz"):
        if chunk.name not in used:
            chunk.unlink(missing_ok=True)
            removed.append(f"{CHUNKS}/{chunk.name}")
    files = sorted(p for p in final.rglob("*") if p.is_file())
    return Written(final, new_chunks + files, removed)


def checkpoint_number(name: str) -> int:
    return int(name.split("-")[1])


def point_latest(root: Path, name: str) -> None:
    """LATEST names checkpoint `name`, replaced atomically."""
    pointer = root / f".{LATEST}.tmp-{os.getpid()}"
    pointer.write_text(name)
    _fsync_file(pointer)
    os.replace(pointer, root / LATEST)
    _fsync_dir(root)


def latest_checkpoint(root: Path) -> Path | None:
    pointer = root / LATEST
    if not pointer.is_file():
        return None
    folder = root / pointer.read_text().strip()
    return folder if folder.is_dir() else None


def load_checkpoint(folder: Path, device: Any) -> Restored:
    """Verifies every file against the manifest, then rebuilds the loop state."""
    manifest_file = folder / MANIFEST
    try:
        manifest = json.loads(manifest_file.read_text())
        payload = json.loads((folder / STATE).read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"checkpoint {folder} cannot be read ({cause(exc)})") from None
    for rel, digest in manifest.items():
        path = folder / rel
        if not path.is_file() or file_digest(path) != digest:
            raise UserError(f"checkpoint {folder}: {rel} does not match its recorded digest")
    check_format(payload, f"checkpoint {folder}")
    state = LoopState.fresh(int(payload["seed"]))
    state.rng.bit_generator.state = payload["loop_rng"]
    state.env_steps = int(payload["env_steps"])
    state.iteration = int(payload["iteration"])
    state.producers = dict(payload["producers"])
    state.artifact_keys = dict(payload["artifact_keys"])
    state.evaluations = [Evaluation(**e) for e in payload["evaluations"]]
    state.pending_evaluations = [int(s) for s in payload.get("pending_evaluations", [])]
    if payload.get("open_episode"):
        state.open_episode = OpenEpisode.from_json(payload["open_episode"])
    for artifact in payload["artifact_kinds"]:
        saved = folder / "artifacts" / artifact
        if (saved / CHUNK_LIST).is_file():
            chunks = [Chunk(**c) for c in json.loads((saved / CHUNK_LIST).read_text())]
            what = f"checkpoint {folder}"
            state.artifacts[artifact] = Episodes.read_chunks(folder.parent / CHUNKS, chunks, what)
        else:
            state.artifacts[artifact] = load_artifact(artifact, saved, device)
    if "actor" in state.artifacts and "model" in state.artifacts:
        state.artifacts["actor"].world = state.artifacts["model"]  # one model, as before
    restore_rng(payload["rng"])
    return Restored(
        state=state,
        position=Position(**payload["position"]),
        metric_counts=payload["metric_counts"],
        last_metrics=payload["last_metrics"],
        last_checkpoint_steps=state.env_steps,
        name=folder.name,
    )


# -- a copy in the run's artifacts (a tracking server's store) -------------------------------
# The same layout under the run's artifact folder `checkpoint/`, added to file by file as
# checkpoints are written (LATEST last, so a reader never sees a checkpoint half there):
# another machine that reaches the server resumes the run from it.
REMOTE = "checkpoint"


class RunCopy:
    """Keeps the run's checkpoint copy in its artifacts up to date. Each push uploads the
    new checkpoint's own files and whichever of its chunks the copy lacks (so a push that
    failed, the server away a moment, is made good by the next), then LATEST."""

    def __init__(self, run: RunLog, root: Path) -> None:
        self.run, self.root = run, root
        self._chunks_there: set[str] | None = None  # the chunk files the copy holds

    def push(self, written: Written) -> None:
        if self._chunks_there is None:
            self._chunks_there = set(self.run.list_artifacts(f"{REMOTE}/{CHUNKS}"))
        missing = sorted(referenced_chunks(written.folder) - self._chunks_there)
        own = sorted(p for p in written.folder.rglob("*") if p.is_file())
        self.run.log_files(self.root, [self.root / CHUNKS / n for n in missing] + own, REMOTE)
        self._chunks_there |= set(missing)
        self.run.log_files(self.root, [self.root / LATEST], REMOTE)
        for gone in written.removed:
            if self.run.delete_artifacts(f"{REMOTE}/{gone}") and gone.startswith(f"{CHUNKS}/"):
                self._chunks_there.discard(gone.removeprefix(f"{CHUNKS}/"))


def fetch_from_run(store: TrackingStore, run_id: str, root: Path) -> str | None:
    """Makes the run's newest checkpoint local when its copy in the artifact store is newer
    than any checkpoint here (the run was written on another machine); returns its name."""
    try:
        name = store.read_text_artifact(run_id, f"{REMOTE}/{LATEST}").strip()
    except UserError:  # no copy: the run never reached a checkpoint there
        return None
    local = latest_checkpoint(root)
    if local is not None and checkpoint_number(local.name) >= checkpoint_number(name):
        return None
    root.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(root / name, ignore_errors=True)
    shutil.move(store.fetch_artifact(f"runs:/{run_id}/{REMOTE}/{name}"), root / name)
    (root / CHUNKS).mkdir(exist_ok=True)
    for chunk, digest in sorted(_chunk_digests(root / name).items()):
        here = root / CHUNKS / chunk
        if not here.is_file() or file_digest(here) != digest:  # (a killed writer's leftover)
            fetched = store.fetch_artifact(f"runs:/{run_id}/{REMOTE}/{CHUNKS}/{chunk}")
            here.unlink(missing_ok=True)
            shutil.move(fetched, here)
    point_latest(root, name)
    return name
