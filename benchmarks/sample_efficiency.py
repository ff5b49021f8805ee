"""Real env steps a preset needs to reach its target, per seed; prints one JSON object.

    python benchmarks/sample_efficiency.py --preset pendulum-pets --seeds 0,1,2 [--vs-sac]
        [--target -200] [--override key=value ...] [--tracking-uri URI] [--jobs 2]

Each seed is a separate `mbrl run` (a fresh process). Evaluation is the preset's own:
the mean return of `evaluate.episodes` episodes at fixed seeds, after each loop pass.
With --vs-sac (needs `pip install -e .[sac]`), stable-baselines3 SAC with default
settings runs on the same task and seeds, evaluated every 1,000 steps on 5 episodes,
and the ratio of the medians is printed (`sac_over_mbrl`; when SAC's median seed
never reaches the target, null, and `sac_over_mbrl_at_least` from --sac-steps). A
median seed that never reaches it gives a null median. `--jobs 2` runs two at a time
(preset seeds and SAC seeds alike), each pinned to half the cores with as many threads.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.pipeline.provenance import cpu_name
from mbrl_cli.tracking import MetricPoint, TrackingStore


def steps_to_target(history: list[tuple[int, float]], target: float) -> int | None:
    return next((step for step, value in sorted(history) if value >= target), None)


def _median_steps(reached: list[int | None]) -> float | None:
    """The median of steps to target, a seed that never got there counting as the most;
    None when the median seed itself never got there (strict JSON has no Infinity)."""
    median = statistics.median([s if s is not None else float("inf") for s in reached])
    return None if median == float("inf") else median


def beside_sac(sac: list[dict], target: float, median: float | None, sac_steps: int) -> dict:
    """SAC's steps to target on the same seeds and how many times more they are than the
    preset's median (`sac_over_mbrl`; when SAC's median seed ran out of its `sac_steps`,
    null, and `sac_over_mbrl_at_least`)."""
    reached = [steps_to_target(r.get("history", []), target) for r in sac]
    sac_median = _median_steps(reached)
    both = sac_median is not None and median is not None
    out = {
        "sac": {"steps_to_target": reached, "median_steps_to_target": sac_median},
        "sac_over_mbrl": sac_median / median if both else None,
    }
    if sac_median is None and median is not None:
        out["sac_over_mbrl_at_least"] = sac_steps / median
    return out


@dataclass
class Job:
    """One child process: a preset's `mbrl run` or a SAC run, and how to read what a
    successful one printed (a failed one reports its last stderr line instead)."""

    seed: int
    command: list[str]
    read: Callable[[str, float], dict]  # (stdout, wall seconds)


def _core_groups(jobs: int) -> list[set[int]]:
    """This process's cores dealt out to `jobs` concurrent children."""
    cores = sorted(os.sched_getaffinity(0))
    jobs = max(1, min(jobs, len(cores)))
    return [set(cores[i::jobs]) for i in range(jobs)]


def run_jobs(
    jobs: list[Job], parallel: int, on_done: Callable[[int, dict], None] | None = None
) -> list[dict]:
    """Runs the jobs, `parallel` at a time, each pinned to its own cores with as many
    threads (so concurrent runs do not slow each other down by oversubscription).

    A SIGTERM to the benchmark reaches every running child as SIGINT (an `mbrl run` marks
    its MLflow runs KILLED and exits) and then stops the benchmark, instead of leaving
    children going on as orphans that share the cores with whatever starts next."""
    groups = _core_groups(parallel) if parallel > 1 else [None]
    free = list(range(len(groups)))
    pending = list(enumerate(jobs))
    running: dict[subprocess.Popen, tuple[int, int, float, IO[str], IO[str]]] = {}
    results: list[dict] = [{} for _ in jobs]
    stopped: list[int] = []

    def pass_on(signum: int, frame: object) -> None:
        stopped.append(signum)
        for child in running:
            child.send_signal(signal.SIGINT)

    previous = signal.signal(signal.SIGTERM, pass_on)
    try:
        with contextlib.ExitStack() as files:  # the children's captured output
            while running or (pending and not stopped):
                while pending and free and not stopped:
                    index, job = pending.pop(0)
                    slot = free.pop(0)
                    cores = groups[slot]
                    env = dict(os.environ)
                    if cores is not None:
                        env.update(OMP_NUM_THREADS=str(len(cores)), MKL_NUM_THREADS=str(len(cores)))
                    out = files.enter_context(tempfile.TemporaryFile("w+"))
                    err = files.enter_context(tempfile.TemporaryFile("w+"))
                    child = subprocess.Popen(
                        job.command,
                        stdout=out,
                        stderr=err,
                        text=True,
                        env=env,
                        preexec_fn=(lambda c=cores: os.sched_setaffinity(0, c)) if cores else None,
                    )
                    running[child] = (index, slot, time.perf_counter(), out, err)
                time.sleep(0.5)
                for child in [c for c in running if c.poll() is not None]:
                    index, slot, started, out, err = running.pop(child)
                    wall = time.perf_counter() - started
                    out.seek(0)
                    err.seek(0)
                    free.append(slot)
                    if stopped:
                        continue
                    job = jobs[index]
                    if child.returncode == 0:  # where it ran: a resumed suite spans sessions
                        results[index] = {**job.read(out.read(), wall), "machine": _machine()}
                    else:
                        error = err.read().strip().splitlines()[-1:]
                        results[index] = {"seed": job.seed, "error": error, "wall_s": wall}
                    if on_done is not None:  # as each finishes: a killed caller keeps these
                        on_done(index, results[index])
    finally:
        signal.signal(signal.SIGTERM, previous)
    if stopped:
        sys.exit(128 + signal.SIGTERM)
    return results


