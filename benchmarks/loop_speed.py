"""Whole runs of the current tree against a git revision, side by side; prints JSON.

    python benchmarks/loop_speed.py --presets quickstart,pendulum-tdmpc --against 617820f
        [--seeds 0,1,2] [--threads 2] [--override key=value ...] [--out FILE] [--resume]

The revision is checked out into a temporary git worktree. For each preset and seed, one
`mbrl run` of each tree runs in turn (current, revision, current, ...: alternating, so a
machine that slows down over the hour slows both alike), one at a time, each with the same
seed, thread count and overrides, into a store of its own. The JSON gives each run's wall
time (the process, start to end) and steps to the preset's target, and per preset the
median wall times, their ratio (revision / current: above 1 means the current tree is
faster) and the median steps to target of each tree, and where the current tree's time
went (its time/ metrics). Every finished run is appended to a state file
(benchmarks/measurements/loop-speed-REV.jsonl) as it ends, so a killed comparison goes on
with `--resume`, running only what is missing; the current tree's runs are kept under the
git ids of its code, presets, pipelines and pyproject.toml (with `+changes` where those
differ from the commit), so a resume after a commit of docs or benchmarks alone reuses
them, and one after a change of code runs them again. `--out` replaces the presets
this call ran and keeps the file's others (against the same revision), each entry with the
commit, threads and machine it was measured with: a slow preset is measured on its own day.
Never run it beside another timed job.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sample_efficiency import (  # this folder
    State,
    _machine,
    _median_steps,
    merged_with_earlier,
    steps_to_target,
)

ROOT = Path(__file__).resolve().parents[1]


def _run(tree: Path, preset: str, seed: int, threads: int, overrides: list[str], store: Path):
    """One `mbrl run` of `tree`'s code (its own package on PYTHONPATH), timed as a process."""
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS=str(threads),
               MKL_NUM_THREADS=str(threads))  # fmt: skip
    uri = f"sqlite:///{store}"
    command = [sys.executable, "-m", "mbrl_cli", "run", preset, f"seed={seed}", *overrides,
               "--json", "--tracking-uri", uri]  # fmt: skip
    started = time.perf_counter()
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        return {"seed": seed, "wall_s": wall, "error": done.stderr.strip().splitlines()[-1:]}
    summary = json.loads(done.stdout)
    history, metrics = _records(tree, env, uri, summary["run_id"])
    return {"seed": seed, "wall_s": wall, "run_id": summary["run_id"], "history": history,
            "final": metrics.get("final/eval_return_mean"),
            "time": {k: v for k, v in metrics.items() if k.startswith("time/")}}  # fmt: skip


def _records(tree: Path, env: dict[str, str], uri: str, run_id: str) -> tuple[list, dict]:
    """The run's eval/return_mean history and last metrics, read with that tree's mlflow."""
    script = ("import json, sys; from mlflow.tracking import MlflowClient; "
              "c = MlflowClient(sys.argv[1]); "
              "h = c.get_metric_history(sys.argv[2], 'eval/return_mean'); "
              "print(json.dumps([[[m.step, m.value] for m in h], "
              "c.get_run(sys.argv[2]).data.metrics]))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", script, uri, run_id], cwd=tree, env=env,
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    history, metrics = json.loads(out)
    return history, metrics


CODE = ("mbrl_cli", "presets", "pipelines", "pyproject.toml")  # what a run's time depends on


def _git(tree: Path, *words: str) -> str:
    return subprocess.run(["git", "-C", str(tree), *words], capture_output=True, text=True,
                          check=False).stdout.strip()  # fmt: skip


def _changes(tree: Path) -> str:
    """'+changes' where the tree's code differs from its commit, else ''."""
    changed = _git(tree, "status", "--porcelain", "--untracked-files=no", "--", *CODE)
    return "+changes" if changed else ""


def _tree_version(tree: Path) -> str:
    """The commit of `tree`, marked when its code differs from it."""
    return _git(tree, "rev-parse", "--short", "HEAD") + _changes(tree)


