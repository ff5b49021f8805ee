"""Loading the named artifacts that stages hand each other, from a local path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from mbrl_cli.data import Episodes


def _load_episodes(path: Path, device: Any) -> Episodes:
    return Episodes.load(path)


def _load_model(path: Path, device: Any) -> Any:
    from mbrl_cli.models.checkpoint import ModelCheckpoint

    return ModelCheckpoint.load(path, device)


def _load_actor(path: Path, device: Any) -> Any:
    from mbrl_cli.actor_critic.checkpoint import ActorCheckpoint

    return ActorCheckpoint.load(path, device)


LOADERS: dict[str, Callable[[Path, Any], Any]] = {
    "actor": _load_actor,
    "dataset": _load_episodes,
    "imagined": _load_episodes,
    "model": _load_model,
}


def load_artifact(name: str, path: Path, device: Any) -> Any:
    return LOADERS[name](path, device)
