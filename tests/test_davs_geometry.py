"""Tests of davs.geometry.davs: Algorithm 2 (Eqs. 2-5), the sector map and the camera step."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from davs.geometry import (
    Davs,
    build_davs,
    example_ring,
    make_ring,
    sphere,
    step_camera,
)

SETTINGS = settings(max_examples=40, deadline=None)
CENTER = np.array([0.05, -0.02, 0.1])


@st.composite
def scenes(draw, camera_pitch=(-85.0, -3.0)):
    """Random bag-opening rings well above V0 and a camera on the upper hemisphere."""
    n = draw(st.integers(3, 64))
    rim = draw(st.floats(0.05, 0.2))
    height = rim * draw(st.floats(1.0, 3.0))
    tilt = math.radians(draw(st.floats(0.0, 25.0)))
    az = draw(st.floats(-math.pi, math.pi))
    irregularity = draw(st.floats(0.0, 0.15))
    offset = (draw(st.floats(-0.3, 0.3)) * rim, draw(st.floats(-0.3, 0.3)) * rim)
    seed = draw(st.integers(0, 2**32 - 1))
    soi = make_ring(
        n,
        center=CENTER,
        rim_radius=rim,
        height=height,
        tilt_rad=tilt,
        tilt_azimuth_rad=az,
        irregularity=irregularity,
        offset=offset,
        rng=np.random.default_rng(seed),
    )
    radius = draw(st.floats(0.3, 1.0))
    pitch = math.radians(draw(st.floats(*camera_pitch)))
    yaw = draw(st.floats(-math.pi, math.pi))
    cam = sphere.camera_position(CENTER, radius, pitch, yaw)
    return soi, cam, CENTER, radius


def unit(d: Davs, p: np.ndarray) -> np.ndarray:
    return (np.asarray(p) - d.center) / d.radius


def on_boundary(d: Davs, p: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether unit point p lies on one of the polygon's geodesic edges."""
    x = unit(d, p)
    verts = unit(d, d.projected)
    for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
        n = np.cross(a, b)
        n /= np.linalg.norm(n)
        if abs(x @ n) < tol:
            if sphere.distance(a, x) + sphere.distance(x, b) <= sphere.distance(a, b) + tol:
                return True
    return False


def all_finite(d: Davs) -> bool:
    fields = [getattr(d, f.name) for f in dataclasses.fields(d) if f.name != "karcher"]
    arrays = [np.asarray(v, dtype=float) for v in fields if not isinstance(v, bool)]
    return all(np.all(np.isfinite(a)) for a in arrays)


@SETTINGS
@given(scenes())
def test_polygon_boundary_and_centroid(scene):
    soi, cam, center, r = scene
    d = build_davs(*scene)
    assert all_finite(d)
    # Projected vertices and boundary samples lie on S²(r).
    for pts in (d.projected, d.boundary):
        np.testing.assert_allclose(np.linalg.norm(pts - center, axis=1), r, rtol=1e-12)
    # Vertices are the hull of the SOI, counter-clockwise and convex seen from outside.
    verts = unit(d, d.projected)
    assert verts.shape[0] >= 3
    np.testing.assert_allclose(verts, sphere.to_unit(soi[d.hull_indices], center), atol=1e-12)
    nxt = np.roll(verts, -1, axis=0)
    nxt2 = np.roll(verts, -2, axis=0)
    assert np.all(np.einsum("ij,ij->i", np.cross(verts, nxt), nxt2) > 0)
    # Every SOI direction is in M' (the hull contains them all).
    for p in soi:
        assert d.region_contains(p)
    # The boundary is sampled densely enough and passes through all vertices.
    chords = np.linalg.norm(np.diff(np.vstack((d.boundary, d.boundary[:1])), axis=0), axis=1)
    assert chords.max() <= r * math.radians(2.0) * (1 + 1e-9)
    for v in d.projected:
        assert np.min(np.linalg.norm(d.boundary - v, axis=1)) < 1e-12
    # O0: the Karcher gradient vanishes and O0 lies inside the polygon.
    o = unit(d, d.centroid)
    assert np.linalg.norm(sphere.log(o, verts).sum(axis=0)) < 1e-8
    assert d.region_contains(d.centroid)


