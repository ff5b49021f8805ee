"""How fast each planning preset chooses an action on this machine; prints one JSON object.

    python benchmarks/plan_speed.py [--presets pendulum-tdmpc,invpendulum-pixels-tdmpc]
        [--threads 1] [--actions 30] [--override plan.samples=128 ...] [--side-by-side 5]
        [--out benchmarks/speed/plan-speed.json]

The preset's model and planner are built as its pipeline builds them (untrained: the
cost of a plan depends on the shapes, not the weights) and act on one real observation
of its task, so a figure includes the encoding and the planner's Python, as
`plan/ms_per_action` in a run does, without the env step or training in between.

Milliseconds depend on the CPU: the same preset planned 2-3x faster on one machine of
this project than on another. So beside them it prints the matmul work of one action
(GFLOP, counted by torch's FlopCounterMode) and the rate this machine reaches on a
matmul of the planner's shape: `gflop_per_action / gemm_gflops` (`floor_ms`) is the time
the plan's matmuls alone take at that rate, about the least any implementation could take
here, and `gflop_per_action` x 20 is what 20 Hz asks of a CPU.

With `--side-by-side B` it also times one batched decision for B episodes at once (what
`evaluate.batched=true` does with B evaluation episodes): `batched_ms_per_step`, and
`batched_speedup`, the time of B single decisions over that of one batched one.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from sample_efficiency import _machine  # this folder, on sys.path when run as a script
from torch.utils.flop_counter import FlopCounterMode
from world_models import matmul_gflops

from mbrl_cli.allocator import keep_freed_memory
from mbrl_cli.envs import make_env
from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.models import build_model
from mbrl_cli.pipeline.provenance import cpu_name
from mbrl_cli.policies.latent import PlanningPolicy

PLANNING_PRESETS = (
    "pendulum-tdmpc",
    "pendulum-pets",
    "invpendulum-tdmpc",
    "reacher-tdmpc",
    "fetchreach-tdmpc",
    "invpendulum-pixels-tdmpc",
)
CAMERA_MS = 50.0  # 20 Hz, the rate of the camera


def _median_ms(act: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, 90th percentile) milliseconds of `repeats` calls."""
    seconds = []
    for _ in range(repeats):
        started = time.perf_counter()
        act()
        seconds.append(time.perf_counter() - started)
    ms = sorted(1000 * s for s in seconds)
    return statistics.median(ms), ms[int(0.9 * (len(ms) - 1))]


def time_preset(name: str, actions: int, overrides: list[str], side_by_side: int) -> dict:
    config = resolve_task_config(name, overrides)[0]
    with make_env(config.env) as env:
        spec = env.describe()
        obs, info = env.reset(seed=config.seed)
    torch.manual_seed(config.seed)
    model = build_model(config.model, spec)
    policy = PlanningPolicy(model, config.plan, None, np.random.default_rng(config.seed))
    policy.reset()
    for _ in range(3):  # warm-up: allocator and thread pool
        policy.act(obs, info, explore=False)
    with FlopCounterMode(display=False) as counter:
        policy.act(obs, info, explore=False)
    median, p90 = _median_ms(lambda: policy.act(obs, info, explore=False), actions)
    result = {
        "ms_per_action": round(median, 1),
        "ms_p90": round(p90, 1),
        "actions_per_second": round(1000 / median, 1),
        "within_camera_rate": median <= CAMERA_MS,
        "gflop_per_action": round(counter.get_total_flops() / 1e9, 3),
        "plan": {
            "samples": config.plan.samples,
            "iterations": config.plan.iterations,
            "horizon": config.plan.horizon,
        },
    }
    if side_by_side > 1:
        batch = np.stack([obs] * side_by_side)
        policy.reset()
        for _ in range(3):
            policy.act_batch(batch, explore=False)
        batched, _ = _median_ms(lambda: policy.act_batch(batch, explore=False), actions)
        result["batched_ms_per_step"] = round(batched, 1)
        result["batched_speedup"] = round(side_by_side * median / batched, 2)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default=",".join(PLANNING_PRESETS))
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--actions", type=int, default=30, help="timed actions per preset")
    parser.add_argument(
        "--override", action="append", default=[], help="key=value for every preset timed"
    )
    parser.add_argument(
        "--side-by-side", type=int, default=1, help="also time one decision for this many episodes"
    )
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    parser.add_argument(
        "--return-freed-memory",
        action="store_true",
        help="leave glibc's malloc as it is, not as a run sets it (to compare)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    kept = not args.return_freed_memory and keep_freed_memory()
    rate = matmul_gflops(256, 512, 512, repeats=200)  # the planner's shape: 256 candidates
    presets = {}
    for name in args.presets.split(","):
        result = time_preset(name, args.actions, args.override, args.side_by_side)
        result["floor_ms"] = round(1000 * result["gflop_per_action"] / rate, 1)
        presets[name] = result
    report = {
        "threads": args.threads,
        "freed_memory_kept": kept,
        "cpu": cpu_name(),
        "torch": torch.__version__,
        "gemm_gflops": round(rate, 1),
        "overrides": args.override,
        "camera_ms": CAMERA_MS,
        "presets": presets,
        "machine": _machine(),
    }
    text = json.dumps(report, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
