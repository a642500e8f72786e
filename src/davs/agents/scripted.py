"""Scripted policies: the privileged ``oracle`` and the ``random`` baseline.

Both act on the env's own 5-D action ``(v_x, v_y, v_z, a_up, a_side)`` and read the env's
``info`` dict (the oracle uses privileged state: the cube's position, the camera pose).

Oracle law
----------
1. Open the bag: pull the near (right) handle away from the pinned far one, towards the
   camera (``+x``) and down, for ``open_steps`` actions, then hold the end-effector still.
2. Look in: move the camera along the geodesic towards a viewpoint high above the bag
   (``look_pitch_yaw_deg``), from which the opened mouth shows the bottom; with the
   obstacle, an oblique viewpoint beside the disc (:data:`OBSTACLE_LOOK_PITCH_YAW_DEG`).
3. If it arrives without success, search locally: step in the camera direction that
   increased the cube's visible pixels last time, turning 90 degrees when it did not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from davs.geometry import sphere

__all__ = ["OraclePolicy", "RandomPolicy", "make_scripted"]


@dataclass
class OraclePolicy:
    """Privileged scripted policy (see module docstring)."""

    open_steps: int = 25
    open_velocity: tuple[float, float, float] = (1.0, 0.0, -0.4)
    look_pitch_yaw_deg: tuple[float, float] = (-82.0, 90.0)
    _t: int = field(default=0, init=False)
    _search_dir: float = field(default=0.0, init=False)
    _last_px: int = field(default=-1, init=False)

    def reset(self, info: dict[str, Any] | None = None) -> None:
        self._t = 0
        self._search_dir = 0.0
        self._last_px = -1

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        self._t += 1
        a = np.zeros(5, dtype=np.float32)
        if self._t <= self.open_steps:
            a[:3] = self.open_velocity
        pitch, yaw = (float(x) for x in info["camera_pitch_yaw"])
        x = sphere.unit_from_pitch_yaw(pitch, yaw)
        target = sphere.unit_from_pitch_yaw(*np.radians(self.look_pitch_yaw_deg))
        v = sphere.log(x, target)
        step = float(info["camera_max_step"])
        dist = float(np.linalg.norm(v))
        up, side = sphere.tangent_frame(pitch, yaw)
        if dist > 0.5 * step:
            d = v / dist * min(1.0, dist / step)
            a[3], a[4] = float(d @ up), float(d @ side)
        elif self._t > self.open_steps:
            # Local search around the target: keep going while the cube grows, else turn.
            px = int(info["cube_pixels"])
            if px <= self._last_px:
                self._search_dir += math.pi / 2
            self._last_px = px
            a[3] = 0.5 * math.cos(self._search_dir)
            a[4] = 0.5 * math.sin(self._search_dir)
        return a


@dataclass
class RandomPolicy:
    """Uniform random actions in [-1, 1]^5 from its own seeded generator."""

    seed: int | None = None
    _rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def reset(self, info: dict[str, Any] | None = None) -> None:
        pass

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=5).astype(np.float32)


#: the oracle's viewpoint when a disc hides the top-down views (CubeBagObst)
OBSTACLE_LOOK_PITCH_YAW_DEG = (-74.0, 128.0)


def make_scripted(
    name: str, seed: int | None = None, obstacle: bool = False
) -> OraclePolicy | RandomPolicy:
    """``"oracle"`` or ``"random"``; ``obstacle`` aims the oracle around CubeBagObst's disc."""
    if name == "oracle":
        if obstacle:
            return OraclePolicy(look_pitch_yaw_deg=OBSTACLE_LOOK_PITCH_YAW_DEG)
        return OraclePolicy()
    if name == "random":
        return RandomPolicy(seed=seed)
    raise ValueError(f"unknown scripted policy {name!r}; choose one of ['oracle', 'random']")