@SETTINGS
@given(scenes(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_cone_property(scene, wa, wb):
    """A direction inside M' is in the cone from V0 spanned by the hull of the SOI."""
    soi, cam, center, r = scene
    d = build_davs(*scene)
    rng = np.random.default_rng(int(1e6 * (wa + 2 * wb)))
    w = rng.dirichlet(np.ones(soi.shape[0]))
    inside = center + (w @ (soi - center))  # in the cone spanned by the SOI
    assert d.region_contains(inside)
    # And a direction outside the hull's cone is not in M': push a vertex outwards.
    o = unit(d, d.centroid)
    v = unit(d, d.projected[0])
    outside = sphere.exp(o, 1.05 * sphere.log(o, v))
    assert not d.region_contains(center + r * outside)


@SETTINGS
@given(scenes())
def test_p1_p2_perpendicularity_and_labels(scene):
    d = build_davs(*scene)
    assume(not d.at_centroid)
    o, c = unit(d, d.centroid), unit(d, d.camera)
    p1, p2 = unit(d, d.p1), unit(d, d.p2)
    # P1, P2 on ∂M'.
    assert on_boundary(d, d.p1) and on_boundary(d, d.p2)
    # O0, P1, P2 on one great circle, on opposite sides of O0.
    assert abs(np.linalg.det(np.stack((o, p1, p2)))) < 1e-9
    t1, t2 = sphere.log(o, p1), sphere.log(o, p2)
    assert t1 @ t2 < 0
    # That great circle is perpendicular at O0 to the geodesic from P0 to O0.
    back = sphere.log(o, c)
    assert abs(back @ t1) / (np.linalg.norm(back) * np.linalg.norm(t1)) < 1e-8
    # Tangent vectors at P0: v_i = log_P0(·) on S²(r).
    np.testing.assert_allclose(d.v0, d.radius * sphere.log(c, o), atol=1e-12)
    np.testing.assert_allclose(d.v1, d.radius * sphere.log(c, p1), atol=1e-12)
    np.testing.assert_allclose(d.v2, d.radius * sphere.log(c, p2), atol=1e-12)
    # P1 on the left of v0 seen from outside, P2 on the right.
    n = d.normal
    assert n @ np.cross(d.v0, d.v1) > 0 and n @ np.cross(d.v0, d.v2) < 0
    # Angles.
    assert d.theta1 == pytest.approx(sphere.angle_between(d.v1, d.v0), abs=1e-12)
    assert d.theta2 == pytest.approx(sphere.angle_between(d.v2, d.v0), abs=1e-12)
    assert 0 < d.theta1 < math.pi and 0 < d.theta2 < math.pi
    assert d.theta1 + d.theta2 < math.pi


@SETTINGS
@given(scenes(), st.floats(-1.0, 1.0), st.floats(0.0, 1.0))
def test_direction_map(scene, u, omega):
    d = build_davs(*scene)
    e0 = d.forward
    e1 = d.v1 / np.linalg.norm(d.v1)
    e2 = d.v2 / np.linalg.norm(d.v2)
    if not d.at_centroid:
        np.testing.assert_allclose(e0, d.v0 / np.linalg.norm(d.v0), atol=1e-14)
    # u = 0 and omega = 0 give v0's direction.
    np.testing.assert_allclose(d.direction(0.0, omega), e0, atol=1e-14)
    np.testing.assert_allclose(d.direction(u, 0.0), e0, atol=1e-14)
    # omega = 1: the sector's ends are v2's and v1's directions.
    np.testing.assert_allclose(d.direction(1.0, 1.0), e1, atol=1e-9)
    np.testing.assert_allclose(d.direction(-1.0, 1.0), e2, atol=1e-9)
    # A unit tangent at P0, at the advertised angle from v2, inside the sector.
    v = d.direction(u, omega)
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-14)
    assert abs(v @ d.normal) < 1e-14
    lo, hi = d.sector(omega)
    ang = d.angle(u, omega)
    assert lo - 1e-12 <= ang <= hi + 1e-12
    assert sphere.angle_between(v, d.v2) == pytest.approx(ang, abs=1e-9)
    assert d.sector(1.0) == pytest.approx((0.0, d.theta1 + d.theta2))
    # Piecewise linear and monotone in u.
    angles = [d.angle(x, omega) for x in np.linspace(-1, 1, 9)]
    assert np.all(np.diff(angles) >= -1e-15)


@SETTINGS
@given(scenes())
def test_triangle_membership(scene):
    d = build_davs(*scene)
    for p in (d.camera, d.p1, d.p2, d.centroid):
        assert d.contains(p)
    c = unit(d, d.camera)
    # A point just beyond P1 away from P0, and the antipode of P0, are outside M.
    beyond = sphere.exp(unit(d, d.p1), 0.05 * sphere.log(unit(d, d.p1), unit(d, d.p2)) * -1.0)
    assert not d.contains(d.center + d.radius * beyond)
    assert not d.contains(d.center - d.radius * c)
    # The triangle's interior: a small step from P0 in any sector direction (omega < 1).
    for u in (-0.9, 0.0, 0.9):
        x = sphere.exp(c, 1e-3 * d.direction(u, 0.99))
        assert d.contains(d.center + d.radius * x)


PITCH_LIMITS = (math.radians(-80.0), math.radians(-5.0))
YAW_LIMITS = (-math.pi, math.pi)


@SETTINGS
@given(scenes(camera_pitch=(-80.0, -5.0)), st.floats(-1, 1), st.floats(0, 1), st.floats(0, 0.3))
def test_camera_step_stays_on_sphere_and_in_limits(scene, u, omega, step):
    d = build_davs(*scene)
    pitch, yaw = d.camera_pitch_yaw()
    p, y = d.step(u, step, omega=omega, pitch_limits_rad=PITCH_LIMITS, yaw_limits_rad=YAW_LIMITS)
    assert PITCH_LIMITS[0] <= p <= PITCH_LIMITS[1] and YAW_LIMITS[0] <= y <= YAW_LIMITS[1]
    eye = sphere.camera_position(d.center, d.radius, p, y)
    assert np.linalg.norm(eye - d.center) == pytest.approx(d.radius)
    assert eye[2] >= d.center[2]
    # Unclipped steps follow the geodesic in the chosen direction.
    c = unit(d, d.camera)
    target = sphere.exp(c, step * d.direction(u, omega))
    tp, _ = sphere.pitch_yaw_from_unit(target)
    if PITCH_LIMITS[0] + 1e-6 < tp < PITCH_LIMITS[1] - 1e-6:
        np.testing.assert_allclose(sphere.unit_from_pitch_yaw(p, y), target, atol=1e-9)


def test_step_camera_keeps_to_the_upper_hemisphere():
    up, _ = sphere.tangent_frame(-0.1, 0.0)
    p, _ = step_camera(-up, 0.5, -0.1, 0.0, pitch_limits_rad=(-1.5, 0.5))
    assert p == 0.0  # clipped at the horizon even though the limit allowed more
    with pytest.raises(ValueError, match="step_rad"):
        step_camera(up, -0.1, -0.1, 0.0)
    with pytest.raises(ValueError, match="step_rad"):
        step_camera(up, math.nan, -0.1, 0.0)
    with pytest.raises(ValueError, match="ordered"):
        step_camera(up, 0.1, -0.1, 0.0, pitch_limits_rad=(0.0, -1.0))
    with pytest.raises(ValueError, match="hemisphere"):
        step_camera(up, 0.1, -0.1, 0.0, pitch_limits_rad=(0.2, 0.4))
    with pytest.raises(ValueError, match="direction"):
        step_camera(np.array([np.nan, 0, 0]), 0.1, -0.1, 0.0)


# ---- golden cases --------------------------------------------------------------------------
@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, -120.0])
@pytest.mark.parametrize("n", [3, 8, 36])
def test_golden_symmetric_horizontal_ring_puts_centroid_at_pole(n, yaw_deg):
    soi = make_ring(n, center=CENTER, rim_radius=0.1, height=0.12)
    cam = sphere.camera_position(CENTER, 0.5, math.radians(-20.0), math.radians(yaw_deg))
    d = build_davs(soi, cam, CENTER, 0.5)
    np.testing.assert_allclose(d.centroid, CENTER + [0, 0, 0.5], atol=1e-12)
    assert d.projected.shape[0] == n
    assert not d.inside and not d.at_centroid
    if n == 36:  # nearly circular: P1 and P2 nearly mirror images about the P0-O0 plane
        assert d.theta1 == pytest.approx(d.theta2, abs=0.02)


