"""Perception from a depth camera: projection, visibility, the SOI heatmap (numpy only).

The environment calls these functions on its rendered images; the same code is meant to run
on a real RGB-D camera (depth in metres/units along the optical axis, OpenGL-style
matrices), so nothing here imports pybullet.

Conventions
-----------
* ``view`` and ``projection`` are ``(4, 4)`` OpenGL matrices acting on column vectors
  (``clip = projection @ view @ [x, y, z, 1]``). PyBullet's flat 16-element matrices are
  column-major: ``np.asarray(m).reshape(4, 4).T`` gives these.
* Pixel coordinates are ``(row, col)`` with row 0 at the top of the image and pixel
  centres at integer coordinates: ``col = (ndc_x + 1) / 2 * W - 0.5``,
  ``row = (1 - ndc_y) / 2 * H - 0.5``.
* Camera depth of a point is its distance along the optical axis, ``-(view @ x)_z``, the same
  quantity as the linearised depth image.
* A point is **visible** if it projects inside the image, lies in front of the camera, and
  its camera depth is at most the depth image's value at its (nearest) pixel plus
  ``tolerance`` (default :data:`VISIBILITY_TOLERANCE`, in scene units). The tolerance
  absorbs the cloth's collision margin and the rasteriser's depth interpolation.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "VISIBILITY_TOLERANCE",
    "camera_depth",
    "count_pixels",
    "look_at",
    "loop_area",
    "perspective",
    "project_points",
    "quantize_depth",
    "soi_heatmap",
    "visible_points",
]

#: Default depth tolerance of the visibility test, in scene units (bag ~2 units wide).
VISIBILITY_TOLERANCE = 0.06


def look_at(eye_world: np.ndarray, target_world: np.ndarray, up_world: np.ndarray) -> np.ndarray:
    """``(4, 4)`` world-to-camera (view) matrix of a camera at ``eye`` looking at ``target``.

    Args:
        eye_world, target_world, up_world: ``(3,)`` vectors in the world frame; ``up`` need
            not be orthogonal to the viewing direction but must not be parallel to it.
    """
    eye = np.asarray(eye_world, dtype=float)
    f = np.asarray(target_world, dtype=float) - eye
    f /= np.linalg.norm(f)
    up = np.asarray(up_world, dtype=float)
    s = np.cross(f, up)
    ns = np.linalg.norm(s)
    if ns < 1e-9:
        raise ValueError("look_at: up vector is parallel to the viewing direction")
    s /= ns
    u = np.cross(s, f)
    world_to_camera = np.eye(4)
    world_to_camera[0, :3] = s
    world_to_camera[1, :3] = u
    world_to_camera[2, :3] = -f
    world_to_camera[:3, 3] = -world_to_camera[:3, :3] @ eye
    return world_to_camera


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """``(4, 4)`` OpenGL perspective projection (same as PyBullet's FOV projection)."""
    if not (0 < near < far):
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    f = 1.0 / np.tan(np.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def camera_depth(points_world: np.ndarray, view: np.ndarray) -> np.ndarray:
    """``(N,)`` depth along the optical axis of ``(N, 3)`` world points."""
    pts = np.asarray(points_world, dtype=float)
    cam = pts @ view[:3, :3].T + view[:3, 3]
    return -cam[:, 2]


def project_points(
    points_world: np.ndarray, view: np.ndarray, projection: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into the image.

    Args:
        points_world: ``(N, 3)`` points, world frame.
        view, projection: ``(4, 4)`` matrices (see module conventions).
        width, height: image size in pixels.

    Returns:
        ``(pixels, depth)``: ``(N, 2)`` float ``(row, col)`` pixel coordinates and ``(N,)``
        camera depth. Points behind the camera get ``nan`` pixels.
    """
    pts = np.asarray(points_world, dtype=float)
    hom = np.concatenate([pts, np.ones((len(pts), 1))], axis=1)
    cam = hom @ view.T
    clip = cam @ projection.T
    depth = -cam[:, 2]
    w = clip[:, 3]
    front = w > 1e-9
    safe_w = np.where(front, w, 1.0)
    ndc_x = clip[:, 0] / safe_w
    ndc_y = clip[:, 1] / safe_w
    col = (ndc_x + 1.0) * 0.5 * width - 0.5
    row = (1.0 - ndc_y) * 0.5 * height - 0.5
    pix = np.stack([row, col], axis=1)
    pix[~front] = np.nan
    return pix, depth


def visible_points(
    points_world: np.ndarray,
    depth_image: np.ndarray,
    view: np.ndarray,
    projection: np.ndarray,
    tolerance: float = VISIBILITY_TOLERANCE,
) -> tuple[np.ndarray, np.ndarray]:
    """Visibility of world points against a linear depth image (see module docstring).

    Args:
        points_world: ``(N, 3)`` world points.
        depth_image: ``(H, W)`` linear camera depth.
        view, projection: ``(4, 4)`` matrices of the camera that took ``depth_image``.
        tolerance: depth slack in scene units.

    Returns:
        ``(mask, pixels)``: ``(N,)`` bool visibility and ``(N, 2)`` float ``(row, col)``.
    """
    h, w = depth_image.shape
    pix, depth = project_points(points_world, view, projection, w, h)
    finite = np.all(np.isfinite(pix), axis=1)
    r = np.rint(np.where(finite, pix[:, 0], -1)).astype(int)
    c = np.rint(np.where(finite, pix[:, 1], -1)).astype(int)
    inside = finite & (r >= 0) & (r < h) & (c >= 0) & (c < w) & (depth > 0)
    mask = np.zeros(len(pix), dtype=bool)
    idx = np.flatnonzero(inside)
    mask[idx] = depth[idx] <= depth_image[r[idx], c[idx]] + tolerance
    return mask, pix


def soi_heatmap(
    pixels: np.ndarray, mask: np.ndarray, height: int, width: int, sigma_px: float = 1.5
) -> np.ndarray:
    """``(H, W)`` uint8 heatmap: Gaussian blobs (peak 255) at the visible SOI pixels.

    Args:
        pixels: ``(N, 2)`` ``(row, col)`` coordinates.
        mask: ``(N,)`` which points to draw.
        sigma_px: blob standard deviation in pixels.
    """
    pts = pixels[mask]
    if len(pts) == 0:
        return np.zeros((height, width), dtype=np.uint8)
    rows = np.arange(height, dtype=float)
    cols = np.arange(width, dtype=float)
    # Separable Gaussians: (K, H) and (K, W); max over blobs keeps peaks at 1.
    gr = np.exp(-0.5 * ((rows[None, :] - pts[:, :1]) / sigma_px) ** 2)
    gc = np.exp(-0.5 * ((cols[None, :] - pts[:, 1:2]) / sigma_px) ** 2)
    heat = np.max(gr[:, :, None] * gc[:, None, :], axis=0)
    return np.clip(np.rint(heat * 255.0), 0, 255).astype(np.uint8)


def count_pixels(segmentation: np.ndarray, body_id: int) -> int:
    """Number of pixels of ``segmentation`` (``(H, W)`` int ids) that show ``body_id``."""
    return int(np.count_nonzero(segmentation == body_id))


def quantize_depth(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """Map linear depth in ``[near, far]`` to uint8 ``0..255`` (clipped outside the range)."""
    d = np.nan_to_num(np.asarray(depth, dtype=float), nan=far, posinf=far, neginf=near)
    q = (np.clip(d, near, far) - near) / (far - near)
    return np.rint(q * 255.0).astype(np.uint8)


def loop_area(points_world: np.ndarray) -> float:
    """Area enclosed by a closed loop of points: the norm of its vector area
    ``0.5 * sum(p_i x p_{i+1})``, whatever plane the loop lies in.

    The bag envs report it for the rim (``info["mouth_area"]``): how far the mouth is opened,
    a number that any policy's episode has, so that a learned actor can be judged against the
    oracle's.

    Args:
        points_world: ``(N, 3)`` the loop's points in order (world frame, units); ``N < 3``
            encloses nothing.

    Returns:
        The area (units^2).
    """
    p = np.asarray(points_world, dtype=float)
    if len(p) < 3:
        return 0.0
    return float(0.5 * np.linalg.norm(np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)))
