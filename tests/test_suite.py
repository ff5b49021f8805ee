"""benchmarks/suite.py: a method preset on a task, resumable — a second call with --resume
runs nothing that finished and reports the same figures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# random acting: what is tested is the bookkeeping, not learning
TINY = ["collect.seed_steps=100", "collect.steps=100", "loop.env_steps=200",
        "evaluate.episodes=1", "plan.samples=32", "plan.elites=4", "plan.iterations=1",
        "model.mlp.max_epochs=2", "collect.policy=random", "evaluate.policy=random"]  # fmt: skip


def _command(tmp_path: Path, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "benchmarks" / "suite.py"), "--method", "pets",
            "--tasks", "pendulum", "--seeds", "0",
            "--tracking-uri", f"sqlite:///{tmp_path / 'bench.db'}",
            *(f"--override={w}" for w in TINY), *extra]  # fmt: skip


def _suite(tmp_path: Path, *extra: str) -> dict:
    command = _command(tmp_path, *extra)
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def test_the_suite_runs_a_method_preset_and_resumes_without_rerunning(tmp_path) -> None:
    first = _suite(tmp_path)
    [entry] = first["results"]
    assert entry["preset"] == "pets on pendulum" and entry["target"] == -200
    [run] = entry["runs"]
    assert run["history"] and run["history"][-1][0] == 200  # evaluated at the budget's end
    again = _suite(tmp_path, "--resume")
    assert again["results"][0]["runs"][0]["run_id"] == run["run_id"]  # reused, not re-run
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'bench.db'}")
    experiment = client.get_experiment_by_name("bench-pets")
    parents = [r for r in client.search_runs([experiment.experiment_id])
               if "mlflow.parentRunId" not in r.data.tags]  # fmt: skip
    assert len(parents) == 1


def test_a_run_killed_with_its_suite_goes_on_from_its_checkpoint_on_resume(tmp_path) -> None:
    """The end of a session kills the suite and its run at once (SIGKILL to the group);
    `--resume` continues that run from its last checkpoint instead of starting it again."""
    longer = ["--override=loop.env_steps=500", "--override=checkpoint.every=100"]
    victim = subprocess.Popen(_command(tmp_path, *longer), cwd=tmp_path, text=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 300
    while not list((tmp_path / "checkpoints").glob("*/ckpt-000002")):
        assert victim.poll() is None, victim.stderr.read()[-2000:] if victim.stderr else ""
        assert time.monotonic() < deadline
        time.sleep(0.1)
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    (killed,) = [p.name for p in (tmp_path / "checkpoints").iterdir()]
    [entry] = _suite(tmp_path, *longer, "--resume")["results"]
    [run] = entry["runs"]
    assert run["run_id"] == killed and "wall_s_since_resume" in run and "wall_s" not in run
    assert run["history"][-1][0] == 500  # evaluated at the budget's end
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'bench.db'}")
    assert client.get_run(killed).info.status == "FINISHED"
    assert client.get_run(killed).data.tags["mbrl.resumed_from"].startswith("ckpt-")


def test_the_results_table_puts_sacs_median_and_the_ratio_beside_the_methods(monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import results_table

    result = {"preset": "tdmpc on reacher", "env": "Reacher-v5", "metric": "eval/return_mean",
              "target": -6, "steps_to_target": [1400, 800, 800], "median_steps_to_target": 800,
              "runs": [{"final": -3.3}, {"final": -3.3}, {"final": -3.0}]}  # fmt: skip
    column = results_table.COLUMNS.index("SAC's median (ratio)")
    assert results_table.row(result)[column] == "-"  # no SAC in that run
    beside = {**result, "sac": {"median_steps_to_target": 8000}, "sac_over_mbrl": 10.0}
    assert results_table.row(beside)[column] == "8,000 (10.0x)"
    never = {**result, "sac": {"median_steps_to_target": None}, "sac_over_mbrl": None,
             "sac_over_mbrl_at_least": 62.5}  # fmt: skip
    assert results_table.row(never)[column] == "never (> 62.5x)"


def test_the_summary_counts_only_seeds_whose_last_evaluation_holds_the_target(
    monkeypatch,
) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import results_table

    lost = {"preset": "tdmpc on invpendulum", "env": "InvertedPendulum-v5",
            "metric": "eval/return_mean", "target": 950, "median_steps_to_target": 2600,
            "steps_to_target": [2600, 2000, None], "machine": {"cpu": "Intel(R) Xeon(R) Processor"},
            "runs": [{"final": 1000.0, "wall_s": 60}, {"final": 83.2, "wall_s": 120},
                     {"final": 227.6, "wall_s": 90}]}  # fmt: skip
    summary = dict(zip(results_table.SUMMARY_COLUMNS, results_table.summary_row(lost), strict=True))
    assert summary["seeds that end at the target"] == "1 of 3"  # the 2nd reached, then lost it
    assert summary["wall per seed"] == "1.5 min"  # the median seed
    assert summary["machine"] == "Intel Xeon"


def test_out_keeps_the_tasks_an_earlier_call_measured_and_replaces_the_ones_run_again(
    tmp_path, monkeypatch
) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import suite

    out = tmp_path / "suite.json"

    def report(*entries: tuple[str, int]) -> dict:
        return {"method": "tdmpc",
                "results": [{"preset": f"tdmpc on {t}", "median_steps_to_target": n}
                            for t, n in entries]}  # fmt: skip

    out.write_text(json.dumps(report(("a", 1), ("b", 2))))
    again = report(("b", 3), ("c", 4))
    merged = suite._merged(out, again)
    assert [(e["preset"], e["median_steps_to_target"]) for e in merged["results"]] == [
        ("tdmpc on a", 1), ("tdmpc on b", 3), ("tdmpc on c", 4)]  # fmt: skip
    other = {"method": "pets", "results": [{"preset": "pets on a"}]}
    assert suite._merged(out, other) == other  # another method's file is not mixed in


def test_loop_speed_out_keeps_earlier_presets_with_the_machine_they_ran_on(
    tmp_path, monkeypatch
) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import loop_speed
    import results_table

    def report(commit: str, day: str, *presets: str) -> dict:
        machine = {"cpu": "AMD EPYC", "cores": 2, "commit": commit, "date": day}
        parts = ("collect", "fit", "actor", "evaluate")
        spent = {f"time/{part}_s": 2.5 for part in parts} | {"time/wall_s": 10.0}
        runs = [{"seed": 0, "wall_s": 10.0, "time": spent}]
        side = {"runs": runs, "median_wall_s": 10.0, "median_steps_to_target": 600}
        entries = [{"preset": p, "current": side, "against": {**side, "median_wall_s": 30.0},
                    "speedup": 3.0} for p in presets]  # fmt: skip
        return {"against": "617820f", "current": commit, "threads": 2, "seeds": [0],
                "machine": machine, "results": entries}  # fmt: skip

    out = tmp_path / "speed" / "loop-speed.json"
    out.parent.mkdir()
    out.write_text(json.dumps(report("aaaaaaa", "2026-12-24", "quickstart", "pendulum-tdmpc")))
    later = loop_speed.merged(out, report("bbbbbbb", "2026-12-25", "pendulum-tdmpc", "x"))
    assert [e["preset"] for e in later["results"]] == ["quickstart", "pendulum-tdmpc", "x"]
    kept, again = later["results"][0], later["results"][1]
    assert kept["machine"]["commit"] == "aaaaaaa" and again["machine"]["commit"] == "bbbbbbb"
    out.write_text(json.dumps(later))
    rows = results_table.speed_table(out.parent).splitlines()[2:]
    assert "aaaaaaa, 2026-12-24" in rows[0] and "bbbbbbb, 2026-12-25" in rows[1]
    assert "| 10 s (seed 0) |" in rows[0]  # a median of one seed says so
    other = {**report("ccccccc", "2026-12-26", "quickstart"), "against": "0000000"}
    alone = loop_speed.merged(out, other)["results"]  # another revision's: not mixed in
    assert [(e["preset"], e["machine"]["commit"]) for e in alone] == [("quickstart", "ccccccc")]


def test_loop_speed_reuses_runs_across_commits_of_docs_alone(tmp_path, monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import loop_speed

    def git(*words: str) -> None:
        subprocess.run(["git", "-C", str(tmp_path), *words], check=True, capture_output=True)

    for path in ("mbrl_cli/run.py", "presets/a.yaml", "pipelines/b.yaml", "pyproject.toml",
                 "README.md"):  # fmt: skip
        (tmp_path / path).parent.mkdir(exist_ok=True)
        (tmp_path / path).write_text("one\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    first = loop_speed.code_key(tmp_path)
    (tmp_path / "README.md").write_text("two\n")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qam", "docs")
    assert loop_speed.code_key(tmp_path) == first
    (tmp_path / "mbrl_cli" / "run.py").write_text("two\n")
    assert loop_speed.code_key(tmp_path) == first + "+changes"
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qam", "code")
    assert loop_speed.code_key(tmp_path) not in (first, first + "+changes")


def test_runs_resumed_on_another_machine_say_which_seeds_ran_where(monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import results_table
    import sample_efficiency

    amd = {"cpu": "AMD EPYC", "cores": 2, "commit": "e916f49", "date": "2026-12-20"}
    intel = {"cpu": "Intel Xeon", "cores": 2, "commit": "0db33cd", "date": "2026-12-21"}
    runs = [{"seed": 0, "machine": amd}, {"seed": 1, "machine": amd},
            {"seed": 2, "machine": intel}]  # fmt: skip
    assert sample_efficiency.machines(runs[:2]) == amd
    both = sample_efficiency.machines(runs)
    assert both == [{**amd, "seeds": [0, 1]}, {**intel, "seeds": [2]}]
    line = results_table._machine_line(both, "seeds in turn")
    assert line == (
        "seeds 0, 1: 2 cores (AMD EPYC), seeds in turn; e916f49, 2026-12-20 · "
        "seed 2: 2 cores (Intel Xeon), seeds in turn; 0db33cd, 2026-12-21"
    )