def test_example_ring_is_valid():
    scene = example_ring()
    d = build_davs(*scene)
    assert scene.soi_world.shape == (36, 3)
    assert not d.inside and d.theta1 > 0.1 and d.theta2 > 0.1


def test_labels_do_not_swap_between_nearby_cameras():
    scene = example_ring()
    pitch, yaw = math.radians(-20.0), math.radians(60.0)
    prev = None
    for k in range(20):
        cam = sphere.camera_position(scene.center, scene.radius, pitch, yaw + 0.01 * k)
        d = build_davs(scene.soi_world, cam, scene.center, scene.radius)
        if prev is not None:
            assert np.linalg.norm(d.p1 - prev.p1) < np.linalg.norm(d.p1 - prev.p2)
        prev = d


# ---- edge cases ----------------------------------------------------------------------------
def test_camera_inside_region():
    scene = example_ring()
    d0 = build_davs(*scene)
    o = unit(d0, d0.centroid)
    inner = sphere.exp(o, 0.5 * sphere.log(o, unit(d0, d0.projected[0])))
    d = build_davs(scene.soi_world, scene.center + scene.radius * inner, scene.center, 0.6)
    assert d.inside and not d.at_centroid and all_finite(d)
    assert d.normal @ np.cross(d.v0, d.v1) > 0
    assert on_boundary(d, d.p1) and on_boundary(d, d.p2)
    np.testing.assert_allclose(d.direction(-1.0), d.v2 / np.linalg.norm(d.v2), atol=1e-9)


