"""How far ahead must a planner look on a MuJoCo task? CEM through the true simulator.

No learned model: every candidate action sequence is rolled out in a copy of the real
MuJoCo state, so the returns below are what planning with a perfect model and no value
can reach at each horizon. A task whose return only gets good at long horizons needs a
value (or an accurate long model) to be solved by a short plan. Prints one JSON object.

    python benchmarks/oracle_horizon.py --env Reacher-v5 --horizons 5,10,15 --episodes 3
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np


def repeated_step(env, action: np.ndarray, repeat: int) -> tuple[float, bool, bool]:
    """One agent action held for `repeat` raw steps, as `env.action_repeat` does in mbrl."""
    total, terminated, truncated = 0.0, False, False
    for _ in range(repeat):
        _, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        if terminated or truncated:
            break
    return total, terminated, truncated


def plan_return(sim, qpos, qvel, sequences: np.ndarray, repeat: int) -> np.ndarray:
    """Undiscounted return of each [H, A] sequence from the copied state."""
    returns = np.zeros(len(sequences))
    for i, sequence in enumerate(sequences):
        sim.set_state(qpos, qvel)
        for action in sequence:
            reward, terminated, _ = repeated_step(sim, action, repeat)
            returns[i] += reward
            if terminated:
                break
    return returns


def episode(env_id: str, horizon: int, seed: int, args: argparse.Namespace) -> float:
    env, sim = gym.make(env_id), gym.make(env_id).unwrapped
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    sim.reset(seed=seed)
    mean = np.zeros((horizon, len(low)))
    total, done = 0.0, False
    while not done:
        state = env.unwrapped.data
        std = np.full_like(mean, 0.5 * (high - low))
        for _ in range(args.iterations):
            noise = rng.standard_normal((args.samples, *mean.shape))
            sequences = np.clip(mean + std * noise, low, high)
            scores = plan_return(
                sim, state.qpos.copy(), state.qvel.copy(), sequences, args.action_repeat
            )
            elites = sequences[np.argsort(scores)[-args.elites :]]
            mean, std = elites.mean(0), np.maximum(elites.std(0), 0.05 * (high - low))
        reward, terminated, truncated = repeated_step(env, mean[0], args.action_repeat)
        total += reward
        done = terminated or truncated
        mean = np.concatenate([mean[1:], np.zeros_like(mean[:1])])  # warm start
    env.close()
    sim.close()
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--horizons", default="5,10,15")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--elites", type=int, default=32)
    parser.add_argument("--action-repeat", type=int, default=1, help="raw steps per action")
    args = parser.parse_args()
    started = time.perf_counter()
    results = {}
    for horizon in (int(h) for h in args.horizons.split(",")):
        returns = [episode(args.env, horizon, 10_000 + i, args) for i in range(args.episodes)]
        results[str(horizon)] = {"returns": [round(r, 2) for r in returns],
                                 "mean": round(float(np.mean(returns)), 2)}  # fmt: skip
    print(json.dumps({"env": args.env, "method": "cem", "samples": args.samples,
                      "iterations": args.iterations, "elites": args.elites,
                      "action_repeat": args.action_repeat, "horizon": results,
                      "wall_s": round(time.perf_counter() - started, 1)}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
