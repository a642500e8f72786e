"""The viewing sphere: one convention for the camera and the DAVS.

Convention (the only one in this package)
-----------------------------------------
The perceiver's camera lives on the sphere S²(r) of radius ``r`` around the focus point
``V0`` (``center``) and always looks at ``V0``. Its position is parameterised by pitch and
yaw exactly as PyBullet's ``computeViewMatrixFromYawPitchRoll`` does::

    eye = V0 + r * (cos p * sin y, -cos p * cos y, -sin p)

so pitch ``p = -30 deg`` is 30 deg of *elevation* above V0's horizontal plane, ``p = -90 deg``
is straight above V0, yaw ``y = 0`` looks from -y and ``y = 90 deg`` looks from +x. All angles
are radians. World frame: z up.

The *local tangent frame* at a camera position is ``(up, side)``: ``up`` points towards
higher elevation (decreasing pitch), ``side`` towards increasing yaw; both are unit vectors
in the world frame, orthogonal to the radial direction::

    side = (cos y, sin y, 0)
    up   = (-sin e sin y, sin e cos y, cos e)      with elevation e = -p

Most primitives work on the *unit* sphere (points are unit vectors ``(..., 3)``, tangent
vectors are ``(..., 3)`` orthogonal to their base point); :func:`to_unit` and
:func:`from_unit` move between S²(r) around ``center`` and the unit sphere.

Numerics: angles between vectors are computed as ``atan2(|x × y|, x · y)`` (never
``arccos``, which loses precision near 0 and pi), and ``sin(t)/t``-type ratios use their
Taylor series near zero, so nothing returns NaN for coincident points.

This module imports numpy only. It is hand-written because it is small, hot (it runs every
env step, often on a single point where numpy's per-call overhead dominates) and must hold
exactly one convention.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "angle_between",
    "camera_position",
    "clip_pitch_yaw",
    "cross",
    "distance",
    "exp",
    "extrinsic_mean",
    "from_unit",
    "geodesic",
    "log",
    "move_on_sphere",
    "pitch_yaw_from_unit",
    "project_tangent",
    "tangent_frame",
    "tangent_to_up_side",
    "to_unit",
    "unit_from_pitch_yaw",
]

# Below this angle (rad) the series expansions of sin(t)/t and t/sin(t) are used.
_SMALL_ANGLE = 1e-4


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of ``(..., 3)`` arrays, written out (``np.cross`` costs ~10x on 1 vector)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.stack(
        (
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ),
        axis=-1,
    )


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(a * a, axis=-1))


def angle_between(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) between vectors ``x`` and ``y`` of shape ``(..., 3)``.

    Uses ``atan2(|x × y|, x · y)``; any length is accepted (zero vectors give 0).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return np.arctan2(_norm(cross(x, y)), _dot(x, y))


def distance(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Geodesic distance (rad) between unit vectors ``x`` and ``y``, shape ``(..., 3)``."""
    return angle_between(x, y)


def _sinc(t: np.ndarray) -> np.ndarray:
    """sin(t)/t with its series near 0."""
    t = np.asarray(t, dtype=float)
    small = np.abs(t) < _SMALL_ANGLE
    safe = np.where(small, 1.0, t)
    t2 = t * t
    return np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(safe) / safe)


