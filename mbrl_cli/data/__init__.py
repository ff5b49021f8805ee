"""Real and imagined experience: whole episodes, saved as `.npz`."""

from mbrl_cli.data.episodes import Episodes
from mbrl_cli.data.open_episode import OpenEpisode

__all__ = ["Episodes", "OpenEpisode"]
