"""Perception from the rig's sensors only (numpy + OpenCV).

The pipeline of one step (:class:`Perceiver`):

1. **Rim** (the SOI): the bag's green opening rim is segmented in HSV
   (:func:`hsv_mask`); its pixels are back-projected with their depth and the camera's
   intrinsics (:func:`deproject`, OpenCV pinhole: ``x = (col - cx) z / fx``,
   ``y = (row - cy) z / fy``) and moved to the world frame by the camera's extrinsics
   ``T_world_camera`` (:func:`to_world`). The camera is the overhead one or the perceiver's
   own (``soi_source``). The thousands of rim points are reduced to at most ``soi_points``
   SOI points (:func:`soi_from_points`): the median point of each azimuth bin around the
   bag's vertical axis, in angular order. The axis is the vertical line through the
   settled bag's bottom centre, V0 less the task's ``focus_offset`` (the rig's world frame
   is the sim's, with V0 at its origin). It must run through the mouth: about a line
   outside it (v3's V0 is 0.6 units off the axis) a full ring spans only part of the
   azimuths, so it fills only some bins (v3's opened rim: 12-14 of 36), each mixing points
   of the near and the far lip. A partial ring (the perceiver's own view) fills only some
   bins; the DAVS is built from what is there.
2. **The policy's image** matches the sim camera: a square, ``fov_deg`` (45 deg) wide,
   ``image_size`` (64) pixels, looking along the D435's optical axis. :class:`FovMap`
   samples the D435 frame at the sim pixels' rays (nearest pixel, as the sim's renderer
   point-samples). With the D435's colour intrinsics at 640 x 480 (``fx = fy = 615``, a
   55.0 x 42.6 deg view) the sim's 45 x 45 deg square is the centred 509.5 x 509.5 px
   region: horizontally it is columns 65-575 of 640 (the D435's wider view beyond is
   cropped), vertically it is 29.5 px taller than the frame, so the centre rays of the sim's
   two top and two bottom pixel rows (4 of 64 rows; 1.2 deg of view at each edge) fall
   outside it and are filled with "unknown" (far depth, no rim, no cube). One sim pixel
   spans about 8 x 8 D435 pixels.
3. **Heat map** (channel 1): Gaussian blobs (:func:`davs.perception.soi_heatmap`) at the
   policy-image pixels of the SOI points that are visible there: in the view, and not
   behind the depth image by more than ``visibility_tolerance_units``
   (:func:`davs.perception.visible_points`, the sim's own test).
4. **Cube** (success): blue pixels of the policy image over its area, as the sim's cube
   fraction.

Everything the env hands the policy is in sim units (``metres / scale_m_per_unit``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from davs import perception as sim_perception
from davs.real.config import RealConfig
from davs.real.interfaces import Intrinsics, RGBDFrame
from davs.real.transforms import gl_view_from_camera_pose

__all__ = ["FovMap", "Perceived", "Perceiver", "deproject", "hsv_mask", "rim_points_world",
           "soi_from_points", "to_world"]


def hsv_mask(rgb: np.ndarray, low: tuple[int, int, int], high: tuple[int, int, int],
             open_px: int = 3) -> np.ndarray:
    """``(H, W)`` bool: pixels of ``rgb`` ``(H, W, 3)`` uint8 within the HSV box.

    Args:
        low, high: inclusive OpenCV HSV bounds (H 0-179, S and V 0-255).
        open_px: side of the morphological opening that removes isolated pixels (0: none).
    """
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got shape {rgb.shape}")
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    m = cv2.inRange(hsv, np.array(low, np.uint8), np.array(high, np.uint8))
    if open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((open_px, open_px), np.uint8))
    return m > 0


def deproject(rows: np.ndarray, cols: np.ndarray, depth: np.ndarray,
              intr: Intrinsics) -> np.ndarray:
    """``(N, 3)`` points in the OpenCV camera frame of pixels ``(rows, cols)`` at ``depth``.

    Args:
        rows, cols: ``(N,)`` pixel coordinates (centres at integers).
        depth: ``(N,)`` depth along the optical axis.
        intr: the camera's intrinsics.
    """
    z = np.asarray(depth, dtype=float)
    x = (np.asarray(cols, dtype=float) - intr.cx) * z / intr.fx
    y = (np.asarray(rows, dtype=float) - intr.cy) * z / intr.fy
    return np.stack([x, y, z], axis=1)


def to_world(points_camera: np.ndarray, t_world_camera: np.ndarray) -> np.ndarray:
    """``(N, 3)`` world points of ``(N, 3)`` camera-frame points."""
    p = np.asarray(points_camera, dtype=float)
    return p @ t_world_camera[:3, :3].T + t_world_camera[:3, 3]


def rim_points_world(mask: np.ndarray, frame: RGBDFrame, t_world_camera_m: np.ndarray,
                     depth_range_m: tuple[float, float], max_points: int) -> np.ndarray:
    """World points (metres) of the ``mask`` pixels that have a valid depth.

    Args:
        mask: ``(H, W)`` bool segmentation of ``frame``.
        frame: the RGB-D frame.
        t_world_camera_m: ``(4, 4)`` camera pose, metres.
        depth_range_m: depths outside it (and 0, "unknown") are dropped.
        max_points: a deterministic uniform subsample above this count.

    Returns:
        ``(N, 3)`` float, world frame, metres.
    """
    d = frame.depth_m
    lo, hi = depth_range_m
    valid = mask & np.isfinite(d) & (d > lo) & (d < hi)
    rows, cols = np.nonzero(valid)
    if len(rows) > max_points:
        keep = np.linspace(0, len(rows) - 1, max_points).round().astype(int)
        rows, cols = rows[keep], cols[keep]
    pts = deproject(rows, cols, d[rows, cols], frame.intrinsics)
    return to_world(pts, t_world_camera_m)


def soi_from_points(points_world: np.ndarray, centre_world: np.ndarray, bins: int,
                    min_per_bin: int = 3) -> np.ndarray:
    """Reduce rim points to at most ``bins`` SOI points, in angular order.

    The points are binned by azimuth about the vertical (world z) line through
    ``centre_world``; each bin with at least ``min_per_bin`` points gives its
    component-wise median. A bin starts at azimuth ``-pi`` (world -x).

    Args:
        points_world: ``(N, 3)`` rim points.
        centre_world: ``(3,)`` a point on the bag's vertical axis (same frame and unit);
            the line must run through the mouth (module docstring).
        bins: the number of azimuth bins (the sim's 36 rim vertices).

    Returns:
        ``(M, 3)`` with ``M <= bins`` (``(0, 3)`` when nothing was seen).
    """
    p = np.asarray(points_world, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 3))
    c = np.asarray(centre_world, dtype=float)
    az = np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0])
    idx = np.minimum(((az + math.pi) / (2 * math.pi) * bins).astype(int), bins - 1)
    order = np.argsort(idx, kind="stable")
    idx, p = idx[order], p[order]
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
    ends = np.r_[starts[1:], len(idx)]
    out = [np.median(p[s:e], axis=0) for s, e in zip(starts, ends, strict=True)
           if e - s >= min_per_bin]
    return np.array(out).reshape(-1, 3)


class FovMap:
    """Nearest-pixel resampling of a D435 frame into the sim camera's square view.

    Args:
        intr: the D435 colour intrinsics (depth is aligned to colour).
        fov_deg: the sim camera's vertical (and horizontal: it is square) field of view.
        size: the sim image side (pixels).

    Attributes:
        map_cols, map_rows: ``(size, size)`` float32 D435 pixel coordinates of each sim
            pixel's centre ray.
        valid: ``(size, size)`` bool, the ray falls inside the D435 frame.
    """

    def __init__(self, intr: Intrinsics, fov_deg: float, size: int) -> None:
        self.intrinsics, self.fov_deg, self.size = intr, float(fov_deg), int(size)
        t = math.tan(math.radians(fov_deg) / 2)
        k = (np.arange(size) + 0.5) / size * 2 - 1  # NDC of the pixel centres
        x = k[None, :] * t  # image right
        y = k[:, None] * t  # image down (row 0 at the top): OpenCV y
        self.map_cols = np.broadcast_to(intr.cx + intr.fx * x, (size, size)).astype(np.float32)
        self.map_rows = np.broadcast_to(intr.cy + intr.fy * y, (size, size)).astype(np.float32)
        self.valid = ((self.map_cols > -0.5) & (self.map_cols < intr.width - 0.5)
                      & (self.map_rows > -0.5) & (self.map_rows < intr.height - 0.5))

    def apply(self, image: np.ndarray, fill: float) -> np.ndarray:
        """``(size, size[, C])`` resampled ``image`` (``(H, W[, C])``); ``fill`` outside."""
        if image.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(f"image is {image.shape[:2]}, the intrinsics say "
                             f"{(self.intrinsics.height, self.intrinsics.width)}")
        src = image.astype(np.uint8) if image.dtype == bool else image
        out = cv2.remap(src, self.map_cols, self.map_rows, cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        out[~self.valid] = fill
        return out.astype(bool) if image.dtype == bool else out


@dataclass(frozen=True)
class Perceived:
    """What perception made of one step (sim units, world frame).

    Attributes:
        image: ``(2, n, n)`` uint8 policy image (quantised depth, SOI heat map).
        soi_world: ``(M, 3)`` SOI points (M may be 0).
        ring_pixels: ``(M, 2)`` their ``(row, col)`` in the policy image (NaN behind).
        ring_visible_mask: ``(M,)`` visible in the policy image.
        ring_total: the number of SOI bins (the full ring's count).
        rim_pixels: rim pixels segmented in the SOI camera's frame.
        cube_pixels: blue pixels in the policy image.
        cube_depth: median depth of those pixels (units; NaN without any).
        depth_units: ``(n, n)`` float policy-image depth (far where unknown).
    """

    image: np.ndarray
    soi_world: np.ndarray
    ring_pixels: np.ndarray
    ring_visible_mask: np.ndarray
    ring_total: int
    rim_pixels: int
    cube_pixels: int
    cube_depth: float
    depth_units: np.ndarray


class Perceiver:
    """The pipeline of the module docstring, for one rig and one sim camera model.

    Args:
        cfg: the rig.
        image_size, fov_deg, depth_range: the sim env's (``CubeBagConfig``).
        perceiver_intrinsics: of the perceiver's camera.
        near, far: the policy view's clip planes (units; the sim camera's).
        axis_world_units: ``(3,)`` a point on the bag's vertical axis (world frame, units),
            about which the rim points are binned (module docstring; only its ``x, y``
            count). None: the sphere centre V0, right for a task whose ``focus_offset``
            has no ``x, y`` (v0).
    """

    def __init__(self, cfg: RealConfig, image_size: int, fov_deg: float,
                 depth_range: tuple[float, float], perceiver_intrinsics: Intrinsics,
                 near: float = 0.1, far: float = 12.0,
                 axis_world_units: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.axis_world_units = (np.asarray(cfg.centre_world_units, dtype=float).copy()
                                 if axis_world_units is None
                                 else np.asarray(axis_world_units, dtype=float).reshape(3))
        self.n = int(image_size)
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.fov_map = FovMap(perceiver_intrinsics, fov_deg, image_size)
        self.projection = sim_perception.perspective(fov_deg, 1.0, near, far)

    def _fov_map_for(self, intr: Intrinsics) -> FovMap:
        if intr != self.fov_map.intrinsics:  # the device reported other intrinsics
            self.fov_map = FovMap(intr, self.fov_map.fov_deg, self.n)
        return self.fov_map

    def soi(self, frame: RGBDFrame, t_world_camera_m: np.ndarray,
            depth_range_m: tuple[float, float]) -> tuple[np.ndarray, int]:
        """``(soi_world (M, 3) units, rim pixel count)`` from one camera's frame."""
        cfg = self.cfg
        mask = hsv_mask(frame.color_rgb, cfg.colour.rim_hsv_low, cfg.colour.rim_hsv_high)
        count = int(mask.sum())
        if count < cfg.perception.min_rim_pixels:
            return np.zeros((0, 3)), count
        pts = rim_points_world(mask, frame, t_world_camera_m, depth_range_m,
                               cfg.perception.max_rim_points)
        s = cfg.scale_m_per_unit
        soi = soi_from_points(pts / s, self.axis_world_units, cfg.perception.soi_points)
        return soi, count

    def perceive(self, frame: RGBDFrame, t_world_camera_m: np.ndarray,
                 soi_frame: RGBDFrame | None = None,
                 t_world_soi_camera_m: np.ndarray | None = None) -> Perceived:
        """One step's perception.

        Args:
            frame: the perceiver camera's frame.
            t_world_camera_m: ``(4, 4)`` its pose (metres).
            soi_frame, t_world_soi_camera_m: the overhead camera's frame and pose when the
                SOI comes from it (None: the SOI comes from ``frame``).
        """
        cfg = self.cfg
        s = cfg.scale_m_per_unit
        cam = cfg.camera
        if soi_frame is None:
            soi, rim_px = self.soi(frame, t_world_camera_m, (cam.depth_min_m, cam.depth_max_m))
        else:
            oh = cfg.overhead
            soi, rim_px = self.soi(soi_frame, t_world_soi_camera_m,
                                   (oh.depth_min_m, oh.depth_max_m))
        fmap = self._fov_map_for(frame.intrinsics)
        near, far = self.depth_range
        d = frame.depth_m.astype(np.float32)
        known = np.isfinite(d) & (d > cam.depth_min_m) & (d < cam.depth_max_m)
        depth_m = np.where(known, d, np.float32(far * s))
        depth_units = fmap.apply(depth_m, fill=far * s).astype(np.float64) / s
        t_units = t_world_camera_m.copy()
        t_units[:3, 3] /= s
        view = gl_view_from_camera_pose(t_units)
        if len(soi):
            mask, pix = sim_perception.visible_points(
                soi, depth_units, view, self.projection,
                tolerance=cfg.perception.visibility_tolerance_units)
        else:
            mask, pix = np.zeros(0, dtype=bool), np.zeros((0, 2))
        heat = sim_perception.soi_heatmap(pix, mask, self.n, self.n)
        cube_full = hsv_mask(frame.color_rgb, cfg.colour.cube_hsv_low,
                             cfg.colour.cube_hsv_high)
        cube = fmap.apply(cube_full, fill=0)
        cube_px = int(cube.sum())
        cube_depth = float(np.median(depth_units[cube])) if cube_px else math.nan
        image = np.stack([sim_perception.quantize_depth(depth_units, near, far), heat])
        return Perceived(image, soi, pix, mask, cfg.perception.soi_points, rim_px, cube_px,
                         cube_depth, depth_units)
