"""Do a pixel model's latents carry the state? Prints one JSON object.

A pixel TD-MPC agent can only plan on what its encoder keeps of the frame. This fits a
fresh model of a preset on random-policy frames for `--updates` updates, encodes frames
of other random episodes, and reports how much of the true MuJoCo state (qpos, qvel) a
ridge regression reads back from the latents (R^2 per state dimension, on held-out
frames), for each variant of the model settings.

    python benchmarks/pixel_latents.py [--preset invpendulum-pixels-tdmpc] [--updates 300]
        [--override key=value ...] [--variant NAME=key=value,key=value ...] [--threads 1]

Measured here (the preset's 3 stacked frames, 300 updates, 1 thread, 4 processes on 2
cores; R^2 of cart x, pole angle and their speeds): dense (64-d) -0.05, -0.03, -0.04, -0.04,
latent std 1e-9 (every frame gets the same code), 1.45 updates/s; spatial (512-d) 0.99,
0.99, 0.56, 0.57, latent std 0.047, 1.96 updates/s.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from mbrl_cli.envs import describe_env, make_env
from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.models.checkpoint import ModelCheckpoint
from mbrl_cli.policies import RandomPolicy
from mbrl_cli.policies.rollout import collect_steps

CPU = torch.device("cpu")
VARIANTS = {
    "dense": ["model.tdmpc.pixel_encoder=dense", "model.latent_dim=64"],
    "spatial": ["model.tdmpc.pixel_encoder=spatial", "model.latent_dim=512"],
}


def ridge_r2(latents: np.ndarray, targets: np.ndarray, penalty: float = 1e-2) -> list[float]:
    """Held-out R^2 per target column: fitted on the first half, scored on the second.
    Latent dimensions that never move are dropped (they carry nothing and break scaling)."""
    latents = latents[:, latents.std(0) > 1e-5]
    latents = (latents - latents.mean(0)) / latents.std(0)
    design = np.c_[latents, np.ones(len(latents))]
    half = len(design) // 2
    fit, held = design[:half], design[half:]
    weights = np.linalg.solve(
        fit.T @ fit + penalty * len(design) * np.eye(design.shape[1]), fit.T @ targets[:half]
    )
    error = ((held @ weights - targets[half:]) ** 2).sum(0)
    spread = ((targets[half:] - targets[half:].mean(0)) ** 2).sum(0)
    return [round(float(v), 3) for v in 1 - error / spread]


def probe(preset: str, overrides: list[str], updates: int, train, test) -> dict:
    config = resolve_task_config(preset, [*overrides, f"model.updates={updates}"])[0]
    spec = describe_env(config.env)
    torch.manual_seed(config.seed)
    checkpoint = ModelCheckpoint.fresh(config.model, spec, CPU)
    report = checkpoint.trainer.fit(train, np.random.default_rng(config.seed), lambda m, s: None)
    model = checkpoint.model.eval()
    flat = test.flat()
    frames = torch.as_tensor(flat["observations"])
    with torch.no_grad():
        chunks = [model.initial_latent(frames[i : i + 256]) for i in range(0, len(frames), 256)]
    latents = torch.cat(chunks)
    return {
        "state_r2": ridge_r2(latents.numpy().astype(np.float64), flat["states"].astype(np.float64)),
        # how far apart frames land: the dynamics and heads see differences of this size
        "latent_std": float(latents.std(0).mean()),
        "consistency_relative": report.parts.get("consistency_relative"),
        "updates_per_s": round(report.updates_per_s, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="invpendulum-pixels-tdmpc")
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--test-steps", type=int, default=1000)
    parser.add_argument("--override", action="append", default=[], help="for every variant")
    parser.add_argument("--variant", action="append", default=[], help="NAME=k=v,k=v")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    chosen = (text.partition("=") for text in args.variant)
    variants = {name: [s for s in settings.split(",") if s] for name, _, settings in chosen}
    config = resolve_task_config(args.preset, args.override)[0]
    spec = describe_env(config.env)
    rng = np.random.default_rng(config.seed)
    with make_env(config.env) as env:
        train, _ = collect_steps(env, RandomPolicy(spec.action_dim, rng), args.train_steps, rng)
        test, _ = collect_steps(env, RandomPolicy(spec.action_dim, rng), args.test_steps, rng)
    results = {
        name: probe(args.preset, [*args.override, *settings], args.updates, train, test)
        for name, settings in (variants or VARIANTS).items()
    }
    print(json.dumps({"preset": args.preset, "overrides": args.override, **results}, indent=2))


if __name__ == "__main__":
    main()
