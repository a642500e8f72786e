"""The numpy perception module: matrices, projection, visibility, heatmap, depth."""

import numpy as np
import pybullet as p
import pytest

from davs import perception as P


def test_matrices_match_pybullet():
    eye, target, up = np.array([2.0, -1.0, 1.5]), np.array([0.1, 0.2, 0.3]), np.array([0, 0, 1.0])
    view = P.look_at(eye, target, up)
    ref = np.asarray(p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist()))
    np.testing.assert_allclose(view, ref.reshape(4, 4).T, atol=1e-6)
    proj = P.perspective(45.0, 1.0, 0.1, 12.0)
    ref = np.asarray(p.computeProjectionMatrixFOV(45.0, 1.0, 0.1, 12.0))
    np.testing.assert_allclose(proj, ref.reshape(4, 4).T, atol=1e-6)


def test_projection_of_axis_point_is_image_centre_and_depth():
    view = P.look_at([0, 0, 5.0], [0, 0, 0], [0, 1.0, 0])
    proj = P.perspective(60.0, 1.0, 0.1, 10.0)
    pix, depth = P.project_points(np.array([[0, 0, 1.0], [0, 0, 6.0]]), view, proj, 64, 48)
    np.testing.assert_allclose(pix[0], [23.5, 31.5])  # pixel centres at integers
    assert depth[0] == pytest.approx(4.0)
    assert np.all(np.isnan(pix[1]))  # behind the camera
    # +y (image up) projects above the centre, +x to the right
    pix2, _ = P.project_points(np.array([[0, 0.5, 0], [0.5, 0, 0]]), view, proj, 64, 64)
    assert pix2[0, 0] < 31.5 and pix2[1, 1] > 31.5


def test_visibility_against_depth_image():
    view = P.look_at([0, 0, 5.0], [0, 0, 0], [0, 1.0, 0])
    proj = P.perspective(60.0, 1.0, 0.1, 10.0)
    depth = np.full((32, 32), 4.0, dtype=np.float32)  # a wall at z = 1
    pts = np.array([[0, 0, 1.0], [0, 0, 0.0], [0, 0, 1.05], [50.0, 0, 0]])
    mask, _ = P.visible_points(pts, depth, view, proj, tolerance=0.06)
    assert mask.tolist() == [True, False, True, False]  # on, behind, in front, outside


def test_heatmap_peaks_at_visible_points_only():
    pix = np.array([[10.0, 20.0], [30.0, 5.0]])
    heat = P.soi_heatmap(pix, np.array([True, False]), 40, 40, sigma_px=1.5)
    assert heat.dtype == np.uint8 and heat.shape == (40, 40)
    assert heat[10, 20] == 255 and heat[30, 5] == 0
    assert heat[10, 23] < 40  # two sigma away
    assert P.soi_heatmap(pix, np.zeros(2, bool), 8, 8).max() == 0


def test_quantize_depth_range_and_nan():
    q = P.quantize_depth(np.array([0.0, 0.5, 3.5, 6.5, 9.0, np.nan]), 0.5, 6.5)
    assert q.tolist() == [0, 0, 128, 255, 255, 255]


def test_count_pixels():
    seg = np.array([[1, 2], [2, -1]])
    assert P.count_pixels(seg, 2) == 2 and P.count_pixels(seg, 7) == 0


@pytest.mark.parametrize("pitch_deg,yaw_deg", [(-35, 60), (-82, 90), (-30, 45), (-60, 135)])
def test_sphere_convention_is_pybullets_yaw_pitch(pitch_deg, yaw_deg):
    from davs.geometry import sphere

    target, r = np.array([0.2, -0.1, 0.4]), 3.0
    pitch, yaw = np.radians(pitch_deg), np.radians(yaw_deg)
    eye = sphere.camera_position(target, r, pitch, yaw)
    up, _ = sphere.tangent_frame(pitch, yaw)
    ours = P.look_at(eye, target, up)
    ref = np.asarray(
        p.computeViewMatrixFromYawPitchRoll(target.tolist(), r, yaw_deg, pitch_deg, 0.0, 2)
    ).reshape(4, 4).T
    np.testing.assert_allclose(ours, ref, atol=1e-5)


def test_loop_area_of_known_loops():
    from davs.perception import loop_area

    square = np.array([[0, 0, 1], [2, 0, 1], [2, 1, 1], [0, 1, 1]], dtype=float)
    assert loop_area(square) == pytest.approx(2.0)
    assert loop_area(square[::-1]) == pytest.approx(2.0)  # either direction
    # in any plane: the same square stood up in x-z
    assert loop_area(square[:, [0, 2, 1]]) == pytest.approx(2.0)
    # a bow tie (two vertices swapped) encloses nothing net
    assert loop_area(square[[0, 1, 3, 2]]) == pytest.approx(0.0, abs=1e-12)
    assert loop_area(square[:2]) == 0.0
