"""Synthetic RGB-D frames with a known green ring, for the davs.real tests."""

from __future__ import annotations

import numpy as np

from davs.real.interfaces import Intrinsics, RGBDFrame

GREEN = (20, 190, 40)
BEIGE = (184, 168, 140)
BLUE = (25, 50, 230)


def ring_frame(intr: Intrinsics, t_world_camera: np.ndarray, centre: np.ndarray,
               radius: float, width: float, floor_z: float = 0.0,
               cube: tuple[np.ndarray, float] | None = None) -> RGBDFrame:
    """Ray-cast a frame: a green annulus (``radius`` +- ``width``/2, horizontal, about
    ``centre``) on a beige horizontal plane at the annulus' height, a floor below at
    ``floor_z``; optionally a blue horizontal square ``(centre, half side)`` at the same
    height. Every pixel's depth is exact (along the optical axis)."""
    rows, cols = np.mgrid[0:intr.height, 0:intr.width].astype(float)
    d_cam = np.stack([(cols - intr.cx) / intr.fx, (rows - intr.cy) / intr.fy,
                      np.ones_like(rows)], axis=-1)  # z = 1
    r = t_world_camera[:3, :3]
    o = t_world_camera[:3, 3]
    d_w = d_cam @ r.T
    h = float(centre[2])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (h - o[2]) / d_w[..., 2]  # ray parameter = depth, since d_cam has z = 1
    hit = o + s[..., None] * d_w
    rr = np.hypot(hit[..., 0] - centre[0], hit[..., 1] - centre[1])
    rgb = np.empty((intr.height, intr.width, 3), np.uint8)
    rgb[:] = BEIGE
    on = (s > 0) & (np.abs(rr - radius) <= width / 2)
    rgb[on] = GREEN
    if cube is not None:
        c, half = cube
        sq = (s > 0) & (np.abs(hit[..., 0] - c[0]) <= half) & (np.abs(hit[..., 1] - c[1]) <= half)
        rgb[sq] = BLUE
    depth = np.where(s > 0, s, 0.0).astype(np.float32)
    return RGBDFrame(rgb, depth, intr)
