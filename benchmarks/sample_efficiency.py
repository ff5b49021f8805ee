"""Real env steps a preset needs to reach its target, per seed; prints one JSON object.

    python benchmarks/sample_efficiency.py --preset pendulum-pets --seeds 0,1,2 [--vs-sac]
        [--target -200] [--override key=value ...] [--tracking-uri URI]

Each seed is a separate `mbrl run` (a fresh process). Evaluation is the preset's own:
the mean return of `evaluate.episodes` episodes at fixed seeds, after each loop pass.
With --vs-sac (needs `pip install -e .[sac]`), stable-baselines3 SAC with default
settings runs on the same task and seeds, evaluated every 1,000 steps on 5 episodes,
and the ratio of the medians is printed.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

from mlflow.tracking import MlflowClient

from mbrl_cli.config import resolve_config


def steps_to_target(history: list[tuple[int, float]], target: float) -> int | None:
    return next((step for step, value in sorted(history) if value >= target), None)


def _run_child(command: list[str]) -> subprocess.CompletedProcess:
    """One `mbrl run`. A SIGTERM to the benchmark reaches the run as SIGINT (it marks its
    MLflow runs KILLED and exits) and then stops the benchmark, instead of leaving the run
    going on as an orphan that shares the cores with whatever starts next."""
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stopped = []

    def pass_on(signum: int, frame: object) -> None:
        stopped.append(signum)
        child.send_signal(signal.SIGINT)

    previous = signal.signal(signal.SIGTERM, pass_on)
    try:
        out, err = child.communicate()
    finally:
        signal.signal(signal.SIGTERM, previous)
    if stopped:
        sys.exit(128 + signal.SIGTERM)
    return subprocess.CompletedProcess(command, child.returncode, out, err)


def run_preset(preset: str, seed: int, overrides: list[str], uri: str, metric: str) -> dict:
    started = time.perf_counter()
    done = _run_child(
        [
            sys.executable,
            "-m",
            "mbrl_cli",
            "run",
            preset,
            f"seed={seed}",
            *overrides,
            "--json",
            "--tracking-uri",
            uri,
            "--experiment",
            f"bench-{preset}",
        ]  # fmt: skip
    )
    wall = time.perf_counter() - started
    if done.returncode != 0:
        return {"seed": seed, "error": done.stderr.strip().splitlines()[-1:], "wall_s": wall}
    summary = json.loads(done.stdout)
    client = MlflowClient(tracking_uri=uri)
    history = [(int(m.step), m.value) for m in client.get_metric_history(summary["run_id"], metric)]
    parent = client.get_run(summary["run_id"]).data.metrics
    planning = [m.value for m in _stage_metric(client, summary["run_id"], "plan/ms_per_action")]
    return {
        "seed": seed,
        "run_id": summary["run_id"],
        "history": history,
        "final": parent.get("final/eval_return_mean"),
        "wall_s": wall,
        "plan_ms_per_action": statistics.median(planning) if planning else None,
    }


def _stage_metric(client: MlflowClient, parent_id: str, key: str) -> list:
    run = client.get_run(parent_id)
    children = client.search_runs(
        [run.info.experiment_id], f"tags.mlflow.parentRunId = '{parent_id}'"
    )
    out = []
    for child in children:
        out.extend(client.get_metric_history(child.info.run_id, key))
    return out


def run_sac(env_id: str, seed: int, total_steps: int, target: float, success: bool) -> dict:
    """stable-baselines3 SAC, default settings, evaluated every 1,000 steps on 5 episodes."""
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import SAC

    if env_id not in gym.registry:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
    started = time.perf_counter()
    env = gym.make(env_id)
    policy = (
        "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else "MlpPolicy"
    )
    agent = SAC(policy, env, seed=seed, verbose=0)
    eval_env = gym.make(env_id)
    history = []
    for step in range(1000, total_steps + 1, 1000):
        agent.learn(1000, reset_num_timesteps=False)
        scores = []
        for episode in range(5):
            obs, _ = eval_env.reset(seed=1_000_000 + episode)
            done, total, info = False, 0.0, {}
            while not done:
                action, _ = agent.predict(obs, deterministic=True)
                obs, reward, term, trunc, info = eval_env.step(action)
                total += float(reward)
                done = term or trunc
            scores.append(float(info.get("is_success", 0.0)) if success else total)
        history.append((step, float(np.mean(scores))))
        if history[-1][1] >= target:
            break
    return {"seed": seed, "history": history, "wall_s": time.perf_counter() - started}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", required=True)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--target", type=float, default=None, help="default: the preset's")
    parser.add_argument("--override", action="append", default=[])
    parser.add_argument(
        "--tracking-uri", default=f"sqlite:///{Path('runs/benchmarks.db').resolve()}"
    )
    parser.add_argument("--vs-sac", action="store_true")
    parser.add_argument("--sac-steps", type=int, default=50_000)
    args = parser.parse_args()
    Path("runs").mkdir(exist_ok=True)
    config = resolve_config(args.preset, args.override)
    success = config.env.id.startswith("Fetch")
    metric = "eval/success_rate" if success else "eval/return_mean"
    preset_target = config.target_success if success else config.target_return
    target = args.target if args.target is not None else preset_target
    if target is None:
        parser.error("the preset names no target_return: pass --target")
    seeds = [int(s) for s in args.seeds.split(",")]
    runs = [run_preset(args.preset, s, args.override, args.tracking_uri, metric) for s in seeds]
    reached = [steps_to_target(r.get("history", []), target) for r in runs]
    for run, steps in zip(runs, reached, strict=True):
        run["steps_to_target"] = steps
    finite = [s if s is not None else float("inf") for s in reached]
    result = {
        "preset": args.preset,
        "env": config.env.id,
        "metric": metric,
        "target": target,
        "seeds": seeds,
        "steps_to_target": reached,
        "median_steps_to_target": statistics.median(finite),
        "runs": runs,
        "wall_s": sum(r["wall_s"] for r in runs),
    }
    if args.vs_sac:
        sac = [run_sac(config.env.id, s, args.sac_steps, target, success) for s in seeds]
        sac_steps = [steps_to_target(r["history"], target) for r in sac]
        sac_median = statistics.median([s if s is not None else float("inf") for s in sac_steps])
        result["sac"] = {
            "steps_to_target": sac_steps,
            "median_steps_to_target": sac_median,
            "runs": sac,
        }
        result["sac_over_mbrl"] = sac_median / result["median_steps_to_target"]
    print(json.dumps(result, indent=2, default=str))


if __name__ == "__main__":
    main()
