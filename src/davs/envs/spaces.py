"""The bag tasks' observation and action spaces, one definition for the sim env
(:mod:`davs.envs.cube_bag`) and the real robot's (:mod:`davs.real.env`), so that a
checkpoint trained on one runs unchanged on the other."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["action_space", "observation_space"]


def observation_space(image_size: int) -> spaces.Dict:
    """``image`` uint8 ``(2, image_size, image_size)`` (quantised depth, SOI heatmap), ``ee``
    float32 ``(3,)`` and ``camera`` float32 ``(2,)``, both normalised to [-1, 1]."""
    n = int(image_size)
    return spaces.Dict(
        {
            "image": spaces.Box(0, 255, (2, n, n), dtype=np.uint8),
            "ee": spaces.Box(-1.0, 1.0, (3,), dtype=np.float32),
            "camera": spaces.Box(-1.0, 1.0, (2,), dtype=np.float32),
        }
    )


def action_space() -> spaces.Box:
    """``(v_x, v_y, v_z, cam_up, cam_side)`` in [-1, 1] (units in the env's task sheet)."""
    return spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
