"""Scripted policies: the privileged ``oracle`` and the ``random`` baseline.

Both act on the env's own 5-D action ``(v_x, v_y, v_z, a_up, a_side)`` and read the env's
``info`` dict (the oracle uses privileged state: the cube's position, the camera pose).

Oracle law
----------
1. Open the bag. Tasks v1-v3 (``open_offset`` set): drive the end-effector at full speed
   to ``ee_rest_world + open_offset`` and hold it there. v1, v2 (:data:`V1_OPEN_OFFSET`):
   towards the camera and up, which lifts the flap off the mouth and over the near wall,
   then pulls the mouth open. v3 (:data:`V3_OPEN_OFFSET`): back over the far wall and up,
   which folds the lid back about its hinge and pulls the far wall open. Task v0: pull
   the near handle towards the camera and down with the constant ``open_velocity`` for
   ``open_steps`` actions, then hold.
2. Look in, at the same time: move the camera along the geodesic towards a viewpoint high
   above the bag (``look_pitch_yaw_deg``), from which the opened mouth shows the bottom;
   with the obstacle, a viewpoint beside the disc.
3. If it arrives without success once the bag is open, search locally: step in the camera
   direction that increased the cube's visible pixels last time, turning 90 degrees when it
   did not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from davs.env_specs import LATEST_VERSION
from davs.geometry import sphere

__all__ = ["OraclePolicy", "RandomPolicy", "make_scripted"]


@dataclass
class OraclePolicy:
    """Privileged scripted policy (see module docstring)."""

    open_steps: int = 25
    open_velocity: tuple[float, float, float] = (1.0, 0.0, -0.4)
    look_pitch_yaw_deg: tuple[float, float] = (-82.0, 90.0)
    open_offset: tuple[float, float, float] | None = None
    open_tolerance: float = 0.03
    move_ee: bool = True
    move_camera: bool = True
    _t: int = field(default=0, init=False)
    _opened_at: int = field(default=-1, init=False)
    _search_dir: float = field(default=0.0, init=False)
    _last_px: int = field(default=-1, init=False)

    @property
    def opened(self) -> bool:
        """The opening move is done (v1: the EE reached its target; v0: after
        ``open_steps``)."""
        return self._opened_at >= 0 if self.open_offset is not None else \
            self._t > self.open_steps

    def reset(self, info: dict[str, Any] | None = None) -> None:
        self._t = 0
        self._opened_at = -1
        self._search_dir = 0.0
        self._last_px = -1

    def _ee_action(self, info: dict[str, Any]) -> tuple[np.ndarray, bool]:
        """``((3,) EE action, opened)``: the opening move of step ``self._t``."""
        if self.open_offset is None:  # v0: constant velocity for open_steps actions
            if self._t <= self.open_steps:
                return np.asarray(self.open_velocity, dtype=float), False
            return np.zeros(3), True
        target = np.asarray(info["ee_rest_world"], dtype=float) + np.asarray(self.open_offset)
        err = target - np.asarray(info["ee_world"], dtype=float)
        if self._opened_at < 0 and float(np.max(np.abs(err))) < self.open_tolerance:
            self._opened_at = self._t
        # Full speed along each axis until close, then proportional (one action moves
        # ee_max_speed * 16 ms, about 0.03 units at the default speed).
        return np.clip(err / 0.03, -1.0, 1.0), self._opened_at >= 0

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        self._t += 1
        a = np.zeros(5, dtype=np.float32)
        ee, opened = self._ee_action(info)
        if self.move_ee:
            a[:3] = ee
        if not self.move_camera:
            return a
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
        elif opened or not self.move_ee:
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


#: v0: the oracle's viewpoint when a disc hides the top-down views (CubeBagObst-v0)
OBSTACLE_LOOK_PITCH_YAW_DEG = (-74.0, 128.0)
#: v1: where the oracle drives the EE (offset from its rest pose, world frame, units)
V1_OPEN_OFFSET = (1.6, 0.0, 0.6)
#: v1: the oracle's viewpoints (pitch, yaw in degrees): without and with the obstacle
V1_LOOK_PITCH_YAW_DEG = (-78.0, 90.0)
V1_OBSTACLE_LOOK_PITCH_YAW_DEG = (-76.0, 95.0)
#: v3: where the oracle drives the EE: back over the far wall and up, which folds the lid
#: back about its hinge and pulls the far wall open (offset from the rest pose, units)
V3_OPEN_OFFSET = (-1.5, 0.0, 0.6)
#: v3: the oracle's viewpoints (pitch, yaw in degrees): without and with the obstacle
V3_LOOK_PITCH_YAW_DEG = (-70.0, 90.0)
V3_OBSTACLE_LOOK_PITCH_YAW_DEG = (-72.0, 122.0)
#: v5: the Obst oracle's viewpoint, in front of CubeBagObst-v5's disc: CubeBagClean's
#: (v3's), which the v5 disc leaves open (from it the opening pays at once, property L3)
V5_OBSTACLE_LOOK_PITCH_YAW_DEG = (-70.0, 90.0)


def make_scripted(
    name: str, seed: int | None = None, obstacle: bool = False,
    task_version: int = LATEST_VERSION,
) -> OraclePolicy | RandomPolicy:
    """``"oracle"`` or ``"random"``; ``obstacle`` aims the oracle around CubeBagObst's disc.

    Args:
        name: the policy.
        seed: the random policy's generator seed.
        obstacle: the env has the disc (CubeBagObst).
        task_version: the env's task version (:attr:`CubeBagConfig.task_version`; by default
            the newest): the oracle's opening move and viewpoint depend on it.
    """
    if name == "oracle":
        if task_version >= 3:
            obst_look = (V5_OBSTACLE_LOOK_PITCH_YAW_DEG if task_version >= 5
                         else V3_OBSTACLE_LOOK_PITCH_YAW_DEG)
            look = obst_look if obstacle else V3_LOOK_PITCH_YAW_DEG
            return OraclePolicy(open_offset=V3_OPEN_OFFSET, look_pitch_yaw_deg=look)
        if task_version >= 1:
            look = V1_OBSTACLE_LOOK_PITCH_YAW_DEG if obstacle else V1_LOOK_PITCH_YAW_DEG
            return OraclePolicy(open_offset=V1_OPEN_OFFSET, look_pitch_yaw_deg=look)
        if obstacle:
            return OraclePolicy(look_pitch_yaw_deg=OBSTACLE_LOOK_PITCH_YAW_DEG)
        return OraclePolicy()
    if name == "random":
        return RandomPolicy(seed=seed)
    raise ValueError(f"unknown scripted policy {name!r}; choose one of ['oracle', 'random']")
