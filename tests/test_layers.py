"""The package layers point one way: read from the source, every import counted (also those
inside functions, which run as surely as the ones at the top)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mbrl_cli"
ALGORITHMS = ("models", "planning", "actor_critic")
RUNNING = ("tracking", "pipeline", "stages", "sweep", "cli")


def _imports(path: Path) -> set[str]:
    """Absolute module names a file imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    parts = path.relative_to(ROOT).with_suffix("").parts
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([*parts[: -node.level], *([base] if base else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _unit(module: str) -> str | None:
    """The package (or top-level module) of mbrl_cli a module belongs to."""
    parts = module.split(".")
    return parts[1] if parts[0] == "mbrl_cli" and len(parts) > 1 else None


def _graph() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        unit = _unit(".".join(path.relative_to(ROOT).with_suffix("").parts))
        assert unit is not None
        unit = unit.removesuffix("__init__") or "__init__"
        targets = {_unit(m) for m in _imports(path)} - {None, unit}
        edges.setdefault(unit, set()).update(t for t in targets if (PACKAGE / t).exists()
                                             or (PACKAGE / f"{t}.py").exists())  # fmt: skip
    return edges


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one package (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in edges.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return groups


def test_no_two_packages_import_each_other() -> None:
    assert _cycles(_graph()) == []


def test_algorithms_never_reach_up_to_running_and_tracking() -> None:
    edges = _graph()
    wrong = {(a, b) for a in ALGORITHMS for b in edges.get(a, ()) if b in RUNNING}
    assert wrong == set()


def test_config_is_plain_data_without_torch() -> None:
    torch_users = [p.name for p in (PACKAGE / "config").rglob("*.py")
                   if any(m.split(".")[0] == "torch" for m in _imports(p))]  # fmt: skip
    assert torch_users == []


def test_only_tracking_talks_to_mlflow() -> None:
    files = [*PACKAGE.rglob("*.py"), *(ROOT / "benchmarks").rglob("*.py")]
    users = [str(p.relative_to(ROOT)) for p in files
             if any(m.split(".")[0] == "mlflow" for m in _imports(p))]  # fmt: skip
    assert users and all(u.startswith("mbrl_cli/tracking/") for u in users), users


def test_stages_holds_stages_only() -> None:
    from mbrl_cli.stages import STAGES

    modules = {p.stem for p in (PACKAGE / "stages").glob("*.py")} - {"__init__", "registry"}
    defined_in = {stage.run.__module__.rsplit(".", 1)[-1] for stage in STAGES.values()}
    assert modules == defined_in
