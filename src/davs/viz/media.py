"""Videos of episodes: the one writer behind ``davs demo`` and ``davs record``."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

__all__ = ["write_video"]

log = logging.getLogger(__name__)


def write_video(frames: list[np.ndarray], path: str | Path, fps: int) -> Path:
    """Write ``(H, W, 3)`` uint8 frames as an MP4 (imageio-ffmpeg), or as a GIF beside it
    when no ffmpeg backend works; returns the file written."""
    import imageio.v2 as imageio

    path = Path(path)
    try:
        imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
        return path
    except Exception as exc:  # noqa: BLE001 - no ffmpeg backend: GIF instead
        log.warning("MP4 writing failed (%s); writing a GIF instead", exc)
        gif = path.with_suffix(".gif")
        imageio.mimwrite(gif, frames, duration=1.0 / fps)
        return gif
