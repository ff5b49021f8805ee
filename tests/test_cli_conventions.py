"""CLI conventions people expect: --dry-run opens no run, shell completion, help without
type placeholders on flags, sweep trials named from their settings."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import TINY


def _runs_in(client) -> int:
    experiments = [e.experiment_id for e in client.search_experiments()]
    return len(client.search_runs(experiments)) if experiments else 0


def test_run_dry_run_checks_prints_the_plan_and_opens_no_run(cli, client) -> None:
    before = _runs_in(client)
    result = cli("run", "pendulum-tdmpc", "plan.horizon=7", "--dry-run")
    assert result.exit_code == 0, result.stderr
    out = result.stdout
    assert "loop until loop.env_steps [fit-model -> evaluate -> collect]" in out
    assert "task: Pendulum-v1, state observations 3, 1 action dims, episodes of 200" in out
    assert "  horizon: 7" in out and "no MLflow run was opened" in out
    assert _runs_in(client) == before
    # the checks a real run makes still run: a bad env id is exit 2
    bad = cli("run", "quickstart", "env.id=NoSuchTask-v0", "--dry-run")
    assert bad.exit_code == 2 and "env.id" in bad.stderr


def test_dry_run_touches_no_store(tmp_path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "mbrl_cli", "run", "quickstart", "--dry-run"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert not (tmp_path / "runs").exists()


def test_sweep_dry_run_lists_named_trials_and_the_invalid_ones(cli, client) -> None:
    before = _runs_in(client)
    fixed = [w for w in TINY if not w.startswith("plan.horizon=")]
    result = cli("sweep", "quickstart", *fixed, "plan.horizon=3,0", "seed=0,1", "--dry-run")
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("# sweep quickstart: 4 trials")
    assert "horizon=3 seed=0" in lines[1] and "invalid" not in lines[1]
    assert "horizon=0 seed=1" in lines[4] and "plan.horizon" in lines[4]
    assert _runs_in(client) == before


def test_help_shows_no_type_after_flags_and_an_example() -> None:
    from typer.testing import CliRunner

    from mbrl_cli.cli import app

    for command in (["--help"], ["run", "--help"], ["sweep", "--help"], ["compare", "--help"]):
        text = CliRunner().invoke(app, command, terminal_width=100).output
        assert "<bool>" not in text, command
    run_help = CliRunner().invoke(app, ["run", "--help"], terminal_width=100).output
    assert "--dry-run" in run_help and "--tag" in run_help
    import typer

    group = typer.main.get_command(app)
    commands = [n for n in group.commands if n != "config"] + ["config show", "config schema"]
    for name in commands:
        text = CliRunner().invoke(app, [*name.split(), "--help"], terminal_width=100).output
        assert "Example:" in text, name


def test_shell_completion_offers_commands_and_presets() -> None:
    mbrl = Path(sys.executable).with_name("mbrl")

    def complete(words: str) -> list[str]:
        env = dict(os.environ, _MBRL_COMPLETE="complete_bash", COMP_WORDS=words,
                   COMP_CWORD=str(len(words.split()) - 1))  # fmt: skip
        done = subprocess.run([str(mbrl)], env=env, capture_output=True, text=True, timeout=120)
        return done.stdout.split()

    assert complete("mbrl ru") == ["run", "runs"]
    assert "pendulum-tdmpc" in complete("mbrl run pendulum-")
    assert all(name.startswith("inv") for name in complete("mbrl sweep inv"))


def test_doctor_leaves_the_users_store_alone(cli, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = cli("doctor", store=False)
    assert "tracking store" in result.stderr
    assert not (tmp_path / "runs").exists()  # its MLflow round trip used a temporary store


def test_a_video_of_a_classic_control_task_prints_no_xdg_error(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_RUNTIME_DIR", "SDL_VIDEODRIVER")}
    done = subprocess.run(
        [sys.executable, "-m", "mbrl_cli", "evaluate", "quickstart", "evaluate.policy=random",
         "evaluate.episodes=1", "evaluate.video=true", "system_metrics=false",
         "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "XDG_RUNTIME_DIR" not in done.stderr


def test_quiet_leaves_stderr_empty_but_for_errors(tmp_path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    base = [sys.executable, "-m", "mbrl_cli", "--quiet"]
    done = subprocess.run(
        [*base, "run", "quickstart", *TINY, "collect.policy=random", "evaluate.policy=random",
         "system_metrics=false", "--tracking-uri", uri],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert len(done.stdout.strip()) == 32  # the run id, for scripts
    bad = subprocess.run([*base, "run", "quickstart", "env.id=NoSuchTask-v0"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert bad.returncode == 2 and "env.id" in bad.stderr
