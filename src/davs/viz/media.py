"""Videos of episodes: the one writer behind ``davs demo`` and ``davs record``."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

__all__ = ["LEGEND", "legend_handles", "write_video"]

#: what the colours in the pictures are (the scene's colours, :mod:`davs.sim.scene`)
LEGEND = (("cube", (0.1, 0.2, 0.9)), ("end-effector", (0.9, 0.2, 0.2)),
          ("bag and rim", (0.2, 0.6, 0.3)), ("obstacle", (0.55, 0.55, 0.55)))


def legend_handles() -> list:
    """Matplotlib patches for :data:`LEGEND`."""
    from matplotlib.patches import Patch

    return [Patch(color=c, label=name) for name, c in LEGEND]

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
