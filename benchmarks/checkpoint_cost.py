"""What a pipeline checkpoint costs as the replay grows; prints one JSON object.

    python benchmarks/checkpoint_cost.py [--preset invpendulum-pixels-dreamer]
        [--frames 20000] [--new 1000] [--episode-steps 200] [--out FILE]

It builds the preset's world model (untrained: a checkpoint's size depends on shapes, not
weights) and a replay of `--frames` random 64x64x3 frames in episodes of the preset's
observation shape, then times, with every file fsynced as a run does:
- `full_rewrite_s`: the replay saved whole plus the model, what every checkpoint cost
  before the replay was copied append-only;
- `first_checkpoint_s`: the first checkpoint of a run at that size (the whole replay once);
- `next_checkpoint_s`: the checkpoint after `--new` more frames (one new chunk + model),
  what each further checkpoint of the run costs.
Bytes written are beside each. The figures depend on the disk: compare them in one run.
Its record: benchmarks/measurements/checkpoint-cost.json (not a row of the results table).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mbrl_cli.data import Episodes
from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.envs.factory import describe_env
from mbrl_cli.loop.state import LoopState
from mbrl_cli.models.checkpoint import ModelCheckpoint
from mbrl_cli.pipeline.checkpoint import Position, write_checkpoint


def random_episodes(frames: int, steps: int, obs_shape: tuple[int, ...], action_dim: int,
                    rng: np.random.Generator) -> Episodes:  # fmt: skip
    """Episodes of `steps` transitions (steps + 1 frames each) adding up to ~`frames`."""
    episodes = Episodes()
    for _ in range(max(1, round(frames / (steps + 1)))):
        episodes.add({
            "observations": rng.integers(0, 256, (steps + 1, *obs_shape), dtype=np.uint8),
            "actions": rng.uniform(-1, 1, (steps, action_dim)).astype(np.float32),
            "rewards": rng.normal(size=steps).astype(np.float32),
            "terminated": np.zeros(steps, dtype=bool),
            "truncated": np.eye(1, steps, steps - 1, dtype=bool)[0],
        })  # fmt: skip
    return episodes


def _bytes(paths: list[Path]) -> int:
    return sum(p.stat().st_size for p in paths)


def _fsync(folder: Path) -> None:
    for path in folder.rglob("*"):
        if path.is_file():
            with path.open("rb") as handle:
                os.fsync(handle.fileno())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="invpendulum-pixels-dreamer")
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--new", type=int, default=1_000)
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    config = resolve_task_config(args.preset, [])[0]
    spec = describe_env(config.env)
    rng = np.random.default_rng(0)
    replay = random_episodes(args.frames, args.episode_steps, spec.obs_shape, spec.action_dim,
                             rng)  # fmt: skip
    model = ModelCheckpoint.fresh(config.model, spec, torch.device("cpu"))
    state = LoopState.fresh(0)
    state.produce("dataset", replay, "collect")
    state.produce("model", model, "fit-model")

    work = Path(tempfile.mkdtemp(prefix="checkpoint-cost-"))
    try:
        started = time.perf_counter()
        replay.save(work / "full" / "dataset")
        model.save(work / "full" / "model")
        _fsync(work / "full")
        full_s = time.perf_counter() - started
        full_bytes = _bytes([p for p in (work / "full").rglob("*") if p.is_file()])

        root = work / "checkpoints"
        started = time.perf_counter()
        first = write_checkpoint(root, state, Position(1), metric_counts={}, last_metrics={})
        first_s = time.perf_counter() - started
        first_bytes = _bytes(first.new_files)
        replay.extend(random_episodes(args.new, args.episode_steps, spec.obs_shape,
                                      spec.action_dim, rng))  # fmt: skip
        started = time.perf_counter()
        second = write_checkpoint(root, state, Position(2), metric_counts={}, last_metrics={})
        next_s = time.perf_counter() - started
        next_bytes = _bytes(second.new_files)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    result = {
        "benchmark": "checkpoint_cost",
        "preset": args.preset,
        "obs_shape": list(spec.obs_shape),
        "replay_frames": int(sum(len(e["observations"]) for e in replay)) - args.new,
        "new_frames": args.new,
        "full_rewrite_s": round(full_s, 3),
        "full_rewrite_mb": round(full_bytes / 1e6, 1),
        "first_checkpoint_s": round(first_s, 3),
        "first_checkpoint_mb": round(first_bytes / 1e6, 1),
        "next_checkpoint_s": round(next_s, 3),
        "next_checkpoint_mb": round(next_bytes / 1e6, 1),
        "speedup": round(full_s / next_s, 1),
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": len(os.sched_getaffinity(0)),
        },  # fmt: skip
    }
    text = json.dumps(result, indent=2)
    if args.out:
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
