"""Loading the named artifacts that stages hand each other, from a local path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from mbrl_cli.data import Episodes

LOADERS: dict[str, Callable[[Path], Any]] = {"dataset": Episodes.load}


def load_artifact(name: str, path: Path) -> Any:
    return LOADERS[name](path)
