"""World-model speed on this machine; prints one JSON object.

- fit_mlp_10k: seconds to fit the default `mlp` (pendulum-diagnostics) on 10k Pendulum transitions
- dream: imagined transitions/s of the default CPU `mlp` and `tdmpc` models for a batch of
  parallel dreams, and that rate as a fraction of the float32 matmul rate measured here
- rssm_update: seconds per update on 16 sequences x 50 frames of 64x64x3
- updates: model updates/s of the `mlp`, `tdmpc` and `rssm` kinds at their presets'
  sizes (pendulum-pets, pendulum-tdmpc, pendulum-dreamer), the FLOPs of one update
  (forward, backward and optimizer, counted by torch's FlopCounterMode) and the rate
  they reach as a fraction of the matmul rate measured in the same process

    python benchmarks/world_models.py [--threads N]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from mbrl_cli.actor_critic.checkpoint import ActorCheckpoint
from mbrl_cli.allocator import keep_freed_memory
from mbrl_cli.config.schema import EnvConfig
from mbrl_cli.data.sequences import SequenceSampler
from mbrl_cli.envs import describe_env, make_env
from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.models.checkpoint import ModelCheckpoint
from mbrl_cli.policies import RandomPolicy
from mbrl_cli.policies.rollout import collect_steps
from mbrl_cli.stages.dream import dream_throughput

CPU = torch.device("cpu")


def matmul_gflops(
    rows: int = 1024, inner: int = 1024, cols: int = 1024, repeats: int = 20
) -> float:
    """This machine's float32 rate on one [rows, inner] @ [inner, cols] matmul shape."""
    a, b = torch.randn(rows, inner), torch.randn(inner, cols)
    a @ b
    started = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * rows * inner * cols * repeats / (time.perf_counter() - started) / 1e9


def linear_flops(model: torch.nn.Module) -> int:
    """Multiply-adds x2 of every Linear/EnsembleLinear weight one transition passes through."""
    total = 0
    for module in model.modules():
        if isinstance(module, torch.nn.Linear):
            total += 2 * module.in_features * module.out_features
        elif module.__class__.__name__ == "EnsembleLinear":
            total += 2 * module.weight.shape[1] * module.weight.shape[2]  # one member/particle
    return total


def collect(env_cfg: EnvConfig, steps: int, seed: int = 0):
    spec = describe_env(env_cfg)
    rng = np.random.default_rng(seed)
    with make_env(env_cfg) as env:
        episodes, _ = collect_steps(env, RandomPolicy(spec.action_dim, rng), steps, rng)
    return spec, episodes


UPDATE_PRESETS = {"mlp": "pendulum-pets", "tdmpc": "pendulum-tdmpc", "rssm": "pendulum-dreamer"}


def update_rates(episodes, matmul: float, repeats: int = 20) -> dict[str, dict]:
    """Updates/s of each kind on batches of real Pendulum windows at its preset's sizes."""
    rates = {}
    for kind, preset in UPDATE_PRESETS.items():
        cfg = resolve_task_config(preset, [f"model.kind={kind}"])[0]
        spec = describe_env(cfg.env)
        checkpoint = ModelCheckpoint.fresh(cfg.model, spec, CPU)
        model, trainer = checkpoint.model, checkpoint.trainer
        model.prepare_fit(episodes)
        sampler = SequenceSampler(episodes, model.sequence_length, CPU, shorten=True,
                                  pad_ends=model.pads_episode_ends)  # fmt: skip
        rng = np.random.default_rng(3)
        batches = [sampler.sample(cfg.model.batch_size, rng) for _ in range(repeats + 3)]
        for batch in batches[:3]:
            trainer._step(batch)
        started = time.perf_counter()
        for batch in batches[3:]:
            trainer._step(batch)
        seconds = (time.perf_counter() - started) / repeats
        with FlopCounterMode(display=False) as counter:
            trainer._step(batches[0])
        gflop = counter.get_total_flops() / 1e9
        rates[kind] = {
            "preset": preset,
            "batch_size": cfg.model.batch_size,
            "window": sampler.length,
            "updates_per_s": 1 / seconds,
            "gflop_per_update": gflop,
            "gflops": gflop / seconds,
            "fraction_of_matmul": gflop / seconds / matmul,
        }
    rates["actor"] = _actor_rate(episodes, matmul, repeats)
    return rates


