"""Pipeline checkpoints: everything a killed run needs to go on as if it had never stopped.

A checkpoint is a folder `ckpt-<n>/` holding each in-memory artifact saved by its own
class (replay data, model with optimizer, actor-critic with optimizers), and `state.json`:
loop counters, where in the pipeline to go on, the evaluation history, every RNG state
(python, numpy global and loop generator, torch) and how many values of each metric every
run had logged. It is written under a temporary name, fsynced, then renamed; `LATEST`
names the newest and is itself replaced atomically, so a kill at any instant leaves the
previous checkpoint loadable. `manifest.json` holds a sha256 per file, checked on load.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbrl_cli.data.digests import check_format, file_digest, format_stamp
from mbrl_cli.errors import UserError, cause
from mbrl_cli.loop.state import Evaluation, LoopState
from mbrl_cli.pipeline.artifacts import load_artifact

LATEST = "LATEST"
MANIFEST = "manifest.json"
STATE = "state.json"


@dataclass
class Position:
    """The next pipeline step to run: `block` indexes the pipeline's steps, `inner` the
    loop block's steps when `block` is the loop."""

    block: int = 0
    inner: int = 0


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
            with path.open("rb") as handle:
                os.fsync(handle.fileno())
    _fsync_dir(folder)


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
) -> None:
    """The checkpoint's files and manifest, under a name no reader looks at, synced."""
    staging.mkdir()
    for artifact, value in state.artifacts.items():
        value.save(staging / "artifacts" / artifact)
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
        "loop_rng": state.rng.bit_generator.state,
        "rng": capture_rng(),
        "metric_counts": metric_counts,
        "last_metrics": last_metrics,
    }
    (staging / STATE).write_text(json.dumps(payload))
    files = sorted(p for p in staging.rglob("*") if p.is_file())
    manifest = {str(p.relative_to(staging)): file_digest(p) for p in files}
    (staging / MANIFEST).write_text(json.dumps(manifest, indent=1))
    _fsync_tree(staging)


def write_checkpoint(
    root: Path,
    state: LoopState,
    position: Position,
    *,
    metric_counts: dict[str, dict[str, int]],
    last_metrics: dict[str, dict[str, float]],
) -> Path:
    """Writes checkpoint n+1 beside the others, then points LATEST at it."""
    root.mkdir(parents=True, exist_ok=True)
    previous = latest_checkpoint(root)
    number = int(previous.name.split("-")[1]) + 1 if previous else 1
    name = f"ckpt-{number:06d}"
    staging = root / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        _write_staged(staging, state, position, metric_counts, last_metrics)
    except BaseException:  # a full disk, a kill: no half-written folder stays behind
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / name
    # A writer killed between this rename and LATEST's left a folder nothing points at.
    shutil.rmtree(final, ignore_errors=True)
    os.rename(staging, final)
    pointer = root / f".{LATEST}.tmp-{os.getpid()}"
    pointer.write_text(name)
    with pointer.open("rb") as handle:
        os.fsync(handle.fileno())
    os.replace(pointer, root / LATEST)
    _fsync_dir(root)
    keep = {name, previous.name if previous else name}  # the new one and its predecessor
    for old in root.glob("ckpt-*"):
        if old.name not in keep:
            shutil.rmtree(old, ignore_errors=True)
    return final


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
    for artifact in payload["artifact_kinds"]:
        state.artifacts[artifact] = load_artifact(artifact, folder / "artifacts" / artifact, device)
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
