"""Typed configs: one Pydantic model per stage, resolved once from preset and overrides."""

from mbrl_cli.config.resolve import (
    config_hash,
    flatten_config,
    list_presets,
    load_preset,
    resolve_config,
)
from mbrl_cli.config.schema import RunConfig

__all__ = [
    "RunConfig",
    "config_hash",
    "flatten_config",
    "list_presets",
    "load_preset",
    "resolve_config",
]
