"""One method preset, unchanged, on a suite of tasks and seeds (beside SAC); prints JSON.

    python benchmarks/suite.py --method tdmpc --tasks pendulum,invpendulum --seeds 0,1,2,3,4
        [--jobs 2] [--vs-sac] [--resume] [--out benchmarks/results/suite-tdmpc.json]

Each (task, seed) is `mbrl run METHOD env.id=... loop.env_steps=BUDGET target_return=T
evaluate.every=E` — what describes the task, nothing about the method — in a process of
its own, two at a time with `--jobs 2` (each pinned to its own core). Every finished run is
appended to a state file beside the store as it ends, so a killed suite continues with
`--resume` and runs only what is missing; a run the kill stopped after a checkpoint goes on
from it (`mbrl run --resume`: each run is tagged `bench.suite_run` with its state file and
key), so a seed longer than a session still ends. With `--vs-sac`, stable-baselines3 SAC runs on
the same tasks and seeds (its evaluation every 1,000 steps on 5 episodes). HalfCheetah's
target is SAC's median return after 100,000 steps, measured first (it needs --vs-sac).
The JSON's `results` are in the format of sample_efficiency.py's, one per task, so
`results_table.py` renders them into the README's table and docs/results.md. `--out`
replaces the entries of the tasks this call ran and keeps the file's others.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sample_efficiency import (  # this folder, on sys.path when run as a script
    State,
    _median_steps,
    beside_sac,
    machines,
    merged_with_earlier,
    preset_job,
    run_jobs,
    sac_job,
    steps_to_target,
)

from mbrl_cli.tracking import TrackingStore
from mbrl_cli.tracking import tags as tag

SAC_REFERENCE_STEPS = 100_000
SUITE_RUN_TAG = "bench.suite_run"  # "<state file>/<key>" on each method run


@dataclass(frozen=True)
class Task:
    """What describes a task, and nothing about a method."""

    name: str
    env_id: str
    target: float | None  # None: SAC's median return at SAC_REFERENCE_STEPS
    budget: int
    every: int  # evaluation cadence in real steps
    success: bool = False  # the target is a success rate
    pixels: bool = False
    seeds: int | None = None  # at most this many seeds (the costly ones)

    def overrides(self, target: float) -> list[str]:
        words = [f"env.id={self.env_id}", f"loop.env_steps={self.budget}",
                 f"evaluate.every={self.every}"]  # fmt: skip
        words += (
            ["target_return=null", f"target_success={target}"]
            if self.success
            else [f"target_return={target}"]
        )
        return words + (["env.obs=pixels"] if self.pixels else [])


TASKS = {
    t.name: t
    for t in (
        Task("pendulum", "Pendulum-v1", -200, 2_000, 200),
        Task("invpendulum", "InvertedPendulum-v5", 950, 5_000, 500),
        Task("reacher", "Reacher-v5", -6, 5_000, 500),
        Task("fetchreach", "FetchReach-v4", 0.9, 5_000, 500, success=True),
        Task("cartpole-swingup", "dm_control/cartpole-swingup-v0", 800, 20_000, 2_000),
        Task("reacher-easy", "dm_control/reacher-easy-v0", 900, 20_000, 2_000),
        Task("halfcheetah", "HalfCheetah-v5", None, 20_000, 2_000, seeds=3),
        Task("invpendulum-pixels", "InvertedPendulum-v5", 500, 20_000, 2_000, pixels=True),
    )
}


def _key(kind: str, task: Task, seed: int) -> str:
    return f"{kind}/{task.name}/{seed}"


def _merged(out: Path, report: dict) -> dict:
    """The report, with the tasks of an earlier one of the same method in `out` that this
    call did not run kept: a suite is often measured a few tasks at a time, with or
    without SAC."""
    return merged_with_earlier(out, report, "method")


def _unfinished_run(uri: str, suite_run: str) -> str | None:
    """The newest run of this suite entry that stopped after a checkpoint without
    finishing (a killed session): `mbrl run --resume` of it goes on from there."""
    store = TrackingStore(uri)
    try:
        for run in store.runs_tagged(SUITE_RUN_TAG, suite_run):
            on_disk = store.is_remote or store.checkpoint_dir(run.run_id).is_dir()
            if run.status != "FINISHED" and tag.LAST_CHECKPOINT in run.tags and on_disk:
                return run.run_id
    finally:
        store.close()
    return None


def _run(pending: list[tuple[str, object]], state: State, jobs: int) -> None:
    keys = [key for key, _ in pending]
    run_jobs([job for _, job in pending], jobs, lambda i, result: state.add(keys[i], result))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", required=True, help="a method preset: tdmpc, dreamer, pets")
    parser.add_argument("--tasks", default=",".join(TASKS), help=f"of {', '.join(TASKS)}")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--vs-sac", action="store_true")
    parser.add_argument("--sac-steps", type=int, default=50_000)
    parser.add_argument("--resume", action="store_true", help="reuse the runs that finished")
    parser.add_argument(
        "--override", action="append", default=[], help="extra key=value for every run"
    )
    parser.add_argument(
        "--tracking-uri", default=f"sqlite:///{Path('runs/benchmarks.db').resolve()}"
    )
    parser.add_argument("--out", type=Path, help="also write the JSON to this file")
    args = parser.parse_args()
    unknown = [t for t in args.tasks.split(",") if t not in TASKS]
    if unknown:
        parser.error(f"unknown task {unknown[0]} (known: {', '.join(TASKS)})")
    tasks = [TASKS[t] for t in args.tasks.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    Path("runs").mkdir(exist_ok=True)
    # runs with other overrides or SAC budgets are other runs: their own state file
    digest = hashlib.sha256(json.dumps([args.override, args.sac_steps]).encode()).hexdigest()
    state = State(Path(f"runs/suite-{args.method}-{digest[:8]}.jsonl"), args.resume)
    started = time.perf_counter()

    # HalfCheetah's target first: SAC's median return at 100k steps
    targets = {t.name: t.target for t in tasks}
    for task in [t for t in tasks if t.target is None]:
        if not args.vs_sac:
            parser.error(f"{task.name}'s target is SAC's return at 100k steps: add --vs-sac")
        task_seeds = seeds[: task.seeds or len(seeds)]
        keys = {s: _key("sac-reference", task, s) for s in task_seeds}
        pending = [
            (keys[s], sac_job(task.env_id, s, SAC_REFERENCE_STEPS, float("inf"), False))
            for s in task_seeds
            if keys[s] not in state.done
        ]
        _run(pending, state, args.jobs)
        finals = [state.done[keys[s]]["history"][-1][1] for s in task_seeds]
        targets[task.name] = round(statistics.median(finals), 1)

    pending = []
    for task in tasks:
        metric = "eval/success_rate" if task.success else "eval/return_mean"
        for seed in seeds[: task.seeds or len(seeds)]:
            key = _key(args.method, task, seed)
            if key not in state.done:
                words = [*task.overrides(targets[task.name]), *args.override]
                suite_run = f"{state.path.stem}/{key}"
                resume_run = _unfinished_run(args.tracking_uri, suite_run) if args.resume else None
                tags = {SUITE_RUN_TAG: suite_run}
                job = preset_job(args.method, seed, words, args.tracking_uri, metric,
                                 tags=tags, resume_run=resume_run)  # fmt: skip
                pending.append((key, job))
            if args.vs_sac and _key("sac", task, seed) not in state.done:
                job = sac_job(task.env_id, seed, args.sac_steps, targets[task.name], task.success)
                pending.append((_key("sac", task, seed), job))
    _run(pending, state, args.jobs)

    results = []
    for task in tasks:
        target = targets[task.name]
        task_seeds = seeds[: task.seeds or len(seeds)]
        runs = [state.done.get(_key(args.method, task, s), {"seed": s, "error": "missing"})
                for s in task_seeds]  # fmt: skip
        reached = [steps_to_target(r.get("history", []), target) for r in runs]
        for run, steps in zip(runs, reached, strict=True):
            run["steps_to_target"] = steps
        entry = {
            "preset": f"{args.method} on {task.name}",
            "env": task.env_id + (" (pixels)" if task.pixels else ""),
            "metric": "eval/success_rate" if task.success else "eval/return_mean",
            "target": target,
            "budget": task.budget,
            "seeds": task_seeds,
            "steps_to_target": reached,
            "median_steps_to_target": _median_steps(reached),
            "runs": runs,
            "jobs": args.jobs,
            "overrides": args.override,  # beside the method preset, for every run
            "machine": machines(runs),
        }
        if args.vs_sac:
            sac = [state.done.get(_key("sac", task, s), {}) for s in task_seeds]
            entry.update(beside_sac(sac, target, entry["median_steps_to_target"], args.sac_steps))
        results.append(entry)
    report = {"method": args.method, "results": results, "wall_s": time.perf_counter() - started}
    text = json.dumps(report, indent=2, default=str)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        merged = _merged(args.out, report)
        args.out.write_text(json.dumps(merged, indent=2, default=str) + "\n")
    print(text)
    missing = sum("error" in r for e in results for r in e["runs"])
    sys.exit(1 if missing else 0)


if __name__ == "__main__":
    main()