def test_camera_at_centroid():
    scene = example_ring()
    d0 = build_davs(*scene)
    d = build_davs(scene.soi_world, d0.centroid, scene.center, scene.radius)
    assert d.at_centroid and d.inside and all_finite(d)
    assert np.all(d.v0 == 0.0)
    assert d.theta1 == pytest.approx(math.pi / 2) and d.theta2 == pytest.approx(math.pi / 2)
    pitch, yaw = sphere.pitch_yaw_from_unit(d.normal)
    up, _ = sphere.tangent_frame(float(pitch), float(yaw))
    np.testing.assert_allclose(d.direction(0.0), up, atol=1e-14)
    np.testing.assert_allclose(d.direction(1.0), d.v1 / np.linalg.norm(d.v1), atol=1e-9)
    np.testing.assert_allclose(d.direction(-1.0), d.v2 / np.linalg.norm(d.v2), atol=1e-9)
    assert on_boundary(d, d.p1) and on_boundary(d, d.p2)
    # M degenerates to the arc P1-P2 through P0.
    assert d.contains(d.camera) and d.contains(d.p1) and d.contains(d.p2)
    off = sphere.exp(unit(d, d.camera), 0.01 * up)
    assert not d.contains(d.center + d.radius * off)
    for u in np.linspace(-1, 1, 5):
        assert np.all(np.isfinite(d.direction(u)))


