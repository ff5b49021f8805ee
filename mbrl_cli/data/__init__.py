"""Real and imagined experience: whole episodes, saved as `.npz`."""

from mbrl_cli.data.episodes import Episodes

__all__ = ["Episodes"]
