"""davs.real.perception: golden values on synthetic RGB-D frames, the FOV map, the SOI."""

import math

import numpy as np
import pytest

pytest.importorskip("cv2")

from _real_synth import BLUE, GREEN, ring_frame  # noqa: E402

from davs import perception as simp  # noqa: E402
from davs.real import perception as P  # noqa: E402
from davs.real.interfaces import Intrinsics, RGBDFrame  # noqa: E402
from davs.real.transforms import (  # noqa: E402
    camera_pose_world,
    invert,
)

# Deliberately asymmetric: fx != fy, cx != W/2, cy != H/2, so a swap shows.
INTR = Intrinsics(fx=600.0, fy=640.0, cx=300.0, cy=260.0, width=640, height=480)
CENTRE = np.array([0.05, -0.03, 0.2])


def _pose():
    # A camera 0.6 m from the ring, 55 deg above it, yawed: not axis-aligned anywhere.
    return camera_pose_world(CENTRE, 0.6, math.radians(-55.0), math.radians(70.0))


def test_deproject_golden_values():
    # (col, row) = (cx + fx, cy) at depth 2 is 2 m right; (cx, cy + fy/2) at 1 is 0.5 m down.
    pts = P.deproject(np.array([260.0, 260.0 + 320.0]), np.array([900.0, 300.0]),
                      np.array([2.0, 1.0]), INTR)
    np.testing.assert_allclose(pts, [[2.0, 0.0, 2.0], [0.0, 0.5, 1.0]])


def test_ring_recovered_within_tolerance():
    t = _pose()
    width = 0.006
    frame = ring_frame(INTR, t, CENTRE, 0.1, width)
    mask = P.hsv_mask(frame.color_rgb, (40, 80, 40), (85, 255, 255))
    assert mask.sum() > 500
    pts = P.rim_points_world(mask, frame, t, (0.05, 3.0), 100000)
    rr = np.hypot(pts[:, 0] - CENTRE[0], pts[:, 1] - CENTRE[1])
    # Every recovered point lies on the annulus (the opening removes only edge pixels).
    assert np.all(np.abs(rr - 0.1) <= width / 2 + 1e-3)
    np.testing.assert_allclose(pts[:, 2], CENTRE[2], atol=1e-6)
    # Nearer parts of the ring have more pixels; the SOI's azimuth bins even that out.
    soi = P.soi_from_points(pts, CENTRE, 36)
    assert len(soi) == 36
    np.testing.assert_allclose(soi.mean(axis=0), CENTRE, atol=2e-3)


@pytest.mark.parametrize("bug", ["swap_f", "swap_c", "inverse_extrinsics", "flip_y"])
def test_intrinsic_and_extrinsic_bugs_are_caught(bug):
    t = _pose()
    frame = ring_frame(INTR, t, CENTRE, 0.1, 0.006)
    mask = P.hsv_mask(frame.color_rgb, (40, 80, 40), (85, 255, 255))
    intr, pose = INTR, t
    if bug == "swap_f":
        intr = Intrinsics(INTR.fy, INTR.fx, INTR.cx, INTR.cy, INTR.width, INTR.height)
    elif bug == "swap_c":
        intr = Intrinsics(INTR.fx, INTR.fy, INTR.cy, INTR.cx, INTR.width, INTR.height)
    elif bug == "inverse_extrinsics":
        pose = invert(t)
    else:
        pose = t @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL axes taken for OpenCV's
    bad = RGBDFrame(frame.color_rgb, frame.depth_m, intr)
    pts = P.rim_points_world(mask, bad, pose, (0.05, 3.0), 100000)
    rr = np.hypot(pts[:, 0] - CENTRE[0], pts[:, 1] - CENTRE[1])
    err = np.abs(rr - 0.1).max() + np.abs(pts[:, 2] - CENTRE[2]).max()
    assert err > 0.01


def test_hsv_mask_separates_rim_cube_and_cloth():
    rgb = np.zeros((4, 3, 3), np.uint8)
    rgb[:, 0] = GREEN
    rgb[:, 1] = BLUE
    rgb[:, 2] = (184, 168, 140)
    rim = P.hsv_mask(rgb, (40, 80, 40), (85, 255, 255), open_px=0)
    cube = P.hsv_mask(rgb, (100, 120, 30), (130, 255, 255), open_px=0)
    assert rim[:, 0].all() and not rim[:, 1:].any()
    assert cube[:, 1].all() and not cube[:, [0, 2]].any()


def test_soi_from_points_bins_a_full_and_a_half_ring():
    az = np.linspace(-math.pi, math.pi, 720, endpoint=False) + 0.001
    ring = np.stack([CENTRE[0] + 0.5 * np.cos(az), CENTRE[1] + 0.5 * np.sin(az),
                     np.full_like(az, 1.0)], axis=1)
    soi = P.soi_from_points(ring, CENTRE, 36)
    assert soi.shape == (36, 3)
    a = np.arctan2(soi[:, 1] - CENTRE[1], soi[:, 0] - CENTRE[0])
    assert np.all(np.diff(a) > 0)  # angular order
    np.testing.assert_allclose(np.hypot(soi[:, 0] - CENTRE[0], soi[:, 1] - CENTRE[1]), 0.5,
                               atol=0.01)
    half = P.soi_from_points(ring[az > 0], CENTRE, 36)
    assert len(half) == 18
    assert P.soi_from_points(np.zeros((0, 3)), CENTRE, 36).shape == (0, 3)


D435 = Intrinsics(615.0, 615.0, 319.5, 239.5, 640, 480)


