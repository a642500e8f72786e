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

__all__ = ["SphereCamera"]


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
