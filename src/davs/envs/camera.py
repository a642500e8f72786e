"""The perceiver: a camera on the viewing sphere S²(r) around the focus V0, looking at V0.

Pitch and yaw follow :mod:`davs.geometry.sphere` (PyBullet's convention). Its action is a
tangent displacement ``(a_up, a_side)`` along the local unit tangents, times one maximum
geodesic step, with the norm capped at that step; the camera follows the geodesic (exp map)
and is then clipped to its pitch/yaw limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from davs.geometry import sphere
from davs.perception import look_at, perspective

__all__ = ["SphereCamera", "fit_view"]


@dataclass
class SphereCamera:
    """Mutable camera state on S²(radius) around ``focus_world``.

    Attributes:
        focus_world: ``(3,)`` V0, world frame.
        radius: sphere radius r (units).
        pitch_rad, yaw_rad: current pose.
        pitch_limits_rad, yaw_limits_rad: ``(low, high)``.
        max_step_rad: largest geodesic step per action.
        fov_deg, near, far: projection (near/far are the render clip planes).
    """

    focus_world: np.ndarray
    radius: float
    pitch_rad: float
    yaw_rad: float
    pitch_limits_rad: tuple[float, float]
    yaw_limits_rad: tuple[float, float]
    max_step_rad: float
    fov_deg: float = 45.0
    near: float = 0.1
    far: float = 12.0

    @property
    def position_world(self) -> np.ndarray:
        """``(3,)`` camera position."""
        return sphere.camera_position(self.focus_world, self.radius, self.pitch_rad, self.yaw_rad)

    def tangent_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """``(up, side)`` unit tangents at the camera (world frame)."""
        return sphere.tangent_frame(self.pitch_rad, self.yaw_rad)

    def move(self, a_up: float, a_side: float) -> float:
        """Apply a camera action; returns the geodesic length of the move before clipping.

        Args:
            a_up, a_side: action components in [-1, 1]; the vector's norm is capped at 1,
                then scaled by ``max_step_rad``.
        """
        n = math.hypot(a_up, a_side)
        if n > 1.0:
            a_up, a_side = a_up / n, a_side / n
        d_up, d_side = a_up * self.max_step_rad, a_side * self.max_step_rad
        self.pitch_rad, self.yaw_rad = sphere.move_on_sphere(
            self.pitch_rad, self.yaw_rad, d_up, d_side, self.pitch_limits_rad, self.yaw_limits_rad
        )
        return math.hypot(d_up, d_side)

    def view_matrix(self) -> np.ndarray:
        """``(4, 4)`` world-to-camera matrix; image up is the sphere's local ``up`` tangent."""
        up, _ = self.tangent_frame()
        return look_at(self.position_world, self.focus_world, up)

    def projection_matrix(self, aspect: float = 1.0) -> np.ndarray:
        return perspective(self.fov_deg, aspect, self.near, self.far)

    def normalized_pose(self) -> np.ndarray:
        """``(2,)`` float32 pitch and yaw mapped from their limits to [-1, 1]."""
        (plo, phi), (ylo, yhi) = self.pitch_limits_rad, self.yaw_limits_rad
        pitch = 2 * (self.pitch_rad - plo) / (phi - plo) - 1
        yaw = 2 * (self.yaw_rad - ylo) / (yhi - ylo) - 1
        return np.array([pitch, yaw], dtype=np.float32)


def fit_view(points_world: np.ndarray, forward_world: np.ndarray, up_world: np.ndarray,
             fov_deg: float, aspect: float = 1.0, fill: float = 0.9) -> np.ndarray:
    """``(4, 4)`` view matrix of the closest camera looking along ``forward`` that sees every
    point.

    With the orientation fixed, "each point within the field of view" is linear in the eye
    position, one pair of bounds per image axis, so the closest eye has a closed form: on
    each axis the eye sits midway between the bounds, as far back as the tighter axis needs.
    Every point then projects within ``fill`` of the half-width (half-height) of the image
    and in front of the camera; and so does every point of their convex hull (a perspective
    projection maps a convex set in front of the camera onto a convex set), which is what
    lets a caller frame a box by its 8 corners.

    Args:
        points_world: ``(N, 3)`` points to frame (world frame), N >= 2, not all on one
            line of sight.
        forward_world: ``(3,)`` the viewing direction (need not be unit).
        up_world: ``(3,)`` a vector not parallel to ``forward``: image up.
        fov_deg: the projection's vertical field of view (see
            :func:`davs.perception.perspective`).
        aspect: image width / height.
        fill: the fraction of the half field of view the points may use, in (0, 1].

    Returns:
        The world-to-camera matrix (:func:`davs.perception.look_at`'s convention).
    """
    pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
    if not (0.0 < fill <= 1.0):
        raise ValueError(f"fill must be in (0, 1], got {fill}")
    f = np.asarray(forward_world, dtype=float)
    f = f / np.linalg.norm(f)
    s = np.cross(f, np.asarray(up_world, dtype=float))
    if np.linalg.norm(s) < 1e-9:
        raise ValueError("fit_view: up is parallel to forward")
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    a, b, c = pts @ s, pts @ u, pts @ f  # right, up, forward coordinates
    ty = fill * math.tan(math.radians(fov_deg) / 2.0)
    tx = ty * aspect
    # Point i is seen when |a_i - A| <= tx (c_i - C) and |b_i - B| <= ty (c_i - C), for the
    # eye (A, B, C) in the same coordinates.
    lo_a, hi_a = np.max(a - tx * c), np.min(a + tx * c)
    lo_b, hi_b = np.max(b - ty * c), np.min(b + ty * c)
    # That is A - tx C >= lo_a and A + tx C <= hi_a (and the same for B): the eye can come
    # forward up to C = (hi_a - lo_a) / (2 tx) on that axis, and then A = (lo_a + hi_a) / 2
    # meets both bounds.
    eye_c = min((hi_a - lo_a) / (2.0 * tx), (hi_b - lo_b) / (2.0 * ty))
    eye = 0.5 * (lo_a + hi_a) * s + 0.5 * (lo_b + hi_b) * u + eye_c * f
    return look_at(eye, eye + f, u)