class State:
    """Finished runs, one JSON line each, by key (suite.py: kind/task/seed, loop_speed.py:
    tree/preset/seed): what --resume reuses."""

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        if not resume and path.exists():
            path.unlink()
        self.done: dict[str, dict] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                entry = json.loads(line)
                self.done[entry["key"]] = entry["result"]

    def add(self, key: str, result: dict) -> None:
        if "error" in result:  # a failed run is run again on --resume
            return
        self.done[key] = result
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as handle:
            handle.write(json.dumps({"key": key, "result": result}, default=str) + "\n")


def preset_job(
    preset: str,
    seed: int,
    overrides: list[str],
    uri: str,
    metric: str,
    *,
    tags: dict[str, str] | None = None,
    resume_run: str | None = None,
) -> Job:
    """`mbrl run PRESET seed=S ...` tagged with `tags`, or with `resume_run` the
    `mbrl run --resume` of that killed run (it goes on from its last checkpoint; its wall
    time before the kill is unknown, so the result has `wall_s_since_resume` instead)."""
    if resume_run is None:
        command = [
            sys.executable, "-m", "mbrl_cli", "run", preset, f"seed={seed}", *overrides,
            "--json", "--tracking-uri", uri, "--experiment", f"bench-{preset}",
            *(f"--tag={key}={value}" for key, value in (tags or {}).items()),
        ]  # fmt: skip
    else:
        command = [sys.executable, "-m", "mbrl_cli", "run", "--resume", resume_run, "--json",
                   "--tracking-uri", uri]  # fmt: skip

    def read(stdout: str, wall: float) -> dict:
        summary = json.loads(stdout)
        store = TrackingStore(uri)
        history = [(p.step, p.value) for p in store.metric_history(summary["run_id"], metric)]
        parent = store.get_run(summary["run_id"]).metrics
        planning = [p.value for p in _stage_metric(store, summary["run_id"], "plan/ms_per_action")]
        store.close()
        return {
            "seed": seed,
            "run_id": summary["run_id"],
            "history": history,
            "final": parent.get("final/" + metric.replace("/", "_")),  # the target's metric
            "wall_s" if resume_run is None else "wall_s_since_resume": wall,
            "plan_ms_per_action": statistics.median(planning) if planning else None,
            "time": {k: v for k, v in parent.items() if k.startswith("time/")},
        }

    return Job(seed, command, read)


def sac_job(env_id: str, seed: int, total_steps: int, target: float, success: bool) -> Job:
    """`run_sac` in a child process of its own (so it can run beside the others)."""
    spec = json.dumps([env_id, seed, total_steps, target, success])
    command = [sys.executable, str(Path(__file__).resolve()), "--sac-run", spec]

    return Job(seed, command, lambda stdout, wall: json.loads(stdout))


def _stage_metric(store: TrackingStore, parent_id: str, key: str) -> list[MetricPoint]:
    out = []
    for child in store.child_runs(parent_id):
        out.extend(store.metric_history(child.run_id, key))
    return out


def run_sac(env_id: str, seed: int, total_steps: int, target: float, success: bool) -> dict:
    """stable-baselines3 SAC, default settings, evaluated every 1,000 steps on 5 episodes."""
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger

    from mbrl_cli.envs.factory import registered_id

    env_id = registered_id(env_id)  # registers gymnasium-robotics' or dm_control's (shimmy)
    started = time.perf_counter()
    env = gym.make(env_id)
    policy = (
        "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else "MlpPolicy"
    )
    agent = SAC(policy, env, seed=seed, verbose=0)
    # SB3's default logger makes an empty /tmp/SB3-<time> folder at every learn() call.
    agent.set_logger(Logger(folder=None, output_formats=[]))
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