def test_camera_antipodal_to_centroid():
    scene = example_ring()
    d0 = build_davs(*scene)
    anti = 2 * scene.center - d0.centroid  # reflect O0 through V0
    d = build_davs(scene.soi_world, anti, scene.center, scene.radius)
    assert all_finite(d) and not d.inside and not d.at_centroid
    assert np.linalg.norm(d.v0) == pytest.approx(math.pi * scene.radius)
    assert on_boundary(d, d.p1) and on_boundary(d, d.p2)
    np.testing.assert_allclose(d.direction(0.0), d.v0 / np.linalg.norm(d.v0), atol=1e-14)
    for u in np.linspace(-1, 1, 5):
        assert np.all(np.isfinite(d.direction(u)))


def test_camera_off_sphere_is_projected_radially():
    scene = example_ring()
    d = build_davs(
        scene.soi_world,
        scene.center + 2 * (scene.camera_world - scene.center),
        scene.center,
        scene.radius,
    )
    np.testing.assert_allclose(d.camera, scene.camera_world, atol=1e-12)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda s, c, v, r: (s[:2], c, v, r), "at least 3"),
        (lambda s, c, v, r: (s[:, :2], c, v, r), "shape"),
        (lambda s, c, v, r: (s, c[:2], v, r), "camera_world"),
        (lambda s, c, v, r: (s, c, v[None], r), "center"),
        (lambda s, c, v, r: (np.where(s == s[0, 0], np.nan, s), c, v, r), "NaN"),
        (lambda s, c, v, r: (s, c + np.inf, v, r), "NaN"),
        (lambda s, c, v, r: (s, c, v, 0.0), "radius"),
        (lambda s, c, v, r: (s, c, v, math.nan), "radius"),
        (lambda s, c, v, r: (s, v, v, r), "camera coincides"),
        (lambda s, c, v, r: (np.vstack((s, v)), c, v, r), "coincides with the sphere centre"),
    ],
)
def test_bad_inputs_raise(mutate, match):
    scene = example_ring()
    with pytest.raises(ValueError, match=match):
        build_davs(*mutate(*scene))


def test_degenerate_rings_raise():
    c = np.zeros(3)
    line = np.stack((np.linspace(-0.1, 0.1, 10), np.zeros(10), np.full(10, 0.2)), axis=1)
    with pytest.raises(ValueError, match="degenerate"):
        build_davs(line, np.array([0.5, 0.0, 0.2]), c, 0.6)
    same = np.tile([0.0, 0.0, 0.2], (5, 1))
    with pytest.raises(ValueError, match="degenerate"):
        build_davs(same, np.array([0.5, 0.0, 0.2]), c, 0.6)
    sliver = line + np.array([0.0, 1e-7, 0.0]) * np.sin(np.arange(10))[:, None]
    with pytest.raises(ValueError, match="degenerate"):
        build_davs(sliver, np.array([0.5, 0.0, 0.2]), c, 0.6)


@pytest.mark.parametrize("height", [0.0, 0.02, -0.02])
def test_focus_inside_or_level_with_ring_raises(height):
    soi = make_ring(24, center=np.zeros(3), rim_radius=0.12, height=height)
    with pytest.raises(ValueError, match="80 deg|mean direction"):
        build_davs(soi, np.array([0.0, -0.5, 0.3]), np.zeros(3), 0.6)


