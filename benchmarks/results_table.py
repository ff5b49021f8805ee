"""The README's results and speed tables and docs/results.md's detailed results,
generated from the benchmarks' JSON (never written by hand).

    python benchmarks/results_table.py                    # print the Markdown tables
    python benchmarks/results_table.py --write README.md docs/results.md  # replace them
    python benchmarks/results_table.py --check README.md docs/results.md  # exit 1 if stale

Results: every `benchmarks/results/*.json` that `sample_efficiency.py --out` (one preset)
or `suite.py --out` (a method on each task) wrote, one row per preset or task. The README
has the summary (steps to target per seed and their median, SAC's median beside it
(suite.py --vs-sac), how many seeds end at or above the target, one seed's wall time);
docs/results.md has the details besides: the final evaluation per seed (in the target's
metric), where the wall time went, planning latency, and the machine, thread layout and
commit each seed ran on. Each file gets the tables whose markers it holds.

Speed: `benchmarks/speed/loop-speed.json` (`loop_speed.py --out`: whole runs of this tree
and an older revision, alternating) and `benchmarks/speed/plan-speed.json`
(`plan_speed.py --out`: ms/action beside the matmul floor), one row per preset.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
SPEED = Path(__file__).resolve().parent / "speed"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
DETAIL_BEGIN, DETAIL_END = "<!-- results-detail:begin -->", "<!-- results-detail:end -->"
SPEED_BEGIN, SPEED_END = "<!-- speed:begin -->", "<!-- speed:end -->"
SHARES = (("collect", "time/collect_s"), ("fit", "time/fit_s"), ("actor", "time/actor_s"),
          ("eval", "time/evaluate_s"))  # fmt: skip
COLUMNS = ("preset", "task", "target", "real steps to target, per seed", "median",
           "SAC's median (ratio)", "final evaluation, per seed", "wall per seed", "time split",
           "plan ms/action", "measured on")  # fmt: skip
SUMMARY_COLUMNS = ("preset", "task", "target", "real steps to target, per seed", "median",
                   "SAC's median (ratio)", "seeds that end at the target", "wall per seed",
                   "machine")  # fmt: skip


def _steps(value: float | int | None) -> str:
    return "never" if value is None else f"{int(value):,}"


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def _median_wall(runs: list[dict]) -> str:
    walls = [r["wall_s"] for r in runs if "wall_s" in r]
    return _minutes(statistics.median(walls)) if walls else "-"


def _cpu(name: str) -> str:
    """`Intel(R) Xeon(R) Processor` as `Intel Xeon`: the marks say nothing about speed."""
    return " ".join(w for w in name.replace("(R)", "").split() if w != "Processor")


def _machine_line(machine: dict | list[dict], threads: str) -> str:
    """The machine, thread layout and commit; per group of seeds where they differ."""
    if isinstance(machine, list):
        return " · ".join(f"seed{'s' * (len(m['seeds']) > 1)} "
                          f"{', '.join(str(s) for s in m['seeds'])}: {_machine_line(m, threads)}"
                          for m in machine)  # fmt: skip
    cores = machine.get("cores", "?")
    cpu = _cpu(machine.get("cpu", "?"))
    return (f"{cores} core{'' if cores == 1 else 's'} ({cpu}), {threads}; "
            f"{machine.get('commit', '?')}, {machine.get('date', '?')}")  # fmt: skip


def _split(runs: list[dict]) -> str:
    """Median share of each part of the wall time over the seeds, the parts over 1%."""
    parts = []
    for name, key in SHARES:
        shares = [r["time"][key] / r["time"]["time/wall_s"] for r in runs
                  if r.get("time", {}).get("time/wall_s")]  # fmt: skip
        if shares and statistics.median(shares) >= 0.01:
            parts.append(f"{name} {statistics.median(shares):.0%}")
    return " · ".join(parts) or "-"


def _sac(result: dict) -> str:
    """SAC's median steps to target on the same seeds (suite.py --vs-sac), and how many
    times fewer the preset needed."""
    sac = result.get("sac")
    if sac is None:
        return "-"
    ratio, at_least = result.get("sac_over_mbrl"), result.get("sac_over_mbrl_at_least")
    if ratio:
        return f"{_steps(sac['median_steps_to_target'])} ({ratio:.1f}x)"
    return _steps(sac["median_steps_to_target"]) + (f" (> {at_least:.1f}x)" if at_least else "")


def row(result: dict) -> list[str]:
    runs = result["runs"]
    machine = result.get("machine", {})
    threads = "1 thread per seed, 2 at a time" if result.get("jobs", 1) > 1 else "seeds in turn"
    plan = [r["plan_ms_per_action"] for r in runs if r.get("plan_ms_per_action")]
    target = result["target"]
    return [
        f"`{result['preset']}`",
        result["env"],
        f"success {target:g}" if result["metric"].endswith("success_rate") else f"{target:g}",
        ", ".join(_steps(s) for s in result["steps_to_target"]),
        f"**{_steps(result['median_steps_to_target'])}**",
        _sac(result),
        ", ".join("-" if r.get("final") is None else f"{r['final']:.1f}" for r in runs),
        "-" if (wall := _median_wall(runs)) == "-" else f"{wall} (median)",
        _split(runs),
        f"{statistics.median(plan):.0f}" if plan else "-",
        _machine_line(machine, threads) + _with(result.get("overrides")),
    ]


def _with(overrides: list[str] | None) -> str:
    """Keys a suite set beside the method preset (a value it measured before the preset
    took it on): the commit alone would name another configuration."""
    return f"; with {' '.join(f'`{o}`' for o in overrides)}" if overrides else ""


def _held(result: dict) -> str:
    """Seeds whose final evaluation is at or above the target: reaching it and losing it
    again is not learning the task."""
    finals = [r.get("final") for r in result["runs"]]
    held = sum(f is not None and f >= result["target"] for f in finals)
    return f"{held} of {len(finals)}"


def _cpus(machine: dict | list[dict]) -> str:
    groups = machine if isinstance(machine, list) else [machine]
    return ", ".join(dict.fromkeys(_cpu(m.get("cpu", "?")) for m in groups))


def summary_row(result: dict) -> list[str]:
    """The README's row: the detailed row less per-seed finals, split, latency and commit."""
    wall = _median_wall(result["runs"])
    return [*row(result)[:6], _held(result), wall, _cpus(result.get("machine", {}))]


