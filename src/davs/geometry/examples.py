"""Synthetic SOI rings for the picture, the benchmark and the tests (numpy only).

A "ring" imitates a bag opening: ``n`` key-points on a tilted, slightly irregular loop above
the focus V0 (the bag bottom's centre), so that V0 lies well below the rim as
:func:`davs.geometry.davs.build_davs` requires.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from davs.geometry import sphere

__all__ = ["ExampleScene", "example_ring", "make_ring"]


class ExampleScene(NamedTuple):
    """Inputs of ``build_davs``.

    Attributes:
        soi_world: ``(N, 3)`` SOI key-points, world frame.
        camera_world: ``(3,)`` camera position on S²(radius), world frame.
        center: ``(3,)`` focus V0, world frame.
        radius: viewing-sphere radius r (m).
    """

    soi_world: np.ndarray
    camera_world: np.ndarray
    center: np.ndarray
    radius: float


def make_ring(
    n: int,
    *,
    center: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    rim_radius: float = 0.12,
    height: float = 0.15,
    tilt_rad: float = 0.0,
    tilt_azimuth_rad: float = 0.0,
    irregularity: float = 0.0,
    offset: tuple[float, float] = (0.0, 0.0),
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """An ``(n, 3)`` ring of points (world frame) above ``center``.

    Args:
        n: number of points (>= 3).
        center: ``(3,)`` V0; the ring's centre is ``center + (offset, height)``.
        rim_radius: mean ring radius (m).
        height: height of the ring's centre above V0 (m).
        tilt_rad: tilt of the ring's plane from horizontal, about the horizontal axis at
            azimuth ``tilt_azimuth_rad``.
        tilt_azimuth_rad: azimuth of the tilt axis.
        irregularity: relative radial noise (0 = a circle) and equal angular jitter (as a
            fraction of the angular spacing); needs ``rng`` when > 0.
        offset: ``(dx, dy)`` horizontal offset of the ring's centre from V0 (m).
        rng: random generator for the irregularity.
    """
    if n < 3:
        raise ValueError(f"n must be >= 3, got {n}")
    phase = np.arange(n) * (2.0 * math.pi / n)
    rad = np.full(n, float(rim_radius))
    if irregularity > 0.0:
        if rng is None:
            raise ValueError("irregularity > 0 needs an rng")
        rad = rad * (1.0 + irregularity * rng.uniform(-1.0, 1.0, n))
        phase = phase + irregularity * (2.0 * math.pi / n) * rng.uniform(-0.5, 0.5, n)
    local = np.stack((rad * np.cos(phase), rad * np.sin(phase), np.zeros(n)), axis=1)
    # Tilt: rotate about the horizontal unit axis (cos az, sin az, 0) by tilt_rad (Rodrigues).
    k = np.array((math.cos(tilt_azimuth_rad), math.sin(tilt_azimuth_rad), 0.0))
    ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
    kx = np.array(((0.0, -k[2], k[1]), (k[2], 0.0, -k[0]), (-k[1], k[0], 0.0)))
    rot = np.eye(3) * ct + st * kx + (1.0 - ct) * np.outer(k, k)
    ring_center = np.asarray(center, dtype=float) + np.array((offset[0], offset[1], height))
    return ring_center + local @ rot.T


def example_ring(n: int = 36, *, seed: int = 0) -> ExampleScene:
    """The built-in example: a tilted, slightly irregular ring with a camera off to the side.

    V0 is at ``(0, 0, 0.05)``, r = 0.6 m; the ring (radius ~0.12 m, 0.15 m above V0, tilted
    20 deg) projects to a cap of roughly 40 deg around the vertical; the camera sits at 20 deg
    elevation (pitch -20 deg), yaw 60 deg, outside that cap.
    """
    rng = np.random.default_rng(seed)
    center = np.array((0.0, 0.0, 0.05))
    soi = make_ring(
        n,
        center=center,
        rim_radius=0.12,
        height=0.15,
        tilt_rad=math.radians(20.0),
        tilt_azimuth_rad=math.radians(30.0),
        irregularity=0.08,
        offset=(0.01, -0.015),
        rng=rng,
    )
    radius = 0.6
    camera = sphere.camera_position(center, radius, math.radians(-20.0), math.radians(60.0))
    return ExampleScene(soi, camera, center, radius)
