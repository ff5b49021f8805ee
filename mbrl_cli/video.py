"""GIFs of episodes (the MLflow UI shows them inline)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

MAX_SIDE = 128


def save_gif(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """Writes frames as a looping GIF, downsampled by an integer stride to <= 128 px."""
    import imageio.v2 as imageio

    stride = max(1, int(np.ceil(max(frames[0].shape[:2]) / MAX_SIDE)))
    small = [np.ascontiguousarray(f[::stride, ::stride]) for f in frames]
    imageio.mimsave(path, small, duration=1.0 / fps, loop=0)
    return path
