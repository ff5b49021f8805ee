"""The README is a user's document that cannot rot: every shell block in it runs here,
literally, with tiny settings slipped in after the preset; its size is bounded; its results
table is the one the benchmarks' JSON generates; its test command is the one CI runs."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CI_MARKER = "<!-- readme-test: run by .ci/run -->"
# Small enough that a block runs in seconds; keys the README's examples sweep are left alone.
TINY = ["collect.seed_steps=100", "loop.env_steps=200", "collect.steps=100",
        "evaluate.episodes=1", "plan.samples=32", "plan.elites=4", "plan.iterations=1",
        "model.updates=20", "model.mlp.max_epochs=2"]  # fmt: skip
STAGE_COMMANDS = {"run", "sweep", "collect", "fit-model", "dream", "train-actor", "plan",
                  "evaluate"}  # fmt: skip

# `mbrl` as the blocks see it: the real CLI, with TINY right after the preset (the block's
# own words come later and win), and `mbrl ui` started, checked to serve, and stopped.
SHIM = """#!{python}
import os, signal, socket, subprocess, sys, time, urllib.request
TINY = {tiny!r}
args = sys.argv[1:]
if args[:1] == ["ui"]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ui = subprocess.Popen([sys.executable, "-m", "mbrl_cli", *args, "--port", str(port)],
                          start_new_session=True)
    deadline, served = time.time() + 120, False
    while time.time() < deadline and ui.poll() is None and not served:
        try:
            served = urllib.request.urlopen(f"http://127.0.0.1:{{port}}/", timeout=5).status == 200
        except OSError:
            time.sleep(1)
    os.killpg(ui.pid, signal.SIGINT)
    try:
        ui.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(ui.pid, signal.SIGKILL)
    sys.exit(0 if served else 1)
if len(args) > 1 and args[0] in {stages!r} and not args[1].startswith("-"):
    args = [args[0], args[1], *TINY, *args[2:]]
os.execv(sys.executable, [sys.executable, "-m", "mbrl_cli", *args])
"""


def shell_blocks(text: str) -> list[tuple[str, str]]:
    """(the line before the fence, the block) for every ```bash block."""
    return [(m.group(1), m.group(2)) for m in
            re.finditer(r"([^\n]*)\n```bash\n(.*?)```", text, flags=re.S)]  # fmt: skip


def test_the_readme_is_a_short_users_document() -> None:
    size = README.stat().st_size
    assert size <= 15 * 1024, f"README.md is {size / 1024:.1f} KB; keep it under 15 KB"


def test_the_readme_and_detailed_results_tables_are_the_generated_ones() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import results_table
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    for page in (README, ROOT / "docs" / "results.md"):
        text = page.read_text()
        assert results_table.rendered(text) == text, (
            "run python benchmarks/results_table.py --write README.md docs/results.md"
        )


def test_the_readme_test_command_is_the_one_ci_runs() -> None:
    marked = [block for before, block in shell_blocks(README.read_text()) if before == CI_MARKER]
    assert len(marked) == 1
    test_command = marked[0].splitlines()[1].split("#")[0].strip()
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert ci_lines[-1] == test_command


BLOCKS = shell_blocks(README.read_text())


@pytest.fixture(scope="module")
def user_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """One folder for all the blocks, as a user follows the README in one terminal: the
    default store lands in its runs/ (created by the first block), `mbrl` is the shim."""
    root = tmp_path_factory.mktemp("readme")
    bin_dir = root / "bin"
    bin_dir.mkdir()
    shim = bin_dir / "mbrl"
    shim.write_text(SHIM.format(python=sys.executable, tiny=TINY, stages=STAGE_COMMANDS))
    shim.chmod(0o755)
    work = root / "work"
    work.mkdir()
    (work / "examples").symlink_to(ROOT / "examples")
    kept = {"MUJOCO_GL", "PYOPENGL_PLATFORM", "OMP_NUM_THREADS", "TMPDIR"}
    env = {k: v for k, v in os.environ.items() if k in kept}
    env.update(PATH=f"{bin_dir}:/usr/bin:/bin", HOME=str(root), PYTHONPATH=str(ROOT))
    return work, env


@pytest.mark.parametrize(
    "block",
    [block for _, block in BLOCKS],
    ids=[f"block{i}" for i in range(len(BLOCKS))],
)
def test_every_readme_shell_block_runs(block: str, user_folder) -> None:
    work, env = user_folder
    if block in {b for before, b in BLOCKS if before == CI_MARKER}:
        # .ci/run installs and runs the tests itself; its main job is the tour's first line,
        # which runs there: check it is the same command rather than run it twice
        main_job = block.splitlines()[0].split("&&", 1)[1].split("#")[0].strip()
        assert any(b.splitlines()[0].split("#")[0].strip() == main_job for _, b in BLOCKS[1:])
        return
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=work, env=env,
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    assert done.returncode == 0, f"{block}\n--- stderr:\n{done.stderr[-3000:]}"
    assert (work / "runs" / "mlflow.db").is_file()
