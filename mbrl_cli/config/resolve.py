"""Config resolution, done once: preset (with `extends`) <- overrides, then one validation.

Errors name the dotted key or the file, so the CLI can print one line and exit 2.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from mbrl_cli.config.schema import RunConfig
from mbrl_cli.errors import UserError
from mbrl_cli.resources import bundled_dir

PRESET_SUFFIX = ".yaml"
SHOWN_CHARS = 80  # of a bad value echoed in an error line


def shown(value: Any) -> str:
    """A value as an error line shows it: its repr, cut to SHOWN_CHARS."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else f"{text[:SHOWN_CHARS]}... ({len(text)} chars)"


@dataclass(frozen=True)
class Preset:
    name: str
    path: Path
    description: str


def list_presets() -> list[Preset]:
    presets = []
    for path in sorted(bundled_dir("presets").glob(f"*{PRESET_SUFFIX}")):
        data = _read_yaml(path)
        presets.append(Preset(path.stem, path, str(data.get("description", ""))))
    return presets


def _preset_path(name_or_path: str) -> Path:
    as_path = Path(name_or_path)
    if as_path.suffix in (".yaml", ".yml") or "/" in name_or_path:
        if not as_path.is_file():
            raise UserError(f"preset file not found: {name_or_path}")
        return as_path
    path = bundled_dir("presets") / f"{name_or_path}{PRESET_SUFFIX}"
    if not path.is_file():
        known = ", ".join(p.name for p in list_presets())
        raise UserError(f"unknown preset '{name_or_path}' (known: {known})")
    return path


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start}); a preset is YAML") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise UserError(f"{path}:{where} invalid YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{path}: a preset must be a mapping of config keys")
    return data


def load_preset(name_or_path: str, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The preset's raw config tree, with `extends: other-preset` merged underneath."""
    path = _preset_path(name_or_path).resolve()
    if path in _seen:
        raise UserError(f"{path}: `extends` forms a cycle")
    data = _read_yaml(path)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    base = load_preset(str(parent), (*_seen, path))
    return _deep_merge(base, data)


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def parse_override(word: str) -> tuple[str, Any]:
    """`plan.horizon=5` -> ("plan.horizon", 5); the value is parsed as YAML."""
    key, sep, raw = word.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"override {shown(word)} is not of the form key=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        raise UserError(f"{key}: value {shown(raw)} is not valid YAML") from None
    return key, value


def apply_override(tree: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """A copy of `tree` with the dotted `key` set; unknown keys are caught by validation."""
    parts = key.split(".")
    tree = dict(tree)
    node = tree
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part, {})
        if not isinstance(child, dict):
            prefix = ".".join(parts[: depth + 1])
            raise UserError(f"{key}: '{prefix}' is a value, not a section")
        node[part] = dict(child)
        node = node[part]
    node[parts[-1]] = value
    return tree


def _validation_message(exc: ValidationError) -> str:
    problems = []
    for error in exc.errors():
        address = ".".join(str(p) for p in error["loc"]) or "config"
        if error["type"] == "extra_forbidden":
            problems.append(f"{address}: unknown key")
        elif error["type"] == "value_error" and isinstance(error.get("input"), dict):
            problems.append(str(error["ctx"]["error"]))  # a section's rule: it names its keys
        else:
            got = error.get("input")
            echo = "" if isinstance(got, dict) else f" (got {shown(got)})"
            problems.append(f"{address}: {error['msg']}{echo}")
    return "; ".join(problems)


def resolve_config(preset: str, overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """The one place a RunConfig is built: defaults <- preset file <- overrides. A config
    with `auto` values (derived from the task) is built by `envs.derive.resolve_task_config`,
    which fills them in the tree before this same validation."""
    return validate_tree(config_tree(preset, overrides))


def config_tree(preset: str, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The preset file with the overrides applied, before validation."""
    tree = load_preset(preset)
    for word in overrides:
        tree = apply_override(tree, *parse_override(word))
    return tree


def validate_tree(tree: dict[str, Any]) -> RunConfig:
    try:
        return RunConfig.model_validate(tree)
    except ValidationError as exc:
        raise UserError(_validation_message(exc)) from None


def flatten_config(config: RunConfig) -> dict[str, Any]:
    """Dotted address -> value: the MLflow params, so `plan.horizon` is a UI column."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(f"{prefix}.{key}" if prefix else key, value)
        else:
            flat[prefix] = node

    walk("", config.model_dump(mode="json"))
    return flat


def config_hash(config: RunConfig) -> str:
    canonical = json.dumps(config.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def config_yaml(config: RunConfig) -> str:
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
