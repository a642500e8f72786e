"""davs.envs.camera.SphereCamera on its own (no PyBullet): the perceiver's action and pose."""

import math

import numpy as np
import pytest

from davs.envs.camera import SphereCamera
from davs.geometry import sphere

CENTRE = np.array([0.1, -0.2, 0.3])
STEP = math.radians(2.0)


def _camera(pitch_deg=-50.0, yaw_deg=100.0):
    return SphereCamera(CENTRE, 0.8, math.radians(pitch_deg), math.radians(yaw_deg),
                        (math.radians(-89), math.radians(-30)),
                        (math.radians(45), math.radians(135)), STEP)


def test_normalized_pose_is_pitch_then_yaw_mapped_from_their_limits():
    cam = _camera(-50.0, 120.0)
    # pitch -50 in [-89, -30] -> 2 * 39 / 59 - 1; yaw 120 in [45, 135] -> 2 * 75 / 90 - 1
    np.testing.assert_allclose(cam.normalized_pose(), [2 * 39 / 59 - 1, 2 * 75 / 90 - 1],
                               atol=1e-6)
    np.testing.assert_allclose(_camera(-89.0, 45.0).normalized_pose(), [-1, -1], atol=1e-6)
    np.testing.assert_allclose(_camera(-30.0, 135.0).normalized_pose(), [1, 1], atol=1e-6)


def test_up_action_raises_elevation_along_the_meridian():
    cam = _camera()
    moved = cam.move(1.0, 0.0)
    assert moved == pytest.approx(STEP)
    assert cam.pitch_rad == pytest.approx(math.radians(-50.0) - STEP, abs=1e-12)
    assert cam.yaw_rad == pytest.approx(math.radians(100.0), abs=1e-12)
    cam.move(0.0, -1.0)  # a side step lowers yaw
    assert cam.yaw_rad < math.radians(100.0) - 0.5 * STEP


@pytest.mark.parametrize("a_up,a_side,length", [(1.0, 1.0, STEP), (-1.0, 0.6, STEP),
                                                 (0.3, 0.0, 0.3 * STEP), (0.3, -0.4, 0.5 * STEP)])
def test_action_norm_is_capped_at_one_step(a_up, a_side, length):
    cam = _camera()
    old = sphere.unit_from_pitch_yaw(cam.pitch_rad, cam.yaw_rad)
    up, side = cam.tangent_frame()
    assert cam.move(a_up, a_side) == pytest.approx(length)
    new = sphere.unit_from_pitch_yaw(cam.pitch_rad, cam.yaw_rad)
    scale = length / math.hypot(a_up, a_side)
    np.testing.assert_allclose(sphere.log(old, new), scale * (a_up * up + a_side * side),
                               atol=1e-12)
