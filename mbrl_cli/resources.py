"""Where the bundled presets and pipelines are, in a source tree and in an installed wheel."""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def bundled_dir(name: str) -> Path:
    """`presets` or `pipelines`: inside the package once installed, at the repo top level
    in a source checkout (an editable install)."""
    for candidate in (_PACKAGE_DIR / name, _PACKAGE_DIR.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"mbrl is installed without its {name}/ folder")
