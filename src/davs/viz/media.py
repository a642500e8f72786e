"""Videos of episodes: the one writer behind ``davs demo`` and ``davs record``."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from davs.viz.scene_view import LegendEntry

__all__ = ["LazyFrames", "legend_handles", "video_frame", "write_video"]

log = logging.getLogger(__name__)


def legend_handles(entries: Sequence[LegendEntry]) -> list:
    """Matplotlib legend handles for a scene's legend
    (:func:`davs.viz.scene_view.scene_legend`), one per entry, in its kind: a patch for a
    surface, a line for a drawn line, a ring for a ringed object."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    out = []
    for e in entries:
        if e.kind == "line":
            out.append(Line2D([], [], color=e.colour, linewidth=2.5, label=e.name))
        elif e.kind == "ring":
            out.append(Line2D([], [], color=e.colour, marker="o", markersize=9,
                              markerfacecolor="none", markeredgewidth=2, linestyle="none",
                              label=e.name))
        else:
            out.append(Patch(color=e.colour, label=e.name))
    return out


def _font(px: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=px)
    except (TypeError, OSError):  # an old Pillow or no FreeType: the fixed bitmap font
        return ImageFont.load_default()


def video_frame(views: Sequence[tuple[str, np.ndarray]], t: int, success: bool,
                legend: Sequence[LegendEntry], caption: str = "") -> np.ndarray:
    """One video frame: the step count (and, once reached, a green SUCCESS) and a caption on
    top, the views side by side under their titles, the scene's legend below.

    Args:
        views: ``(title, (H, W, 3) uint8)`` pairs, left to right (the demo: third person,
            then the perceiver's camera).
        t: the env step the views show.
        success: the episode has succeeded by then.
        legend: what the views show (:func:`davs.viz.scene_view.scene_legend`).
        caption: drawn on the right of the top line (e.g. the policy, env and scene).

    Returns:
        ``(H', W', 3)`` uint8, ``H'`` and ``W'`` even (H.264 needs it).
    """
    from PIL import Image, ImageDraw

    if not views:
        raise ValueError("video_frame needs at least one view")
    gap = 6
    view_h = max(v.shape[0] for _, v in views)
    w = sum(v.shape[1] for _, v in views) + gap * (len(views) - 1)
    px = max(10, round(view_h / 30))  # text size: 16 px at 480 px views
    font, small = _font(px), _font(max(9, round(0.85 * px)))
    head = 2 * px + 8
    # Legend: entries left to right, wrapped to the frame's width.
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    sw = round(1.6 * px)  # swatch width
    cells = [sw + 6 + probe.textlength(e.name, font=small) + 2 * px for e in legend]
    rows, x = [[]], 0.0
    for k, c in enumerate(cells):
        if rows[-1] and x + c > w:
            rows.append([])
            x = 0.0
        rows[-1].append(k)
        x += c
    row_h = round(1.5 * px)
    h = head + view_h + 6 + row_h * len(rows) + 4
    h += h % 2
    w_out = w + w % 2
    img = Image.new("RGB", (w_out, h), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    draw.text((6, 3), f"t = {t}", fill=(0, 0, 0), font=font)
    if success:
        draw.text((6 + probe.textlength(f"t = {t}   ", font=font), 3), "SUCCESS",
                  fill=(0, 150, 0), font=font)
    if caption:
        draw.text((w - 6 - probe.textlength(caption, font=font), 3), caption, fill=(0, 0, 0),
                  font=font)
    x = 0
    for title, v in views:
        img.paste(Image.fromarray(np.ascontiguousarray(v)), (x, head))
        tw = probe.textlength(title, font=small)
        draw.text((x + (v.shape[1] - tw) / 2, head - px - 3), title, fill=(60, 60, 60),
                  font=small)
        x += v.shape[1] + gap
    y = head + view_h + 6
    for row in rows:
        x = 6.0
        for k in row:
            e = legend[k]
            col = tuple(round(255 * c) for c in e.colour)
            cy = y + row_h / 2
            if e.kind == "line":
                draw.line([x, cy, x + sw, cy], fill=col, width=max(2, px // 5))
            elif e.kind == "ring":
                r = px / 2
                draw.ellipse([x + sw / 2 - r, cy - r, x + sw / 2 + r, cy + r], outline=col,
                             width=max(2, px // 6))
            else:
                draw.rectangle([x, cy - px / 2, x + sw, cy + px / 2], fill=col)
            draw.text((x + sw + 6, cy - px / 2), e.name, fill=(0, 0, 0), font=small)
            x += cells[k]
        y += row_h
    return np.asarray(img)


class LazyFrames(Sequence):
    """A sequence of video frames made when read (``make(i)`` for frame ``i``), so that a
    long episode's frames need not all be held at once."""

    def __init__(self, n: int, make: Callable[[int], np.ndarray]) -> None:
        self._n, self._make = int(n), make

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):  # noqa: ANN001 - int or slice, as Sequence's
        if isinstance(i, slice):
            return [self._make(k) for k in range(*i.indices(self._n))]
        if not -self._n <= i < self._n:
            raise IndexError(i)
        return self._make(i % self._n)


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float, repeat: int = 1,
                hold: int = 0) -> Path:
    """Write ``(H, W, 3)`` uint8 frames as an H.264 MP4 (imageio-ffmpeg, yuv420p, which
    every player reads), or as a GIF beside it when no ffmpeg backend works; returns the
    file written.

    Args:
        frames: one frame per env step, all of one size (a :class:`LazyFrames` will do).
        path: the ``.mp4`` to write.
        fps: the file's frame rate.
        repeat: video frames per step (a step then lasts ``repeat / fps`` s, while the file
            keeps a frame rate every player handles).
        hold: extra video frames of the last step, so that its end can be seen.
    """
    import imageio.v2 as imageio

    if repeat < 1 or hold < 0:
        raise ValueError(f"need repeat >= 1 and hold >= 0, got {repeat}, {hold}")
    if len(frames) == 0:
        raise ValueError("write_video needs at least one frame")
    path = Path(path)
    try:
        with imageio.get_writer(path, fps=fps, macro_block_size=1, codec="libx264",
                                pixelformat="yuv420p", quality=7) as writer:
            for f in frames:
                for _ in range(repeat):
                    writer.append_data(f)
            last = frames[-1]
            for _ in range(hold):
                writer.append_data(last)
        return path
    except Exception as exc:  # noqa: BLE001 - no ffmpeg backend: GIF instead
        log.warning("MP4 writing failed (%s); writing a GIF instead", exc)
        path.unlink(missing_ok=True)
        gif = path.with_suffix(".gif")
        imageio.mimwrite(gif, list(frames), duration=repeat / fps)
        return gif