def code_key(tree: Path) -> str:
    """The key of the current tree's runs: the git ids of what they run (another commit
    with the same code measures the same thing; other code, not)."""
    ids = _git(tree, "rev-parse", *(f"HEAD:{path}" for path in CODE)).split()
    return f"code-{hashlib.sha1(' '.join(ids).encode()).hexdigest()[:10]}" + _changes(tree)


def _target(tree: Path, preset: str, overrides: list[str]) -> float | None:
    script = ("import sys; from mbrl_cli.envs.derive import resolve_task_config; "
              "print(resolve_task_config(sys.argv[1], sys.argv[2:])[0].target_return)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", script, preset, *overrides], cwd=tree,
                         env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True,
                         text=True, check=True).stdout.strip()  # fmt: skip
    return None if out == "None" else float(out)


def merged(out: Path | None, report: dict) -> dict:
    """The report, each entry with the commit and machine it ran on, and with the presets
    of an earlier one in `out` against the same revision that this call did not run kept."""
    report = {**report, "results": [_measured_as(e, report) for e in report["results"]]}
    return report if out is None else merged_with_earlier(out, report, "against", _measured_as)


def _measured_as(entry: dict, report: dict) -> dict:
    """An entry with the threads, seeds, overrides and machine (and commit) it ran with."""
    keys = ("threads", "seeds", "overrides", "machine")  # the machine names the commit
    where = {k: report[k] for k in keys if k in report}
    return {**where, **entry}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="quickstart,pendulum-tdmpc")
    parser.add_argument("--against", required=True, help="a git revision to compare with")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    parser.add_argument("--override", action="append", default=[])
    parser.add_argument("--out", type=Path)
    parser.add_argument("--state", type=Path, help="default: measurements/loop-speed-REV.jsonl")
    parser.add_argument("--resume", action="store_true", help="reuse the runs that finished")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    measurements = ROOT / "benchmarks" / "measurements"
    state = State(args.state or measurements / f"loop-speed-{args.against}.jsonl", args.resume)
    current = _tree_version(ROOT)
    keys = {"current": f"current@{code_key(ROOT)}", "against": "against"}
    with tempfile.TemporaryDirectory(prefix="loop-speed-") as scratch:
        other = Path(scratch) / "against"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q",
                        str(other), args.against], check=True)  # fmt: skip
        try:
            trees = {"current": ROOT, "against": other}
            results = []
            for preset in args.presets.split(","):
                target = _target(ROOT, preset, args.override)
                runs: dict[str, list[dict]] = {"current": [], "against": []}
                for seed in seeds:
                    order = ("current", "against") if seed % 2 == 0 else ("against", "current")
                    for name in order:
                        key = f"{keys[name]}/{preset}/{seed}"
                        result = state.done.get(key)
                        if result is None:
                            store = Path(scratch) / f"{name}-{preset}-{seed}.db"
                            result = _run(trees[name], preset, seed, args.threads,
                                          args.override, store)  # fmt: skip
                            state.add(key, result)
                        runs[name].append(result)
                entry: dict = {"preset": preset, "target": target}
                for name, done in runs.items():
                    walls = [r["wall_s"] for r in done if "error" not in r]
                    reached = [steps_to_target(r.get("history", []), target)
                               if target is not None else None for r in done]  # fmt: skip
                    entry[name] = {
                        "runs": done,
                        "median_wall_s": statistics.median(walls) if walls else None,
                        "steps_to_target": reached,
                        "median_steps_to_target": _median_steps(reached),
                    }
                cur, old = entry["current"]["median_wall_s"], entry["against"]["median_wall_s"]
                entry["speedup"] = old / cur if cur and old else None
                results.append(entry)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                            str(other)], check=False)  # fmt: skip
    report = {
        "against": args.against,
        "current": current,
        "threads": args.threads,
        "seeds": seeds,
        "overrides": args.override,
        "machine": _machine(),
        "results": results,
    }
    report = merged(args.out, report)
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