def _actor_rate(episodes, matmul: float, repeats: int) -> dict:
    """Actor-critic updates/s in imagination, pendulum-dreamer's actor on its mlp model."""
    dreamer = resolve_task_config("pendulum-dreamer")[0]
    world = ModelCheckpoint.fresh(dreamer.model, describe_env(dreamer.env), CPU)
    world.model.prepare_fit(episodes)
    sampler = SequenceSampler(episodes, 1, CPU)
    checkpoint = ActorCheckpoint.fresh(dreamer.actor, world, CPU)
    rng = np.random.default_rng(4)
    starts = [sampler.sample(dreamer.actor.batch_size, rng)["obs"][:, 0] for _ in range(3)]
    latents = [world.model.initial_latent(s).detach() for s in starts]
    update = checkpoint.agent.update
    for z in latents:
        update(world.model, z)
    started = time.perf_counter()
    for i in range(repeats):
        update(world.model, latents[i % 3])
    seconds = (time.perf_counter() - started) / repeats
    with FlopCounterMode(display=False) as counter:
        update(world.model, latents[0])
    gflop = counter.get_total_flops() / 1e9
    return {
        "preset": "pendulum-dreamer",
        "batch_size": dreamer.actor.batch_size,
        "horizon": dreamer.actor.horizon,
        "updates_per_s": 1 / seconds,
        "gflop_per_update": gflop,
        "gflops": gflop / seconds,
        "fraction_of_matmul": gflop / seconds / matmul,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--parallel", type=int, default=4096)
    parser.add_argument(
        "--return-freed-memory",
        action="store_true",
        help="leave glibc's malloc as it is, not as a run sets it (to compare)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    kept = not args.return_freed_memory and keep_freed_memory()
    torch.manual_seed(0)
    result: dict = {
        "threads": args.threads,
        "freed_memory_kept": kept,
        "matmul_gflops": matmul_gflops(),
    }

    pets = resolve_task_config("pendulum-diagnostics")[0]
    spec, episodes = collect(pets.env, 10_000)
    checkpoint = ModelCheckpoint.fresh(pets.model, spec, CPU)
    started = time.perf_counter()
    report = checkpoint.trainer.fit(episodes, np.random.default_rng(0), lambda m, s: None)
    result["fit_mlp_10k"] = {
        "seconds": time.perf_counter() - started,
        "updates": report.updates,
        "val_loss": report.val_loss,
        "transitions": episodes.num_transitions,
    }

    starts = SequenceSampler(episodes, 1, CPU).sample(args.parallel, np.random.default_rng(1))[
        "obs"
    ][:, 0]
    dream = {}
    for kind, overrides in (("mlp", []), ("tdmpc", ["model.kind=tdmpc"])):
        cfg = resolve_task_config("pendulum-diagnostics", overrides)[0].model
        model = ModelCheckpoint.fresh(cfg, spec, CPU).model.eval()
        with torch.no_grad():
            rate = max(
                dream_throughput(model, starts, 30, np.random.default_rng(2)) for _ in range(3)
            )
        flops = (
            linear_flops(model.dynamics) + linear_flops(model.reward_head)
            if kind == "tdmpc"
            else linear_flops(model)
        )
        dream[kind] = {
            "transitions_per_s": rate,
            "flops_per_transition": flops,
            "gflops": rate * flops / 1e9,
            "fraction_of_matmul": rate * flops / 1e9 / result["matmul_gflops"],
        }
    result["dream"] = dream
    result["updates"] = update_rates(episodes, result["matmul_gflops"])

    pixel_cfg = resolve_task_config(
        "pendulum-diagnostics", ["env.id=InvertedPendulum-v5", "env.obs=pixels", "model.kind=rssm"]
    )[0]
    pixel_spec = describe_env(pixel_cfg.env)
    frames = torch.randint(0, 256, (16, 51, 64, 64, 3), dtype=torch.uint8)
    batch = {
        "obs": frames,
        "actions": torch.rand(16, 50, pixel_spec.action_dim) * 2 - 1,
        "rewards": torch.ones(16, 50),
        "terminated": torch.zeros(16, 50, dtype=torch.bool),
    }
    rssm = ModelCheckpoint.fresh(pixel_cfg.model, pixel_spec, CPU)
    rssm.trainer._step(batch)
    started = time.perf_counter()
    for _ in range(3):
        rssm.trainer._step(batch)
    result["rssm_update"] = {
        "seconds_per_update": (time.perf_counter() - started) / 3,
        "batch": "16x50x64x64x3",
        "cnn_depth": pixel_cfg.model.rssm.cnn_depth,
        "deter": pixel_cfg.model.rssm.deter,
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