def test_fov_map_golden_values():
    m = P.FovMap(D435, 45.0, 64)
    t = math.tan(math.radians(22.5))
    # Sim column 0's centre ray is at NDC -63/64: 319.5 - 615 t 63/64 = 68.73.
    assert m.map_cols[5, 0] == pytest.approx(319.5 - 615 * t * 63 / 64, abs=1e-3)
    assert m.map_rows[0, 5] == pytest.approx(239.5 - 615 * t * 63 / 64, abs=1e-3)
    # The sim's square is 509.5 px tall, the frame 480: two rows at the top and two at the
    # bottom fall outside it; every column is inside (510 < 640).
    assert not m.valid[:2].any() and not m.valid[62:].any()
    assert m.valid[2:62].all()
    # Symmetric about the principal point.
    assert (m.map_cols[0, 31] + m.map_cols[0, 32]) / 2 == pytest.approx(319.5)
    img = np.tile(np.arange(640, dtype=np.float32), (480, 1))
    out = m.apply(img, fill=-1.0)
    np.testing.assert_array_equal(out[2:62], np.rint(m.map_cols[2:62]))
    assert np.all(out[0] == -1.0)


def test_fov_map_agrees_with_the_sim_projection():
    # A point seen by the D435 at pixel (u, v) appears at the sim pixel whose ray maps there.
    m = P.FovMap(D435, 45.0, 64)
    rng = np.random.default_rng(0)
    pts_cv = np.c_[rng.uniform(-0.3, 0.3, (20, 2)), rng.uniform(1.0, 2.0, 20)]
    u = D435.cx + D435.fx * pts_cv[:, 0] / pts_cv[:, 2]
    v = D435.cy + D435.fy * pts_cv[:, 1] / pts_cv[:, 2]
    pts_gl = pts_cv * [1, -1, -1]  # the sim's camera frame (view = identity)
    pix, _ = simp.project_points(pts_gl, np.eye(4), simp.perspective(45.0, 1.0, 0.1, 10), 64,
                                 64)
    r, c = np.rint(pix[:, 0]).astype(int), np.rint(pix[:, 1]).astype(int)
    ok = (r >= 2) & (r < 62) & (c >= 0) & (c < 64)
    # One sim pixel spans ~8 D435 pixels.
    assert np.all(np.abs(m.map_cols[r[ok], c[ok]] - u[ok]) <= 4.1)
    assert np.all(np.abs(m.map_rows[r[ok], c[ok]] - v[ok]) <= 4.1)


def test_perceiver_cube_fraction_and_heat_from_a_synthetic_frame():
    from davs.real.config import load_config

    cfg = load_config().replace(scale_m_per_unit=1.0)
    t = camera_pose_world(CENTRE, 0.6, math.radians(-80.0), math.radians(90.0))
    frame = ring_frame(D435, t, CENTRE, 0.12, 0.01, cube=(CENTRE, 0.03))
    per = P.Perceiver(cfg.replace(centre_world_m=tuple(CENTRE)), 64, 45.0, (0.1, 2.0), D435)
    out = per.perceive(frame, t)
    assert out.image.shape == (2, 64, 64) and out.image.dtype == np.uint8
    assert len(out.soi_world) == 36 and out.ring_visible_mask.all()
    # The cube (6 cm at ~0.6 m) covers (0.06 / 0.6 / (2 tan 22.5 / 64))^2 ~ 60 sim pixels.
    expect = (0.06 / (0.6 * math.sin(math.radians(80))) / (2 * math.tan(math.radians(22.5))
                                                          / 64)) ** 2
    assert out.cube_pixels == pytest.approx(expect, rel=0.25)
    rc = np.rint(out.ring_pixels).astype(int)
    assert np.all(out.image[1][rc[:, 0], rc[:, 1]] >= 200)  # blobs on the SOI pixels
    assert out.image[1][30:34, 30:34].max() == 0  # the ring's centre stays dark
    # No blue, no cube.
    frame2 = ring_frame(D435, t, CENTRE, 0.12, 0.01)
    assert per.perceive(frame2, t).cube_pixels == 0


def test_the_rim_is_binned_about_the_bags_axis_not_about_an_off_axis_v0():
    """v3's V0 lies 0.6 units off the bag's axis, outside the mouth. Binned about V0, a full
    ring filled only a few of the 36 bins, each taking points of both lips; binned about the
    axis, every bin holds one point on the ring."""
    from davs.real.config import load_config

    cfg = load_config().replace(scale_m_per_unit=1.0, centre_world_m=tuple(CENTRE))
    axis = CENTRE + np.array([0.2, 0.0, 0.0])  # the ring's centre, 0.2 m off V0 (radius 0.12)
    t = camera_pose_world(axis, 0.6, math.radians(-89.0), math.radians(90.0))
    frame = ring_frame(D435, t, axis, 0.12, 0.01)

    def off_ring(soi):
        return np.abs(np.hypot(soi[:, 0] - axis[0], soi[:, 1] - axis[1]) - 0.12)

    good = P.Perceiver(cfg, 64, 45.0, (0.1, 2.0), D435, axis_world_units=axis).perceive(frame, t)
    assert len(good.soi_world) == 36 and off_ring(good.soi_world).max() < 0.01
    bad = P.Perceiver(cfg, 64, 45.0, (0.1, 2.0), D435).perceive(frame, t)  # about V0
    assert len(bad.soi_world) == 8  # the ring spans 2 asin(0.12 / 0.2) = 74 deg about V0