def _markdown(columns: tuple[str, ...], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def table(results: list[dict]) -> str:
    return _markdown(COLUMNS, [row(r) for r in results])


def summary_table(results: list[dict]) -> str:
    return _markdown(SUMMARY_COLUMNS, [summary_row(r) for r in results])


SPEED_COLUMNS = ("preset", "wall per run", "at {rev}", "speed-up", "median steps to target",
                 "time split", "plan ms/action (matmul floor)", "measured on")  # fmt: skip


def _json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def speed_table(folder: Path = SPEED) -> str:
    """One row per preset: whole-run wall time against a revision, and planning latency
    against its floor, each as measured (a preset only one benchmark ran has '-')."""
    loop, plan = _json(folder / "loop-speed.json"), _json(folder / "plan-speed.json")
    rev = loop.get("against", "?")
    whole = {entry["preset"]: entry for entry in loop.get("results", [])}
    planning = plan.get("presets", {})
    rows = []
    for preset in [*whole, *(p for p in planning if p not in whole)]:
        entry, timed = whole.get(preset), planning.get(preset)
        cells = [f"`{preset}`"] + ["-"] * 5
        if entry is not None:
            cur, old = entry["current"], entry["against"]
            walls = [cur["median_wall_s"], old["median_wall_s"]]
            cells[1:3] = [_minutes(w) if w else "-" for w in walls]
            if len(cur["runs"]) == 1:  # a median of one seed says so
                cells[1] += f" (seed {cur['runs'][0]['seed']})"
            cells[3] = f"{entry['speedup']:.2f}x" if entry.get("speedup") else "-"
            reached = (cur["median_steps_to_target"], old["median_steps_to_target"])
            cells[4] = " / ".join(_steps(r) for r in reached)
            cells[5] = _split(cur["runs"])
        if timed is not None:
            ratio = timed["ms_per_action"] / timed["floor_ms"]
            cells.append(f"{timed['ms_per_action']:.1f} ({timed['floor_ms']:.1f}, {ratio:.1f}x)")
        else:
            cells.append("-")
        where = []
        if entry is not None:
            machine, threads = (
                entry.get("machine", loop.get("machine", {})),
                entry.get("threads", loop.get("threads")),
            )
            where.append(_machine_line(machine, f"{threads} threads"))
        if timed is not None:
            where.append("plan: " + _machine_line(plan.get("machine", {}),
                                                  f"{plan['threads']} threads"))  # fmt: skip
        cells.append(" · ".join(where) or "-")
        rows.append(cells)
    columns = tuple(c.format(rev=rev) for c in SPEED_COLUMNS)
    return _markdown(columns, rows)


def load(folder: Path = RESULTS) -> list[dict]:
    """The results in file order: `PRESET.json` from sample_efficiency.py holds one,
    `suite-METHOD.json` from suite.py one per task."""
    results = []
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        results.extend(data.get("results", [data]))
    return results


def replaced(readme: str, generated: str, begin: str = BEGIN, end: str = END) -> str:
    start, stop = readme.index(begin) + len(begin), readme.index(end)
    return readme[:start] + "\n" + generated + "\n" + readme[stop:]


def rendered(text: str) -> str:
    """The text with each generated table whose markers it holds as the JSON says."""
    results = load()
    tables = ((BEGIN, END, lambda: summary_table(results)),
              (DETAIL_BEGIN, DETAIL_END, lambda: table(results)),
              (SPEED_BEGIN, SPEED_END, speed_table))  # fmt: skip
    for begin, end, generate in tables:
        if begin in text:
            text = replaced(text, generate(), begin, end)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", type=Path, nargs="+", help="replace the tables in these")
    group.add_argument("--check", type=Path, nargs="+", help="exit 1 if a table is stale")
    args = parser.parse_args()
    for path in args.write or []:
        path.write_text(rendered(path.read_text()))
    stale = [path for path in args.check or [] if rendered(path.read_text()) != path.read_text()]
    for path in stale:
        print(f"{path}: a generated table is stale; run --write", file=sys.stderr)
    if stale:
        sys.exit(1)
    if args.write is None and args.check is None:
        results = load()
        print(summary_table(results) + "\n\n" + table(results) + "\n\n" + speed_table())


if __name__ == "__main__":
    main()
