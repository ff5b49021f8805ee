"""The README's results table, generated from the benchmarks' JSON (never written by hand).

    python benchmarks/results_table.py                  # print the Markdown table
    python benchmarks/results_table.py --write README.md  # replace the table in the README
    python benchmarks/results_table.py --check README.md  # exit 1 if the README's is stale

Reads every `benchmarks/results/*.json` that `sample_efficiency.py --out` (one preset) or
`suite.py --out` (a method on each task) wrote: one row per preset or task. A row holds
what that run measured: steps to target per seed and their median, final returns, one
seed's wall time and where it went, planning latency, and the machine, thread layout and
commit it ran on.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
SHARES = (("collect", "time/collect_s"), ("fit", "time/fit_s"), ("actor", "time/actor_s"),
          ("eval", "time/evaluate_s"))  # fmt: skip
COLUMNS = ("preset", "task", "target", "real steps to target, per seed", "median",
           "final return, per seed", "wall per seed", "time split", "plan ms/action",
           "measured on")  # fmt: skip


def _steps(value: float | int | None) -> str:
    return "never" if value is None else f"{int(value):,}"


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def _split(runs: list[dict]) -> str:
    """Median share of each part of the wall time over the seeds, the parts over 1%."""
    parts = []
    for name, key in SHARES:
        shares = [r["time"][key] / r["time"]["time/wall_s"] for r in runs
                  if r.get("time", {}).get("time/wall_s")]  # fmt: skip
        if shares and statistics.median(shares) >= 0.01:
            parts.append(f"{name} {statistics.median(shares):.0%}")
    return " · ".join(parts) or "-"


def row(result: dict) -> list[str]:
    runs = result["runs"]
    machine = result.get("machine", {})
    threads = "1 thread per seed, 2 at a time" if result.get("jobs", 1) > 1 else "seeds in turn"
    plan = [r["plan_ms_per_action"] for r in runs if r.get("plan_ms_per_action")]
    walls = [r["wall_s"] for r in runs if "wall_s" in r]
    target = result["target"]
    return [
        f"`{result['preset']}`",
        result["env"],
        f"success {target:g}" if result["metric"].endswith("success_rate") else f"{target:g}",
        ", ".join(_steps(s) for s in result["steps_to_target"]),
        f"**{_steps(result['median_steps_to_target'])}**",
        ", ".join("-" if r.get("final") is None else f"{r['final']:.1f}" for r in runs),
        f"{_minutes(statistics.median(walls))} (median)" if walls else "-",
        _split(runs),
        f"{statistics.median(plan):.0f}" if plan else "-",
        f"{machine.get('cores', '?')} cores ({machine.get('cpu', '?')}), {threads}; "
        f"{machine.get('commit', '?')}, {machine.get('date', '?')}",
    ]


def table(results: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + " --- |" * len(COLUMNS)]
    lines += ["| " + " | ".join(row(r)) + " |" for r in results]
    return "\n".join(lines)


def load(folder: Path = RESULTS) -> list[dict]:
    """The results in file order: `PRESET.json` from sample_efficiency.py holds one,
    `suite-METHOD.json` from suite.py one per task."""
    results = []
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        results.extend(data.get("results", [data]))
    return results


def replaced(readme: str, generated: str) -> str:
    start, end = readme.index(BEGIN) + len(BEGIN), readme.index(END)
    return readme[:start] + "\n" + generated + "\n" + readme[end:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", type=Path, help="replace the table in this file")
    group.add_argument("--check", type=Path, help="exit 1 if this file's table is stale")
    args = parser.parse_args()
    generated = table(load())
    if args.write is not None:
        args.write.write_text(replaced(args.write.read_text(), generated))
    elif args.check is not None:
        current = args.check.read_text()
        if replaced(current, generated) != current:
            print(f"{args.check}: the results table is stale; run --write", file=sys.stderr)
            sys.exit(1)
    else:
        print(generated)


if __name__ == "__main__":
    main()
