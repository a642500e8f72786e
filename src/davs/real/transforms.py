"""Rigid transforms of the rig: 4x4 matrices, UR poses, and pitch/yaw -> perceiver TCP pose.

Frames (all right-handed, metres unless a name says ``units``):

* ``world``: the lab frame O_w of the paper, z up. Its origin is where the config puts the
  sphere centre (the paper: the sphere centre *is* O_w); its axes are the sim's (the bag's
  mouth along y, the camera working from +x).
* ``perceiverbase`` / ``actorbase``: each UR's base frame (``T_world_perceiverbase``,
  ``T_world_actorbase``, measured by hand as in the paper).
* ``camera``: the D435 colour optical frame, OpenCV convention (x right, y down, z forward).
  The perceiver's TCP *is* this frame (its TCP offset is set to ``T_flange_camera``).
* scene units: the sim's units, ``world_m / scale_m_per_unit`` (same origin and axes).

A ``T_a_b`` matrix maps coordinates in frame ``b`` to frame ``a``: ``p_a = T_a_b @ p_b``.
A UR pose is ``[x, y, z, rx, ry, rz]``: metres and an axis-angle rotation vector (rad), the
TCP in the base frame.

The pitch/yaw -> camera pose map is :func:`camera_pose_world`. It builds the view with
:func:`davs.perception.look_at` from :func:`davs.geometry.sphere.camera_position` and the
sphere's ``up`` tangent, exactly as :meth:`davs.envs.camera.SphereCamera.view_matrix` does
(tested), so sim and robot share one sphere convention.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from davs.geometry import sphere
from davs.perception import look_at

__all__ = [
    "CV_FROM_GL",
    "camera_pose_world",
    "gl_view_from_camera_pose",
    "invert",
    "make_transform",
    "matrix_from_ur_pose",
    "perceiver_tcp_pose",
    "pitch_yaw_of_camera",
    "projection_from_intrinsics",
    "rotation_angle_deg",
    "ur_pose_from_matrix",
]

#: OpenGL camera axes (x right, y up, z backwards) to OpenCV's (x right, y down, z forward)
CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def make_transform(xyz: np.ndarray, rpy_deg: np.ndarray) -> np.ndarray:
    """``(4, 4)`` transform from a translation ``(3,)`` and roll/pitch/yaw in degrees.

    RPY is extrinsic x-y-z (``R = Rz(yaw) Ry(pitch) Rx(roll)``), the UR pendant's RPY.
    """
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", np.asarray(rpy_deg, dtype=float),
                                    degrees=True).as_matrix()
    t[:3, 3] = np.asarray(xyz, dtype=float)
    return t


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``(4, 4)`` transform."""
    r = t[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def ur_pose_from_matrix(t: np.ndarray) -> list[float]:
    """``[x, y, z, rx, ry, rz]`` (metres, axis-angle rad) of a ``(4, 4)`` transform."""
    rv = Rotation.from_matrix(t[:3, :3]).as_rotvec()
    return [float(v) for v in (*t[:3, 3], *rv)]


def matrix_from_ur_pose(pose: list[float] | np.ndarray) -> np.ndarray:
    """Inverse of :func:`ur_pose_from_matrix`."""
    p = np.asarray(pose, dtype=float)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"a UR pose is 6 finite numbers, got {pose!r}")
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(p[3:]).as_matrix()
    t[:3, 3] = p[:3]
    return t


def rotation_angle_deg(t_a: np.ndarray, t_b: np.ndarray) -> float:
    """Angle (deg) of the rotation between the orientations of two ``(4, 4)`` transforms."""
    r = t_a[:3, :3].T @ t_b[:3, :3]
    return float(np.degrees(Rotation.from_matrix(r).magnitude()))


def camera_pose_world(centre_world: np.ndarray, radius: float, pitch_rad: float,
                      yaw_rad: float) -> np.ndarray:
    """``T_world_camera`` (OpenCV optical frame) of the camera at ``(pitch, yaw)``.

    Args:
        centre_world: ``(3,)`` sphere centre V0 (world frame; any length unit).
        radius: sphere radius (same unit).
        pitch_rad, yaw_rad: the sphere convention of :mod:`davs.geometry.sphere`.

    Returns:
        ``(4, 4)``: the camera looks at V0 (its z axis), image up is the sphere's ``up``
        tangent (its -y axis), image right the ``side`` tangent (its x axis).
    """
    c = np.asarray(centre_world, dtype=float)
    eye = sphere.camera_position(c, radius, pitch_rad, yaw_rad)
    up, _ = sphere.tangent_frame(pitch_rad, yaw_rad)
    world_to_gl = look_at(eye, c, up)
    return invert(world_to_gl) @ CV_FROM_GL


def perceiver_tcp_pose(pitch_rad: float, yaw_rad: float, centre_world_m: np.ndarray,
                       radius_m: float, t_world_base: np.ndarray) -> np.ndarray:
    """``T_base_tcp`` the perceiver must reach for the camera to sit at ``(pitch, yaw)``.

    The TCP offset of the perceiver is ``T_flange_camera``, so its TCP is the camera's
    optical frame: ``T_base_tcp = inv(T_world_base) @ T_world_camera``.

    Args:
        pitch_rad, yaw_rad: camera angles (sphere convention).
        centre_world_m: ``(3,)`` sphere centre, world frame, metres.
        radius_m: sphere radius, metres.
        t_world_base: ``(4, 4)`` ``T_world_perceiverbase``.
    """
    return invert(t_world_base) @ camera_pose_world(centre_world_m, radius_m, pitch_rad,
                                                    yaw_rad)


def pitch_yaw_of_camera(camera_world: np.ndarray, centre_world: np.ndarray
                        ) -> tuple[float, float]:
    """``(pitch_rad, yaw_rad)`` of a camera position ``(3,)`` about ``centre_world`` (3,)."""
    p, y = sphere.pitch_yaw_from_unit(sphere.to_unit(camera_world, centre_world))
    return float(p), float(y)


def gl_view_from_camera_pose(t_world_camera: np.ndarray) -> np.ndarray:
    """``(4, 4)`` OpenGL world-to-camera (view) matrix of an OpenCV ``T_world_camera``."""
    return CV_FROM_GL @ invert(t_world_camera)


def projection_from_intrinsics(fx: float, fy: float, cx: float, cy: float, width: int,
                               height: int, near: float, far: float) -> np.ndarray:
    """``(4, 4)`` OpenGL projection of a pinhole camera.

    Pixel convention (as :mod:`davs.perception` and OpenCV): pixel centres at integers,
    ``col = cx + fx x / z``, ``row = cy + fy y / z`` in the OpenCV camera frame. With
    :func:`davs.perception.project_points` (``col = (ndc_x + 1) W / 2 - 0.5``) this needs
    ``P[0, 2] = 1 - 2 (cx + 0.5) / W`` and ``P[1, 2] = 2 (cy + 0.5) / H - 1``.
    """
    if not (0 < near < far):
        raise ValueError(f"need 0 < near < far, got {near}, {far}")
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 * fx / width
    m[0, 2] = 1.0 - 2.0 * (cx + 0.5) / width
    m[1, 1] = 2.0 * fy / height
    m[1, 2] = 2.0 * (cy + 0.5) / height - 1.0
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m