def exp(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exponential map on the unit sphere.

    Args:
        x: ``(..., 3)`` unit base point(s).
        v: ``(..., 3)`` tangent vector(s) at ``x`` (world frame); its norm is the geodesic
            length travelled, in rad.

    Returns:
        ``(..., 3)`` unit point(s) ``cos|v| x + sin|v| v/|v|``, renormalised against drift.
    """
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    t = _norm(v)[..., None]
    y = np.cos(t) * x + _sinc(t) * v
    return y / _norm(y)[..., None]


def _perpendicular(x: np.ndarray) -> np.ndarray:
    """A deterministic unit vector orthogonal to unit ``x`` (``(..., 3)``)."""
    # Cross with the world axis least aligned with x, so the result is never tiny.
    x = np.asarray(x, dtype=float)
    axis = np.zeros_like(x)
    idx = np.argmin(np.abs(x), axis=-1)
    np.put_along_axis(axis, idx[..., None], 1.0, axis=-1)
    p = cross(x, axis)
    return p / _norm(p)[..., None]


def log(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Logarithmic map on the unit sphere: the tangent vector at ``x`` pointing to ``y``.

    Args:
        x: ``(..., 3)`` unit base point(s).
        y: ``(..., 3)`` unit target point(s).

    Returns:
        ``(..., 3)`` tangent vector(s) at ``x`` of norm ``distance(x, y)``. For antipodal
        points (where log is not defined) it returns a deterministic perpendicular direction
        of length pi, so the result is finite and ``exp(x, log(x, y)) == y`` still holds.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    c = _dot(x, y)
    # Component of y orthogonal to x, |w| = sin(theta). Formed from the difference d = y - x
    # (w = d - (x . d) x) rather than y - (x . y) x: for nearby points this avoids the
    # cancellation in y - c x and keeps log accurate to full relative precision.
    d = y - x
    w = d - _dot(x, d)[..., None] * x
    s = _norm(w)
    theta = np.arctan2(s, c)
    # theta / sin(theta), with its series near 0 (1 + t^2/6 + 7 t^4/360).
    small = theta < _SMALL_ANGLE
    t2 = theta * theta
    series = 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0
    ratio = np.where(small, series, theta / np.where(small, 1.0, np.maximum(s, 1e-300)))
    v = ratio[..., None] * w
    antipodal = (np.pi - theta) < 1e-9
    if np.any(antipodal):
        v = np.where(antipodal[..., None], np.pi * _perpendicular(x), v)
    return v


def geodesic(x: np.ndarray, y: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Points ``exp_x(t log_x(y))`` on the minimising geodesic from ``x`` (t=0) to ``y`` (t=1).

    Args:
        x, y: ``(3,)`` unit endpoints.
        t: scalar or ``(K,)`` parameters.

    Returns:
        ``(3,)`` or ``(K, 3)`` unit points.
    """
    t = np.asarray(t, dtype=float)
    v = log(x, y)
    return exp(np.broadcast_to(x, t.shape + (3,)), t[..., None] * v)


def extrinsic_mean(units: np.ndarray) -> np.ndarray | None:
    """Normalised sum of ``(N, 3)`` unit vectors, or None when the sum (nearly) vanishes.

    The sum vanishes when the points surround the origin (e.g. spread around a great
    circle); the threshold is ``1e-9 * N``.
    """
    s = np.asarray(units, dtype=float).sum(axis=0)
    ns = math.sqrt(float(s @ s))
    if ns <= 1e-9 * len(units):
        return None
    return s / ns


def project_tangent(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Orthogonal projection of ambient vector(s) ``v`` onto the tangent plane at unit ``x``."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    return v - _dot(x, v)[..., None] * x


def unit_from_pitch_yaw(pitch_rad: np.ndarray | float, yaw_rad: np.ndarray | float) -> np.ndarray:
    """Unit direction from V0 to the camera, ``(cos p sin y, -cos p cos y, -sin p)``."""
    p = np.asarray(pitch_rad, dtype=float)
    y = np.asarray(yaw_rad, dtype=float)
    cp = np.cos(p)
    return np.stack((cp * np.sin(y), -cp * np.cos(y), -np.sin(p)), axis=-1)


def pitch_yaw_from_unit(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`unit_from_pitch_yaw` for unit ``n`` ``(..., 3)``.

    Returns ``(pitch_rad, yaw_rad)`` with pitch in [-pi/2, pi/2] and yaw in (-pi, pi]. At the
    poles yaw is undefined and 0 is returned.
    """
    n = np.asarray(n, dtype=float)
    horiz = np.hypot(n[..., 0], n[..., 1])
    pitch = -np.arctan2(n[..., 2], horiz)
    yaw = np.arctan2(n[..., 0], -n[..., 1])
    return pitch, yaw


def to_unit(point_world: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Unit direction(s) from ``center`` (3,) to ``point_world`` (..., 3)."""
    d = np.asarray(point_world, dtype=float) - np.asarray(center, dtype=float)
    n = _norm(d)[..., None]
    if np.any(n == 0):
        raise ValueError("a point coincides with the sphere centre; its direction is undefined")
    return d / n


def from_unit(n: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """World position(s) ``center + radius * n`` on S²(radius)."""
    return np.asarray(center, dtype=float) + float(radius) * np.asarray(n, dtype=float)


def camera_position(
    center: np.ndarray, radius: float, pitch_rad: float, yaw_rad: float
) -> np.ndarray:
    """World position (3,) of a camera at ``(pitch_rad, yaw_rad)`` on S²(radius).

    Args:
        center: ``(3,)`` sphere centre V0, world frame.
        radius: sphere radius r (m).
        pitch_rad, yaw_rad: camera angles in PyBullet's convention (module docstring).
    """
    return from_unit(unit_from_pitch_yaw(pitch_rad, yaw_rad), center, radius)


def tangent_frame(pitch_rad: float, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Local unit tangents ``(up, side)`` (world frame, each (3,)) at ``(pitch_rad, yaw_rad)``.

    ``up`` points to increasing elevation (decreasing pitch), ``side`` to increasing yaw.
    Both are defined everywhere, including the pole (there they depend on yaw).
    """
    e = -float(pitch_rad)
    y = float(yaw_rad)
    se, ce, sy, cy = math.sin(e), math.cos(e), math.sin(y), math.cos(y)
    up = np.array((-se * sy, se * cy, ce))
    side = np.array((cy, sy, 0.0))
    return up, side


def tangent_to_up_side(
    direction: np.ndarray, pitch_rad: float, yaw_rad: float
) -> tuple[float, float]:
    """Components of a world-frame tangent vector in the local ``(up, side)`` frame.

    The inverse of ``a_up * up + a_side * side`` for the frame of :func:`tangent_frame`; with a
    unit tangent ``direction`` the result is a unit 2-vector, ready to scale by a step angle
    and pass to :func:`move_on_sphere`.

    Args:
        direction: ``(3,)`` tangent vector at the camera position ``unit_from_pitch_yaw(pitch,
            yaw)`` (world frame; any radial component is ignored, since up and side are
            orthogonal to the radius).
        pitch_rad, yaw_rad: the camera angles defining the frame.

    Returns:
        ``(a_up, a_side)`` as floats.
    """
    d = np.asarray(direction, dtype=float)
    if d.shape != (3,):
        raise ValueError(f"direction must have shape (3,), got {d.shape}")
    up, side = tangent_frame(pitch_rad, yaw_rad)
    dx, dy, dz = float(d[0]), float(d[1]), float(d[2])
    a_up = dx * float(up[0]) + dy * float(up[1]) + dz * float(up[2])
    a_side = dx * float(side[0]) + dy * float(side[1])
    return a_up, a_side


def clip_pitch_yaw(
    pitch_rad: float,
    yaw_rad: float,
    pitch_limits_rad: tuple[float, float],
    yaw_limits_rad: tuple[float, float],
) -> tuple[float, float]:
    """Clip pitch and yaw to their limits (yaw is first wrapped to the limits' centre ± pi)."""
    lo, hi = yaw_limits_rad
    mid = 0.5 * (lo + hi)
    yaw = (yaw_rad - mid + math.pi) % (2.0 * math.pi) - math.pi + mid
    pitch = min(max(pitch_rad, pitch_limits_rad[0]), pitch_limits_rad[1])
    yaw = min(max(yaw, lo), hi)
    return pitch, yaw


def move_on_sphere(
    pitch_rad: float,
    yaw_rad: float,
    d_up_rad: float,
    d_side_rad: float,
    pitch_limits_rad: tuple[float, float],
    yaw_limits_rad: tuple[float, float],
) -> tuple[float, float]:
    """Move a camera by a tangent displacement along the geodesic, then clip to the limits.

    Args:
        pitch_rad, yaw_rad: current camera angles.
        d_up_rad, d_side_rad: tangent displacement (rad of arc on the unit sphere) along the
            local ``up`` and ``side`` unit tangents of :func:`tangent_frame`.
        pitch_limits_rad, yaw_limits_rad: ``(low, high)`` limits.

    Returns:
        New ``(pitch_rad, yaw_rad)``: ``exp_x(d_up * up + d_side * side)`` converted back to
        angles and clipped to the limits.
    """
    x = unit_from_pitch_yaw(pitch_rad, yaw_rad)
    up, side = tangent_frame(pitch_rad, yaw_rad)
    v = d_up_rad * up + d_side_rad * side
    y = exp(x, v)
    pitch, yaw = pitch_yaw_from_unit(y)
    pitch, yaw = float(pitch), float(yaw)
    if abs(abs(pitch) - math.pi / 2) < 1e-9:  # at a pole yaw is undefined: keep the old one
        yaw = yaw_rad
    return clip_pitch_yaw(pitch, yaw, pitch_limits_rad, yaw_limits_rad)
