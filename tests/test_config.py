"""Config resolution: presets, `extends`, overrides, and errors that name the key."""

from __future__ import annotations

import json
import re

import pytest
import yaml
from pydantic import ValidationError

from mbrl_cli.config import flatten_config, list_presets, resolve_config
from mbrl_cli.config.resolve import parse_override
from mbrl_cli.envs.derive import resolve_task_config
from mbrl_cli.errors import UserError


def test_quickstart_resolves_with_overrides() -> None:
    overrides = ["collect.steps=300", "env.id=Reacher-v5", "seed=3"]
    config = resolve_task_config("quickstart", overrides)[0]
    assert config.collect.steps == 300
    assert config.env.id == "Reacher-v5"
    assert config.seed == 3
    flat = flatten_config(config)
    assert flat["collect.steps"] == 300 and flat["env.id"] == "Reacher-v5"


def test_override_values_are_yaml() -> None:
    assert parse_override("target_return=-200.5") == ("target_return", -200.5)
    assert parse_override("evaluate.video=true") == ("evaluate.video", True)
    assert parse_override("env.max_episode_steps=null") == ("env.max_episode_steps", None)


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("collect.stepz=5", "collect.stepz: unknown key"),
        ("collect.steps=many", "collect.steps"),
        ("collect.steps=-5", "collect.steps"),
        ("env.obs=depth", "env.obs"),
        ("nosuch=1", "nosuch: unknown key"),
        ("seed.x=1", "seed.x"),
    ],
)
def test_bad_overrides_name_the_key(override: str, named: str) -> None:
    with pytest.raises(UserError, match=named.replace(".", r"\.")):
        resolve_task_config("quickstart", [override])


def test_stop_at_target_without_a_target_is_a_user_error() -> None:
    with pytest.raises(UserError, match=r"loop\.stop_at_target needs target_return"):
        resolve_task_config("quickstart", ["target_return=null", "loop.stop_at_target=true"])


def test_configs_are_frozen() -> None:
    config = resolve_task_config("quickstart")[0]
    with pytest.raises(ValidationError):
        config.collect.steps = 5  # type: ignore[misc]


def test_preset_file_with_extends(tmp_path) -> None:
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({"extends": "quickstart", "collect": {"steps": 123}}))
    config = resolve_task_config(str(path))[0]
    assert config.collect.steps == 123
    assert config.env.id == "Pendulum-v1"  # inherited


def test_invalid_yaml_names_the_file(tmp_path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("collect: {steps: [1, 2\n")
    with pytest.raises(UserError, match="broken.yaml"):
        resolve_config(str(path))


def test_every_bundled_preset_validates() -> None:
    presets = list_presets()
    assert "quickstart" in [p.name for p in presets]
    for preset in presets:
        assert preset.description, preset.name
        resolve_task_config(preset.name)  # method presets derive values from the task


def test_config_show_and_schema(cli) -> None:
    shown = cli("config", "show", "quickstart", "collect.steps=77", store=False)
    assert shown.exit_code == 0
    assert yaml.safe_load(shown.stdout)["collect"]["steps"] == 77
    schema = cli("config", "schema", store=False)
    assert schema.exit_code == 0
    assert "collect" in json.loads(schema.stdout)["properties"]


def test_presets_command_lists_names(cli) -> None:
    listed = cli("presets", store=False)
    assert listed.exit_code == 0
    assert listed.stdout.splitlines()[0].split()[0] in [p.name for p in list_presets()]
    assert any(line.startswith("quickstart ") for line in listed.stdout.splitlines())


def _fields(model: type, prefix: str = ""):
    from pydantic import BaseModel

    for name, field in model.model_fields.items():
        yield f"{prefix}{name}", field
        if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            yield from _fields(field.annotation, f"{prefix}{name}.")


def test_every_config_field_and_section_says_what_it_means() -> None:
    from mbrl_cli.config import RunConfig

    undescribed = [address for address, field in _fields(RunConfig) if not field.description]
    assert undescribed == []


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["plan.elites=300", "plan.samples=200"], "plan.elites (300) must not exceed plan.samples"),
        (["plan.min_std=3", "plan.max_std=2"], "plan.min_std (3.0) must not exceed plan.max_std"),
        (["model.latent_dim=60"], "model.latent_dim (60) must be a multiple of model.tdmpc"),
        (["plan.discount=0.9"], "plan.discount (0.9) must equal model.discount (0.975)"),
    ],
)
def test_rules_between_config_values_are_refused_at_resolution(
    overrides: list[str], named: str
) -> None:
    """`mbrl config show` refuses what a run would refuse, before anything is built."""
    with pytest.raises(UserError, match=re.escape(named)):
        resolve_task_config("pendulum-tdmpc", overrides)
