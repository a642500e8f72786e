"""davs.real.transforms: the sphere convention on the robot, UR poses, projections."""

import math

import numpy as np
import pytest

from davs import perception as simp
from davs.envs.camera import SphereCamera
from davs.real import transforms as T

CENTRE = np.array([0.1, -0.2, 0.3])


def _sim_camera(pitch_deg, yaw_deg):
    return SphereCamera(CENTRE, 3.0, math.radians(pitch_deg), math.radians(yaw_deg),
                        (math.radians(-89), math.radians(-30)),
                        (math.radians(45), math.radians(135)), math.radians(2))


@pytest.mark.parametrize("pitch,yaw", [(-35, 60), (-89, 90), (-30, 45), (-60, 135), (-75, 97)])
def test_camera_pose_is_the_sim_cameras_pose(pitch, yaw):
    cam = _sim_camera(pitch, yaw)
    t = T.camera_pose_world(CENTRE, 3.0, cam.pitch_rad, cam.yaw_rad)
    np.testing.assert_allclose(T.gl_view_from_camera_pose(t), cam.view_matrix(), atol=1e-12)
    np.testing.assert_allclose(t[:3, 3], cam.position_world, atol=1e-12)
    up, side = cam.tangent_frame()
    np.testing.assert_allclose(t[:3, 0], side, atol=1e-12)  # image right
    np.testing.assert_allclose(t[:3, 1], -up, atol=1e-12)  # image down
    look = (CENTRE - cam.position_world) / 3.0
    np.testing.assert_allclose(t[:3, 2], look, atol=1e-12)  # optical axis at V0
    assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)


def test_perceiver_tcp_pose_golden():
    # Camera at pitch -30, yaw 90 (from +x, 30 deg up), r 0.6 about the origin; base at
    # (1, 0, 0) turned 180 deg about z: the TCP is at (1 - 0.6 cos 30, 0, 0.3) in the base.
    base = T.make_transform([1.0, 0.0, 0.0], [0.0, 0.0, 180.0])
    tcp = T.perceiver_tcp_pose(math.radians(-30), math.radians(90), np.zeros(3), 0.6, base)
    np.testing.assert_allclose(tcp[:3, 3], [1 - 0.6 * math.cos(math.radians(30)), 0, 0.3],
                               atol=1e-12)
    # The optical axis (world: towards -x and down 30 deg) is +x and down in the base.
    np.testing.assert_allclose(tcp[:3, 2], [math.cos(math.radians(30)), 0, -0.5], atol=1e-12)
    np.testing.assert_allclose(base @ tcp, T.camera_pose_world(np.zeros(3), 0.6,
                                                               math.radians(-30),
                                                               math.radians(90)), atol=1e-12)


def test_perceiver_tcp_pose_golden_with_a_base_that_is_not_its_own_inverse():
    # The base of the golden test above (180 deg about z through (1, 0, 0)) is its own
    # inverse, so it cannot tell T_base_tcp = inv(T_world_base) T_world_camera from
    # T_world_base T_world_camera. Here the base is at (0.5, -0.3, 0.2) turned +90 deg about
    # z: p_base = Rz(-90) (p_world - t), and Rz(-90) maps (x, y, z) to (y, -x, z).
    base = T.make_transform([0.5, -0.3, 0.2], [0.0, 0.0, 90.0])
    c30 = math.cos(math.radians(30))
    tcp = T.perceiver_tcp_pose(math.radians(-30), math.radians(90), np.zeros(3), 0.6, base)
    # Camera in the world: (0.6 cos 30, 0, 0.3); minus t: (0.6 cos 30 - 0.5, 0.3, 0.1).
    np.testing.assert_allclose(tcp[:3, 3], [0.3, 0.5 - 0.6 * c30, 0.1], atol=1e-12)
    # Optical axis (world (-cos 30, 0, -0.5)) and image right (world side = +y) in the base.
    np.testing.assert_allclose(tcp[:3, 2], [0.0, c30, -0.5], atol=1e-12)
    np.testing.assert_allclose(tcp[:3, 0], [1.0, 0.0, 0.0], atol=1e-12)
    general = T.make_transform([0.3, -0.2, 0.1], [10.0, -20.0, 35.0])
    tcp = T.perceiver_tcp_pose(-0.7, 1.2, CENTRE, 0.6, general)
    np.testing.assert_allclose(general @ tcp, T.camera_pose_world(CENTRE, 0.6, -0.7, 1.2),
                               atol=1e-12)


def test_rpy_is_extrinsic_xyz():
    # R = Rz(90) Rx(90): x -> y, y -> z, z -> x.
    r = T.make_transform([0, 0, 0], [90.0, 0.0, 90.0])[:3, :3]
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_ur_pose_round_trip_and_axis_angle():
    t = T.make_transform([0.3, -0.2, 0.5], [10.0, -40.0, 130.0])
    pose = T.ur_pose_from_matrix(t)
    np.testing.assert_allclose(T.matrix_from_ur_pose(pose), t, atol=1e-12)
    # 90 deg about z is rotation vector (0, 0, pi/2).
    p = T.ur_pose_from_matrix(T.make_transform([1, 2, 3], [0, 0, 90]))
    np.testing.assert_allclose(p, [1, 2, 3, 0, 0, math.pi / 2], atol=1e-12)
    with pytest.raises(ValueError):
        T.matrix_from_ur_pose([0, 0, 0, 0, float("nan"), 0])
    np.testing.assert_allclose(T.invert(t) @ t, np.eye(4), atol=1e-12)


def test_projection_from_intrinsics_matches_the_pinhole_model():
    fx, fy, cx, cy, w, h = 600.0, 640.0, 300.0, 260.0, 640, 480
    proj = T.projection_from_intrinsics(fx, fy, cx, cy, w, h, 0.05, 20.0)
    rng = np.random.default_rng(1)
    p_cv = np.c_[rng.uniform(-0.5, 0.5, (10, 2)), rng.uniform(0.5, 3.0, 10)]
    t_world_cam = T.make_transform([0.2, 0.1, 1.0], [170.0, 10.0, 30.0])
    p_world = p_cv @ t_world_cam[:3, :3].T + t_world_cam[:3, 3]
    pix, depth = simp.project_points(p_world, T.gl_view_from_camera_pose(t_world_cam), proj,
                                     w, h)
    np.testing.assert_allclose(pix[:, 1], cx + fx * p_cv[:, 0] / p_cv[:, 2], atol=1e-9)
    np.testing.assert_allclose(pix[:, 0], cy + fy * p_cv[:, 1] / p_cv[:, 2], atol=1e-9)
    np.testing.assert_allclose(depth, p_cv[:, 2], atol=1e-12)


def test_pitch_yaw_of_camera_inverts_the_convention():
    for p, y in [(-35, 60), (-80, 120), (-30, 45)]:
        pos = T.camera_pose_world(CENTRE, 2.0, math.radians(p), math.radians(y))[:3, 3]
        pp, yy = T.pitch_yaw_of_camera(pos, CENTRE)
        assert (math.degrees(pp), math.degrees(yy)) == pytest.approx((p, y))


def test_sim_action_seconds_is_the_scenes():
    from davs.real.env import SIM_ACTION_SECONDS
    from davs.sim.scene import SceneParams

    sp = SceneParams()
    assert SIM_ACTION_SECONDS == pytest.approx(sp.time_step * sp.substeps)
