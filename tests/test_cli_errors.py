"""Bad input: exit 2, one line naming the key or file, no traceback, no run left RUNNING."""

from __future__ import annotations

import pytest

from tests.conftest import running_runs


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["run", "quickstart", "collect.stepz=5"], "collect.stepz"),
        (["run", "quickstart", "collect.steps=lots"], "collect.steps"),
        (["run", "quickstart", "collect.steps=-1"], "collect.steps"),
        (["run", "quickstart", "evaluate.episodes=0"], "evaluate.episodes"),
        (["run", "quickstart", "env.id=NoSuchEnv-v0"], "env.id"),
        (["run", "no-such-preset"], "unknown preset 'no-such-preset'"),
        (["run", "quickstart", "pipeline=nope"], "pipeline"),
        (
            [
                "collect",
                "quickstart",
                "collect.policy=random",
                "--dataset",
                "runs:/0123456789abcdef/dataset",
            ],
            "runs:/0123",
        ),
        (
            [
                "collect",
                "quickstart",
                "collect.policy=random",
                "--dataset",
                "/no/such/episodes.npz",
            ],
            "/no/such/episodes.npz",
        ),
        (["collect", "quickstart"], "collect.policy=planner needs a model"),
        (["run", "pendulum-pets", "plan.use_value=true"], "plan.use_value"),
        (["run", "quickstart", "plan.elites=999"], "plan.elites"),
        (["run", "pendulum-pets", "plan.value_at=every_step"], "plan.value_at=every_step"),
        (["run", "tdmpc", "plan.value_at=every_step", "plan.use_value=false"], "plan.use_value"),
        (["run", "quickstart", "device=tpu"], "device"),
        (["run", "quickstart", "loop.stop_at_target=true"], "evaluate.in_loop"),
        (["run", "quickstart", "model.goal_relabel=0.8"], "model.goal_relabel needs a goal task"),
        (["config", "show", "quickstart", "env.obs=depth"], "env.obs"),
    ],
)
def test_bad_input_exits_2_naming_the_key(cli, client, args, named) -> None:
    result = cli(*args, store=args[0] != "config")
    assert result.exit_code == 2, result.output
    assert named in result.stderr
    assert "Traceback" not in result.output
    assert result.stdout == ""
    assert running_runs(client) == []


def test_invalid_yaml_preset_file_exits_2(cli, client, tmp_path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("env: [unclosed\n")
    result = cli("run", str(path))
    assert result.exit_code == 2
    assert "bad.yaml" in result.stderr and "invalid YAML" in result.stderr
    assert running_runs(client) == []


def test_truncated_dataset_file_exits_2(cli, tmp_path) -> None:
    path = tmp_path / "episodes.npz"
    path.write_bytes(b"PK\x03\x04 not really a zip")
    result = cli("collect", "quickstart", "collect.policy=random", "--dataset", str(path))
    assert result.exit_code == 2
    assert "episodes.npz" in result.stderr


def test_version_and_help(cli) -> None:
    assert "mbrl 0.1.0" in cli("--version", store=False).stdout
    helped = cli("--help", store=False).stdout
    for command in ("run", "collect", "evaluate", "presets", "config"):
        assert command in helped


def test_a_model_from_another_code_version_is_refused_with_both_versions(
    cli, client, tmp_path
) -> None:
    import torch

    from mbrl_cli.config.schema import EnvConfig, ModelConfig
    from mbrl_cli.envs import describe_env
    from mbrl_cli.models.checkpoint import ModelCheckpoint

    cfg = ModelConfig(kind="tdmpc", hidden=32, layers=2, latent_dim=16)
    payload = ModelCheckpoint.fresh(cfg, describe_env(EnvConfig()), "cpu").payload()
    payload.update(format=1, mbrl_version="0.0.9")
    torch.save(payload, tmp_path / "model.pt")
    result = cli("plan", "pendulum-tdmpc", "--model", str(tmp_path / "model.pt"))
    assert result.exit_code == 2
    assert "written by mbrl 0.0.9 in artifact format 1" in result.output
    assert "Traceback" not in result.output and not running_runs(client)
