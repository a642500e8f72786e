"""Videos of episodes: the one writer behind ``davs demo`` and ``davs record``."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

__all__ = ["LEGEND", "legend_handles", "video_frame", "write_video"]

#: what the colours in the pictures are (the scene's colours, :mod:`davs.sim.scene`)
LEGEND = (("cube", (0.1, 0.2, 0.9)), ("end-effector", (0.9, 0.2, 0.2)),
          ("bag and rim", (0.2, 0.6, 0.3)), ("obstacle", (0.55, 0.55, 0.55)))


def legend_handles() -> list:
    """Matplotlib patches for :data:`LEGEND`."""
    from matplotlib.patches import Patch

    return [Patch(color=c, label=name) for name, c in LEGEND]


def video_frame(top_rgb: np.ndarray, bottom_rgb: np.ndarray, t: int,
                success: bool) -> np.ndarray:
    """One video frame in a filmstrip's layout: the step count (and, once reached, a green
    SUCCESS) on top, two views one over the other, the colour legend below.

    Args:
        top_rgb: ``(H1, W, 3)`` uint8 upper view (the demo: third person; ``davs record``:
            the perceiver's camera, as in each one's filmstrip).
        bottom_rgb: ``(H2, W, 3)`` uint8 lower view.
        t: the env step the views show.
        success: the episode has succeeded by then.

    Returns:
        ``(H, W', 3)`` uint8, ``H`` and ``W'`` even (H.264 needs it).
    """
    from PIL import Image, ImageDraw

    w = max(top_rgb.shape[1], bottom_rgb.shape[1])
    w += w % 2
    head, row, per_row = 14, 12, max(1, w // 80)  # 80 px fits a swatch and "bag and rim"
    body = head + top_rgb.shape[0] + bottom_rgb.shape[0]
    h = body + 2 + row * -(-len(LEGEND) // per_row)
    h += h % 2
    img = Image.new("RGB", (w, h), (255, 255, 255))
    img.paste(Image.fromarray(np.ascontiguousarray(top_rgb)), (0, head))
    img.paste(Image.fromarray(np.ascontiguousarray(bottom_rgb)), (0, head + top_rgb.shape[0]))
    draw = ImageDraw.Draw(img)
    draw.text((2, 1), f"t = {t}", fill=(0, 0, 0))
    if success:
        draw.text((56, 1), "SUCCESS", fill=(0, 150, 0))
    for k, (name, colour) in enumerate(LEGEND):
        x, y = (k % per_row) * (w // per_row) + 2, body + 2 + (k // per_row) * row
        draw.rectangle([x, y + 1, x + 7, y + 8], fill=tuple(round(255 * c) for c in colour))
        draw.text((x + 10, y), name, fill=(0, 0, 0))
    return np.asarray(img)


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
