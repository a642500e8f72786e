"""Method ``vs``: image-based visual servoing of the camera (paper Sec. "Baseline Methods").

The camera maximises the visibility of the SOI (the bag's opening ring) using only what its
image shows: the pixel coordinates of the visible ring vertices (``info["ring_pixels"]``,
``info["ring_visible_mask"]``, the same points the SOI heatmap is drawn from) and their
number. It never reads the 3-D SOI (that would be DAVS with omega = 0). The camera's own
pitch/yaw (proprioception) is used only by the sweep, to turn around at the limits. PPO learns
the end-effector only: the wrapper's action space is ``Box(-1, 1, (3,))``.

Sign conventions (derived from the camera, :mod:`davs.envs.camera` and
:mod:`davs.perception`)
------------------------------------------------------------------------------------------
The view matrix is ``look_at(P0, V0, up)`` with ``up`` the sphere's local increasing-elevation
tangent, so *image up* (decreasing row) is the tangent ``up`` and *image right* (increasing
column) is ``forward x up = up x n_P0 = (cos y, sin y, 0)``, the tangent ``side``. A point
``X = V0 + rho g`` in front of the camera appears offset from the image centre along the
tangent projection of ``g``, i.e. along ``log_P0(g)``; moving the camera by a small step along
that tangent reduces the offset. Hence: to bring an image offset ``(up, right)`` to the centre,
move the camera by ``(a_up, a_side)`` proportional to ``(up, right)`` (tested).

Servo law (per step, ``S`` the image side, ``c = (S - 1) / 2``)
----------------------------------------------------------------
With ``K`` visible ring pixels ``(row_i, col_i)``, ``K > 0``:

* centring error ``e = ((c - mean row) / c, (mean col - c) / c)`` in [-1, 1]² (image up,
  right);
* climbing term ``m_t``: the previous camera move direction, kept (``+1``) while the number
  of visible ring vertices rises (``K_t > K_{t-1}``), reversed (``-1``) when it falls, halved
  when it does not change;
* action ``(a_up, a_side) = cap(k_c e + k_m m_t)``, ``cap`` limiting the norm to 1 (one
  full camera step), ``k_c = 4`` (a quarter-image offset is a full step), ``k_m = 0.5``.

Centring the visible ring points the camera along the axis from V0 through the ring's
centre, i.e. looking into the opening, where most of the ring is visible; the climbing term
keeps moving while visibility improves and undoes a move that lost ring vertices.

With ``K = 0`` (no ring vertex visible) the camera *sweeps*: it climbs towards the top of the
hemisphere (``a_up = 0.6``) while moving sideways (``a_side = +-0.8``), reversing the side
direction when the yaw reaches a limit; at the top pitch limit it keeps sweeping sideways.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from davs.envs.action import check_action

__all__ = ["ServoLaw", "VisualServoWrapper"]


def _cap(a_up: float, a_side: float) -> tuple[float, float]:
    n = math.hypot(a_up, a_side)
    if n > 1.0:
        return a_up / n, a_side / n
    return a_up, a_side


@dataclass
class ServoLaw:
    """The image-based servo law of the module docstring (stateful: call :meth:`reset`).

    Attributes:
        k_center: gain ``k_c`` of the centring error.
        k_climb: gain ``k_m`` of the climbing (momentum) term.
        sweep_up, sweep_side: the sweep's constant ``(a_up, |a_side|)``.
    """

    k_center: float = 4.0
    k_climb: float = 0.5
    sweep_up: float = 0.6
    sweep_side: float = 0.8
    _prev_count: int = field(default=-1, init=False)
    _momentum: tuple[float, float] = field(default=(0.0, 0.0), init=False)
    _sweep_sign: float = field(default=1.0, init=False)

    def reset(self, info: dict[str, Any] | None = None) -> None:
        self._prev_count = -1
        self._momentum = (0.0, 0.0)
        self._sweep_sign = 1.0

    def __call__(self, info: dict[str, Any], image_size: int) -> tuple[float, float]:
        """``(a_up, a_side)`` in the env's camera action convention (norm <= 1).

        Args:
            info: the env's ``info`` of the current observation (``ring_pixels`` ``(N, 2)``
                row/col, ``ring_visible_mask`` ``(N,)``, ``camera_pitch_yaw``,
                ``pitch_limits``, ``yaw_limits``).
            image_size: side ``S`` of the square image the pixels refer to.
        """
        mask = np.asarray(info["ring_visible_mask"], dtype=bool)
        pix = np.asarray(info["ring_pixels"], dtype=float)
        vis = pix[mask]
        vis = vis[np.all(np.isfinite(vis) & (vis >= 0), axis=1)]
        k = len(vis)
        if k == 0:
            self._prev_count = 0
            self._momentum = (0.0, 0.0)
            return self._sweep(info)
        c = (image_size - 1) / 2.0
        e_up = (c - float(vis[:, 0].mean())) / c
        e_side = (float(vis[:, 1].mean()) - c) / c
        if self._prev_count >= 0:
            if k > self._prev_count:
                gain = 1.0
            elif k < self._prev_count:
                gain = -1.0
            else:
                gain = 0.5
        else:
            gain = 0.0
        m_up, m_side = self._momentum
        a_up, a_side = _cap(
            self.k_center * e_up + self.k_climb * gain * m_up,
            self.k_center * e_side + self.k_climb * gain * m_side,
        )
        n = math.hypot(a_up, a_side)
        self._momentum = (a_up / n, a_side / n) if n > 1e-9 else (0.0, 0.0)
        self._prev_count = k
        return a_up, a_side

    def _sweep(self, info: dict[str, Any]) -> tuple[float, float]:
        pitch, yaw = (float(x) for x in info["camera_pitch_yaw"])
        ylo, yhi = (float(x) for x in info["yaw_limits"])
        tol = 1e-3
        if yaw >= yhi - tol:
            self._sweep_sign = -1.0
        elif yaw <= ylo + tol:
            self._sweep_sign = 1.0
        return _cap(self.sweep_up, self._sweep_sign * self.sweep_side)


class VisualServoWrapper(gym.Wrapper):
    """Method ``vs``: EE-only action ``Box(-1, 1, (3,))``; the camera follows :class:`ServoLaw`.

    ``info["camera_action_env"]`` holds the servo's ``(a_up, a_side)`` of each step.
    """

    def __init__(self, env: gym.Env, law: ServoLaw | None = None) -> None:
        super().__init__(env)
        if env.action_space.shape != (5,):
            raise ValueError(f"expected a (5,) action space, got {env.action_space}")
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.law = law or ServoLaw()
        self._image_size = int(env.observation_space["image"].shape[-1])
        self._info: dict[str, Any] | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.law.reset(info)
        self._info = info
        return obs, info

    def step(self, action: np.ndarray):
        if self._info is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, 3)
        a_up, a_side = self.law(self._info, self._image_size)
        env_action = np.array([a[0], a[1], a[2], a_up, a_side], dtype=np.float32)
        obs, reward, terminated, truncated, info = self.env.step(env_action)
        info["camera_action_env"] = (float(a_up), float(a_side))
        self._info = info
        return obs, reward, terminated, truncated, info