def _machine() -> dict:
    """Where the figures were measured: wall times only compare on the same machine."""
    commit = subprocess.run(  # the tree these benchmarks belong to, wherever they run from
        ["git", "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
        cwd=Path(__file__).resolve().parent,
    ).stdout.strip()
    return {
        "cpu": cpu_name(),
        "cores": len(os.sched_getaffinity(0)),
        "commit": commit or None,
        "date": time.strftime("%Y-%m-%d"),
    }


def machines(runs: list[dict]) -> dict | list[dict]:
    """Where an entry's runs were measured: one machine, or (runs resumed in another
    session, on another machine or commit) each with the seeds it ran. A run recorded
    without one ran here."""
    here = _machine()
    groups: dict[str, tuple[dict, list]] = {}
    for run in runs:
        machine = run.get("machine") or here
        key = json.dumps(machine, sort_keys=True)
        groups.setdefault(key, (machine, []))[1].append(run.get("seed"))
    if len(groups) <= 1:
        return next(iter(groups.values()), (here, []))[0]
    return [{**machine, "seeds": seeds} for machine, seeds in groups.values()]


def merged_with_earlier(
    out: Path, report: dict, same: str, kept_as: Callable[[dict, dict], dict] = lambda e, r: e
) -> dict:
    """The report, with the entries of an earlier one in `out` whose presets this call did
    not run kept (`kept_as(entry, earlier report)` for each), where the two agree on the
    field `same`: a benchmark is often measured a few presets at a time."""
    if not out.exists():
        return report
    earlier = json.loads(out.read_text())
    if earlier.get(same) != report[same]:
        return report
    fresh = {entry["preset"]: entry for entry in report["results"]}
    earlier_results = earlier.get("results", [])
    kept = [fresh.pop(e["preset"], None) or kept_as(e, earlier) for e in earlier_results]
    return {**report, "results": kept + list(fresh.values())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--target", type=float, default=None, help="default: the preset's")
    parser.add_argument("--override", action="append", default=[])
    parser.add_argument(
        "--tracking-uri", default=f"sqlite:///{Path('runs/benchmarks.db').resolve()}"
    )
    parser.add_argument("--vs-sac", action="store_true")
    parser.add_argument("--sac-steps", type=int, default=50_000)
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="runs at a time, each pinned to its share of the cores (1: one after another)",
    )
    parser.add_argument("--out", type=Path, help="also write the JSON to this file")
    parser.add_argument("--sac-run", help=argparse.SUPPRESS)  # internal: one SAC run
    args = parser.parse_args()
    if args.sac_run:
        print(json.dumps(run_sac(*json.loads(args.sac_run))))
        return
    if args.preset is None:
        parser.error("the following arguments are required: --preset")
    Path("runs").mkdir(exist_ok=True)
    config = resolve_task_config(args.preset, args.override)[0]
    success = config.env.id.startswith("Fetch")
    metric = "eval/success_rate" if success else "eval/return_mean"
    preset_target = config.target_success if success else config.target_return
    target = args.target if args.target is not None else preset_target
    if target is None:
        parser.error("the preset names no target_return: pass --target")
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [preset_job(args.preset, s, args.override, args.tracking_uri, metric) for s in seeds]
    if args.vs_sac:
        jobs += [sac_job(config.env.id, s, args.sac_steps, target, success) for s in seeds]
    started = time.perf_counter()
    done = run_jobs(jobs, args.jobs)
    runs, sac = done[: len(seeds)], done[len(seeds) :]
    reached = [steps_to_target(r.get("history", []), target) for r in runs]
    for run, steps in zip(runs, reached, strict=True):
        run["steps_to_target"] = steps
    median = _median_steps(reached)
    result = {
        "preset": args.preset,
        "env": config.env.id,
        "metric": metric,
        "target": target,
        "seeds": seeds,
        "steps_to_target": reached,
        "median_steps_to_target": median,
        "runs": runs,
        "wall_s": time.perf_counter() - started,
        "jobs": args.jobs,
        "machine": machines(runs),
    }
    if args.vs_sac:
        result.update(beside_sac(sac, target, median, args.sac_steps))
        result["sac"]["runs"] = sac
    text = json.dumps(result, indent=2, default=str)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
