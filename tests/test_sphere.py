"""Tests of davs.geometry.sphere: the viewing-sphere convention and primitives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from davs.geometry import sphere

SETTINGS = settings(max_examples=60, deadline=None)

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1e-3)
unit = vec3.map(lambda v: np.asarray(v) / np.linalg.norm(v))


@st.composite
def tangent_at(draw, max_norm=math.pi - 1e-3):
    x = draw(unit)
    w = np.asarray(draw(vec3))
    w = w - (w @ x) * x
    n = np.linalg.norm(w)
    if n < 1e-6:
        w = sphere._perpendicular(x)
        n = 1.0
    t = draw(st.floats(0.0, max_norm))
    return x, w / n * t


@SETTINGS
@given(unit, unit)
def test_exp_log_round_trip(x, y):
    # Near the antipode the direction of log is ill-conditioned (1 / sin of the angle);
    # the antipodal case is covered separately.
    assume(x @ y > -1.0 + 1e-6)
    v = sphere.log(x, y)
    assert abs(v @ x) < 1e-12
    assert abs(np.linalg.norm(v) - sphere.distance(x, y)) < 1e-12
    np.testing.assert_allclose(sphere.exp(x, v), y, atol=1e-12)


@SETTINGS
@given(tangent_at())
def test_log_exp_round_trip(xv):
    x, v = xv
    y = sphere.exp(x, v)
    assert abs(np.linalg.norm(y) - 1.0) < 1e-14
    np.testing.assert_allclose(sphere.log(x, y), v, atol=1e-9)


@SETTINGS
@given(tangent_at(max_norm=1e-5))
def test_log_of_nearby_points_is_accurate(xv):
    x, v = xv
    y = sphere.exp(x, v)
    got = sphere.log(x, y)
    # Relative accuracy even for tiny angles (no cancellation in y - (x . y) x).
    assert np.linalg.norm(got - v) <= 1e-15 + 1e-6 * np.linalg.norm(v)


def test_log_identical_and_antipodal_points_are_finite():
    for x in (np.array([0.0, 0.0, 1.0]), np.array([0.6, -0.8, 0.0]), np.ones(3) / math.sqrt(3)):
        z = sphere.log(x, x)
        assert np.all(np.isfinite(z)) and np.linalg.norm(z) == 0.0
        v = sphere.log(x, -x)
        assert np.all(np.isfinite(v))
        assert abs(np.linalg.norm(v) - math.pi) < 1e-12
        assert abs(v @ x) < 1e-12
        np.testing.assert_allclose(sphere.exp(x, v), -x, atol=1e-12)
        assert sphere.distance(x, -x) == pytest.approx(math.pi)
        assert sphere.distance(x, x) == 0.0


def test_log_broadcasts_over_targets():
    x = np.array([0.0, 0.0, 1.0])
    ys = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    v = sphere.log(x, ys)
    assert v.shape == (3, 3) and np.all(np.isfinite(v))
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), [math.pi / 2, math.pi, 0.0])


@SETTINGS
@given(st.floats(-1.5, 1.5), st.floats(-math.pi + 1e-9, math.pi))
def test_pitch_yaw_round_trip(pitch, yaw):
    n = sphere.unit_from_pitch_yaw(pitch, yaw)
    assert abs(np.linalg.norm(n) - 1.0) < 1e-14
    p, y = sphere.pitch_yaw_from_unit(n)
    assert p == pytest.approx(pitch, abs=1e-12)
    assert math.remainder(float(y) - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_pybullet_convention():
    np.testing.assert_allclose(sphere.unit_from_pitch_yaw(-math.pi / 2, 0.3), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(sphere.unit_from_pitch_yaw(0.0, 0.0), [0, -1, 0], atol=1e-15)
    np.testing.assert_allclose(sphere.unit_from_pitch_yaw(0.0, math.pi / 2), [1, 0, 0], atol=1e-15)
    eye = sphere.camera_position(np.array([1.0, 2.0, 3.0]), 2.0, -math.pi / 6, 0.0)
    np.testing.assert_allclose(eye, [1.0, 2.0 - 2.0 * math.cos(math.pi / 6), 3.0 + 1.0])


@SETTINGS
@given(st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_tangent_frame_orthonormal_and_matches_finite_differences(pitch, yaw):
    up, side = sphere.tangent_frame(pitch, yaw)
    n = sphere.unit_from_pitch_yaw(pitch, yaw)
    frame = np.stack((up, side, n))
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-14)
    # Right-handed with the outward normal: up x side = -n, i.e. side x up = n.
    np.testing.assert_allclose(np.cross(side, up), n, atol=1e-14)
    h = 1e-6
    d_up = sphere.unit_from_pitch_yaw(pitch - h, yaw) - sphere.unit_from_pitch_yaw(pitch + h, yaw)
    np.testing.assert_allclose(d_up / (2 * h), up, atol=1e-8)
    d_side = sphere.unit_from_pitch_yaw(pitch, yaw + h) - sphere.unit_from_pitch_yaw(pitch, yaw - h)
    np.testing.assert_allclose(d_side / (2 * h * math.cos(pitch)), side, atol=1e-7)


def test_tangent_frame_at_pole_is_defined():
    up, side = sphere.tangent_frame(-math.pi / 2, 0.7)
    n = np.array([0.0, 0.0, 1.0])
    for t in (up, side):
        assert np.all(np.isfinite(t)) and abs(t @ n) < 1e-15
        assert np.linalg.norm(t) == pytest.approx(1.0)


@SETTINGS
@given(st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi), finite, finite)
def test_tangent_to_up_side_inverts_the_frame(pitch, yaw, a, b):
    up, side = sphere.tangent_frame(pitch, yaw)
    a_up, a_side = sphere.tangent_to_up_side(a * up + b * side, pitch, yaw)
    assert a_up == pytest.approx(a, abs=1e-14) and a_side == pytest.approx(b, abs=1e-14)


PITCH_LIMITS = (math.radians(-80.0), math.radians(-10.0))
YAW_LIMITS = (math.radians(-120.0), math.radians(120.0))


@SETTINGS
@given(
    st.floats(*PITCH_LIMITS),
    st.floats(*YAW_LIMITS),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
)
def test_move_on_sphere_stays_within_limits_and_on_sphere(pitch, yaw, du, ds):
    p, y = sphere.move_on_sphere(pitch, yaw, du, ds, PITCH_LIMITS, YAW_LIMITS)
    assert PITCH_LIMITS[0] <= p <= PITCH_LIMITS[1]
    assert YAW_LIMITS[0] <= y <= YAW_LIMITS[1]
    center = np.array([0.1, -0.2, 0.3])
    eye = sphere.camera_position(center, 0.7, p, y)
    assert np.linalg.norm(eye - center) == pytest.approx(0.7, abs=1e-14)


@SETTINGS
@given(st.floats(-1.2, -0.4), st.floats(-1.0, 1.0), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05))
def test_move_on_sphere_follows_the_geodesic(pitch, yaw, du, ds):
    p, y = sphere.move_on_sphere(pitch, yaw, du, ds, (-1.5, 0.0), (-math.pi, math.pi))
    old = sphere.unit_from_pitch_yaw(pitch, yaw)
    new = sphere.unit_from_pitch_yaw(p, y)
    assert sphere.distance(old, new) == pytest.approx(math.hypot(du, ds), abs=1e-12)
    up, side = sphere.tangent_frame(pitch, yaw)
    np.testing.assert_allclose(sphere.log(old, new), du * up + ds * side, atol=1e-12)


def test_clip_pitch_yaw_wraps_yaw():
    p, y = sphere.clip_pitch_yaw(0.3, 2 * math.pi + 0.1, (-1.0, 0.0), (-math.pi, math.pi))
    assert p == 0.0 and y == pytest.approx(0.1)


@SETTINGS
@given(unit, unit, st.floats(0.0, 1.0))
def test_geodesic_interpolates(x, y, t):
    assume(x @ y >= -0.999)
    g = sphere.geodesic(x, y, t)
    d = sphere.distance(x, y)
    assert sphere.distance(x, g) == pytest.approx(t * d, abs=1e-9)
    assert sphere.distance(g, y) == pytest.approx((1 - t) * d, abs=1e-9)
    pts = sphere.geodesic(x, y, np.array([0.0, 1.0]))
    np.testing.assert_allclose(pts, np.stack((x, y)), atol=1e-12)


@SETTINGS
@given(vec3, vec3)
def test_cross_project_and_angle(a, b):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(sphere.cross(a, b), np.cross(a, b), atol=1e-15)
    x = a / np.linalg.norm(a)
    assert abs(sphere.project_tangent(x, b) @ x) < 1e-14
    ang = sphere.angle_between(a, b)
    assert 0.0 <= ang <= math.pi
    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    assert math.cos(ang) == pytest.approx(cos, abs=1e-12)


def test_to_unit_and_from_unit():
    c = np.array([1.0, 1.0, 1.0])
    p = np.array([[1.0, 1.0, 3.0], [4.0, 1.0, 1.0]])
    n = sphere.to_unit(p, c)
    np.testing.assert_allclose(n, [[0, 0, 1], [1, 0, 0]])
    np.testing.assert_allclose(sphere.from_unit(n, c, 2.0), [[1, 1, 3], [3, 1, 1]])
    with pytest.raises(ValueError, match="centre"):
        sphere.to_unit(c, c)
    with pytest.raises(ValueError, match="shape"):
        sphere.tangent_to_up_side(np.zeros(2), 0.0, 0.0)


# ---- golden values and edge behaviour (each test below kills a planted mutant) ---------------
SMALL_TO_MODERATE = np.concatenate((np.geomspace(1e-8, 1e-2, 25), [1e-4 * (1 - 1e-9), 0.3, 2.0]))


def test_exp_log_and_distance_are_exact_to_rounding_for_small_angles():
    """On the great circle x = e_z, y = (sin t, 0, cos t): log = (t, 0, 0), exp inverts it,
    distance = t, to full relative precision on both sides of the series switch at 1e-4
    (a wrong Taylor term, or arccos instead of atan2, is off by >= 1e-9 relative; ``abs=0``
    because pytest.approx's default absolute tolerance, 1e-12, would hide that)."""
    x = np.array([0.0, 0.0, 1.0])
    for t in SMALL_TO_MODERATE:
        y = np.array([math.sin(t), 0.0, math.cos(t)])
        v = sphere.log(x, y)
        assert v[0] == pytest.approx(t, rel=1e-14, abs=0) and abs(v[1]) + abs(v[2]) <= 1e-16 * t
        e = sphere.exp(x, np.array([t, 0.0, 0.0]))
        assert e[0] == pytest.approx(math.sin(t), rel=1e-14, abs=0)
        assert e[2] == pytest.approx(math.cos(t), rel=1e-15, abs=0) and e[1] == 0.0
        assert sphere.distance(x, y) == pytest.approx(t, rel=1e-14, abs=0)
        # Near the antipode the angle is still accurate to rounding of pi.
        assert sphere.distance(x, y * [1.0, 1.0, -1.0]) == pytest.approx(math.pi - t, abs=2e-15)


def test_clip_pitch_yaw_clips_to_the_nearest_yaw_bound():
    lo, hi = math.radians(-120.0), math.radians(120.0)
    pl = (-1.5, 0.0)
    for yaw, want in ((-2.2, lo), (-math.radians(170.0), lo), (2.2, hi), (0.4, 0.4),
                      (0.4 + 2 * math.pi, 0.4), (-2.2 - 2 * math.pi, lo), (2.2 + 4 * math.pi, hi)):
        assert sphere.clip_pitch_yaw(-0.5, yaw, pl, (lo, hi))[1] == pytest.approx(want)
    # The env's one-sided limits: just below 45 deg clips to 45, just above 135 to 135.
    env = (math.radians(45.0), math.radians(135.0))
    assert sphere.clip_pitch_yaw(-0.5, math.radians(40.0), pl, env)[1] == pytest.approx(env[0])
    assert sphere.clip_pitch_yaw(-0.5, math.radians(140.0), pl, env)[1] == pytest.approx(env[1])
    # A side step past the lower yaw limit stops at it (does not jump to the upper one).
    _, y = sphere.move_on_sphere(-0.5, lo + 0.01, 0.0, -0.1, pl, (lo, hi))
    assert y == pytest.approx(lo)


def test_moving_up_to_the_pole_keeps_yaw_and_the_way_back():
    """At the pole yaw is undefined; the move keeps the old one, so the local frame stays
    continuous and moving back down by the same arc returns to the start."""
    limits = ((-math.pi / 2, 0.0), (-math.pi, math.pi))
    for p0 in np.linspace(-1.5, -0.2, 6):
        for y0 in np.linspace(-3.0, 3.0, 13):
            p, y = sphere.move_on_sphere(float(p0), float(y0), math.pi / 2 + p0, 0.0, *limits)
            assert p == pytest.approx(-math.pi / 2, abs=1e-12) and y == pytest.approx(y0, abs=1e-12)
            pb, yb = sphere.move_on_sphere(p, y, -(math.pi / 2 + p0), 0.0, *limits)
            assert (pb, yb) == pytest.approx((p0, y0), abs=1e-9)