def test_bad_options_and_arguments_raise():
    scene = example_ring()
    with pytest.raises(ValueError, match="boundary_spacing_rad"):
        build_davs(*scene, boundary_spacing_rad=0.0)
    with pytest.raises(ValueError, match="max_spread_deg"):
        build_davs(*scene, max_spread_deg=95.0)
    d = build_davs(*scene)
    for u, omega in ((1.5, 1.0), (math.nan, 1.0), (0.0, -0.1), (0.0, math.nan)):
        with pytest.raises(ValueError):
            d.direction(u, omega)
    with pytest.raises(ValueError):
        d.contains(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError):
        d.contains(d.center)


def test_davs_is_frozen_and_read_only():
    d = build_davs(*example_ring())
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.theta1 = 0.0  # type: ignore[misc]
    for name in ("projected", "boundary", "centroid", "p1", "v0", "camera"):
        with pytest.raises(ValueError):
            getattr(d, name)[0] = 0.0


# ---- golden values (each test below kills a planted mutant) ----------------------------------
def test_min_roundness_is_the_isoperimetric_ratio_4_pi_a_over_l_squared():
    """A 2a x 2b rectangle on the plane z = 1 above V0 = 0: its gnomonic image about the mean
    direction (+z) is the same rectangle, so 4 pi A / L^2 = pi a b / (a + b)^2 by hand."""
    a, b = 0.2, 0.5
    soi = np.array([[a, b, 1.0], [-a, b, 1.0], [-a, -b, 1.0], [a, -b, 1.0]])
    ratio = math.pi * a * b / (a + b) ** 2
    cam = sphere.camera_position(np.zeros(3), 0.6, math.radians(-30.0), 0.0)
    d = build_davs(soi, cam, np.zeros(3), 0.6, min_roundness=ratio * (1 - 1e-9))
    assert sorted(d.hull_indices.tolist()) == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="degenerate"):
        build_davs(soi, cam, np.zeros(3), 0.6, min_roundness=ratio * (1 + 1e-9))


@pytest.mark.parametrize("gap", [3e-5, 9e-5, 2e-4])
def test_v0_is_accurate_for_a_camera_next_to_the_centroid(gap):
    """v0 = r log_P0(O0) to full relative precision when P0 is a hair from O0 (either side
    of the 1e-4 series switch of the log map), checked against sphere.log."""
    scene = example_ring()
    d0 = build_davs(*scene)
    o = unit(d0, d0.centroid)
    up, _ = sphere.tangent_frame(*(float(a) for a in sphere.pitch_yaw_from_unit(o)))
    cam = scene.center + scene.radius * sphere.exp(o, gap * up)
    d = build_davs(scene.soi_world, cam, scene.center, scene.radius)
    assert not d.at_centroid
    ref = d.radius * sphere.log(d.normal, unit(d, d.centroid))
    np.testing.assert_allclose(d.v0, ref, rtol=1e-10, atol=0)
    assert np.linalg.norm(d.v0) == pytest.approx(gap * d.radius, rel=1e-9, abs=0)


@pytest.mark.parametrize("omega", [0.0, 0.3, 0.7, 1.0])
def test_sector_is_the_papers_range_and_the_direction_maps_ends(omega):
    """[theta2 (1 - omega), theta2 + theta1 omega] with v2 as the zero-degree axis (the
    paper's omega-range); u = -1 and u = 1 reach its ends. Deterministic, with theta1 !=
    theta2 so a swapped theta shows."""
    d = build_davs(*example_ring())
    assert abs(d.theta1 - d.theta2) > 0.02
    lo, hi = d.sector(omega)
    assert (lo, hi) == pytest.approx((d.theta2 * (1 - omega), d.theta2 + d.theta1 * omega),
                                     abs=1e-15)
    assert (d.angle(-1.0, omega), d.angle(1.0, omega)) == pytest.approx((lo, hi), abs=1e-15)
    assert sphere.angle_between(d.direction(-1.0, omega), d.v2) == pytest.approx(lo, abs=1e-9)
    assert sphere.angle_between(d.direction(1.0, omega), d.v2) == pytest.approx(hi, abs=1e-9)
