"""GIFs of episodes (the MLflow UI shows them inline)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

SIDE = 256  # a watchable size: larger renders are strided down, 64x64 frames scaled up


def _resized(frame: np.ndarray) -> np.ndarray:
    """To about SIDE pixels by an integer factor (nearest pixels: no blur, no new colours)."""
    side = max(frame.shape[:2])
    if side > SIDE:
        stride = int(np.ceil(side / SIDE))
        return np.ascontiguousarray(frame[::stride, ::stride])
    scale = max(1, SIDE // side)
    return np.ascontiguousarray(frame.repeat(scale, axis=0).repeat(scale, axis=1))


def _captioned(frame: np.ndarray, text: str) -> np.ndarray:
    """The text in the top-left corner, white on a dark band, readable on any scene."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    box = draw.textbbox((4, 2), text)
    draw.rectangle((0, 0, box[2] + 4, box[3] + 3), fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(image)


def save_gif(
    frames: list[np.ndarray], path: Path, fps: int, captions: list[str] | None = None
) -> Path:
    """Writes frames as a looping GIF about SIDE pixels wide, each with its caption (e.g.
    the return so far) when given."""
    import imageio.v2 as imageio

    shown = [_resized(f[..., -3:]) for f in frames]  # stacked frames: the newest 3 channels
    if captions is not None:
        shown = [_captioned(f, c) for f, c in zip(shown, captions, strict=True)]
    imageio.mimsave(path, shown, duration=1.0 / fps, loop=0)
    return path
