"""Tests of davs.geometry.karcher: the Riemannian trust-region Karcher mean (Eqs. 4-5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from davs.geometry import sphere
from davs.geometry.karcher import (
    KarcherResult,
    _solve_subproblem,
    frechet_gradient,
    karcher_mean,
)

SETTINGS = settings(max_examples=40, deadline=None)


@st.composite
def clusters(draw, max_angle: float = math.radians(75.0)):
    """(N, 3) unit vectors within ``max_angle`` of a random axis."""
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(1, 40))
    spread = draw(st.floats(0.01, 1.0)) * max_angle
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    e1 = sphere._perpendicular(axis)
    e2 = np.cross(axis, e1)
    ang = spread * np.sqrt(rng.uniform(0.0, 1.0, n))
    az = rng.uniform(0.0, 2 * math.pi, n)
    dirs = np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2
    return sphere.exp(np.broadcast_to(axis, (n, 3)), ang[:, None] * dirs)


@SETTINGS
@given(clusters())
def test_gradient_vanishes_at_the_mean(points):
    res = karcher_mean(points)
    assert res.converged
    # Checked with sphere.log, independently of the solver's own arithmetic.
    g = sphere.log(res.point, points).sum(axis=0)
    assert np.linalg.norm(g) < 1e-8
    assert res.grad_norm < 1e-8
    assert abs(np.linalg.norm(res.point) - 1.0) < 1e-14
    np.testing.assert_allclose(frechet_gradient(points, res.point), -g, atol=1e-12)


@settings(max_examples=12, deadline=None)
@given(clusters(max_angle=math.radians(70.0)))
def test_agrees_with_pymanopt(points):
    pytest.importorskip("pymanopt")
    from davs.bench.davs_bench import pymanopt_karcher

    # pymanopt's arccos-based cost has a singular gradient at p == x_i; keep off it.
    ours = karcher_mean(points).point
    assume(np.min(sphere.distance(ours, points)) >= 1e-6)
    theirs, _ = pymanopt_karcher(points)
    assert sphere.distance(ours, theirs) < 1e-8


def test_pymanopt_oracle_written_out():
    """The oracle as the issue specifies it, with its own cost/gradient/Hessian."""
    pymanopt = pytest.importorskip("pymanopt")
    from pymanopt.manifolds import Sphere
    from pymanopt.optimizers import TrustRegions

    rng = np.random.default_rng(3)
    x = rng.normal(size=(25, 3)) * 0.4 + np.array([0.2, -0.1, 1.0])
    x /= np.linalg.norm(x, axis=1)[:, None]
    manifold = Sphere(3)

    @pymanopt.function.numpy(manifold)
    def cost(p):
        return float(np.sum(np.arccos(np.clip(x @ p, -1, 1)) ** 2))

    @pymanopt.function.numpy(manifold)
    def egrad(p):
        c = np.clip(x @ p, -1, 1)
        return x.T @ (-2.0 * np.arccos(c) / np.sqrt(1 - c * c))

    @pymanopt.function.numpy(manifold)
    def ehess(p, xi):
        c = np.clip(x @ p, -1, 1)
        s2 = 1 - c * c
        h2 = 2.0 / s2 - 2.0 * np.arccos(c) * c / s2**1.5
        return x.T @ (h2 * (x @ xi))

    problem = pymanopt.Problem(manifold, cost, euclidean_gradient=egrad, euclidean_hessian=ehess)
    opt = TrustRegions(min_gradient_norm=1e-12, verbosity=0)
    x0 = x.sum(axis=0) / np.linalg.norm(x.sum(axis=0))
    theirs = opt.run(problem, initial_point=x0).point
    assert sphere.distance(karcher_mean(x).point, theirs) < 1e-8


def test_symmetric_sets():
    pole = np.array([0.0, 0.0, 1.0])
    # A horizontal ring symmetric about the z axis: the mean is the pole.
    az = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    el = math.radians(40.0)
    ring = np.stack((np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full(12, np.sin(el))), 1)
    res = karcher_mean(ring)
    assert sphere.distance(res.point, pole) < 1e-12
    # One point: itself; two points: the geodesic midpoint.
    a = np.array([1.0, 0.0, 0.0])
    b = np.array([0.0, 1.0, 0.0])
    assert sphere.distance(karcher_mean(a[None]).point, a) < 1e-14
    mid = sphere.geodesic(a, b, 0.5)
    assert sphere.distance(karcher_mean(np.stack((a, b))).point, mid) < 1e-12


@settings(max_examples=20, deadline=None)
@given(clusters(max_angle=math.radians(60.0)), st.floats(0.3, 1.4))
def test_converges_from_a_far_initial_point(points, offset):
    """Far starts exercise the trust-region boundary steps and radius updates."""
    ref = karcher_mean(points).point
    far = sphere.exp(ref, offset * sphere._perpendicular(ref))
    res = karcher_mean(points, initial=far)
    assert res.converged
    assert sphere.distance(res.point, ref) < 1e-8


def test_result_is_frozen_and_read_only():
    res = karcher_mean(np.eye(3))
    assert isinstance(res, KarcherResult)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.iterations = 3  # type: ignore[misc]
    with pytest.raises(ValueError):
        res.point[0] = 1.0


def test_max_iterations_reports_not_converged():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(10, 3)) + np.array([0, 0, 3.0])
    x /= np.linalg.norm(x, axis=1)[:, None]
    far = np.array([1.0, 0.0, 0.0])
    res = karcher_mean(x, initial=far, max_iterations=1)
    assert res.iterations == 1 and not res.converged and math.isfinite(res.grad_norm)


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (np.zeros((3, 2)), "shape"),
        (np.zeros((0, 3)), "shape"),
        (np.array([[np.nan, 0.0, 1.0]]), "NaN"),
        (np.array([[0.0, 0.0, 2.0]]), "unit"),
        (np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), "ill-posed"),
    ],
)
def test_bad_input_raises(points, match):
    with pytest.raises(ValueError, match=match):
        karcher_mean(points)


def test_bad_options_raise():
    x = np.eye(3)
    with pytest.raises(ValueError, match="grad_tol"):
        karcher_mean(x, grad_tol=0.0)
    with pytest.raises(ValueError, match="max_iterations"):
        karcher_mean(x, max_iterations=0)
    with pytest.raises(ValueError, match="initial"):
        karcher_mean(x, initial=np.array([1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="initial"):
        karcher_mean(x, initial=np.array([np.nan, 0.0, 1.0]))


fl = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(fl, fl, fl, fl, fl, st.floats(0.01, 2.0))
def test_subproblem_satisfies_kkt(g0, g1, h11, h12, h22, radius):
    """Exact trust-region step: (H + lam I) eta = -g, H + lam I >= 0, lam (Delta - |eta|) = 0."""
    g = np.array([g0, g1])
    h = np.array([[h11, h12], [h12, h22]])
    eta = np.array(_solve_subproblem((g0, g1), (h11, h12, h22), radius))
    assert np.all(np.isfinite(eta))
    assert np.linalg.norm(eta) <= radius * (1 + 1e-9)

    def model(e):
        return g @ e + 0.5 * e @ h @ e

    # No point of the disc (on a fine polar grid) does better than eta.
    r = np.linspace(0, radius, 40)[:, None]
    a = np.linspace(0, 2 * math.pi, 181)[None, :]
    grid = np.stack((r * np.cos(a), r * np.sin(a)), axis=-1).reshape(-1, 2)
    vals = np.einsum("ij,j->i", grid, g) + 0.5 * np.einsum("ij,jk,ik->i", grid, h, grid)
    scale = 1.0 + np.abs(g).sum() * radius + np.abs(h).sum() * radius**2
    assert model(eta) <= vals.min() + 1e-9 * scale


def _elongated_cluster() -> np.ndarray:
    """20 points about +z, spread 0.8 rad along x and 0.1 rad along y (an anisotropic
    Hessian, so swapping its diagonal terms matters)."""
    rng = np.random.default_rng(5)
    ax, ay = rng.uniform(-0.8, 0.8, 20), rng.uniform(-0.1, 0.1, 20)
    tangents = np.stack((ax, ay, np.zeros(20)), axis=1)
    return sphere.exp(np.broadcast_to([0.0, 0.0, 1.0], (20, 3)), tangents)


@pytest.mark.parametrize("eps", [1e-2, 1e-3])
@pytest.mark.parametrize("ang", [0.0, 0.7, 1.6])
def test_one_step_near_the_mean_converges_quadratically(eps, ang):
    """With the exact Riemannian Hessian one trust-region (Newton) step from eps away lands
    within O(eps^2) of the mean; a wrong Hessian only gives O(eps)."""
    points = _elongated_cluster()
    ref = karcher_mean(points).point
    e1 = sphere._perpendicular(ref)
    e2 = np.cross(ref, e1)
    start = sphere.exp(ref, eps * (math.cos(ang) * e1 + math.sin(ang) * e2))
    res = karcher_mean(points, initial=start, max_iterations=1)
    assert res.iterations == 1
    assert sphere.distance(res.point, ref) < 1e-2 * eps**2


@pytest.mark.parametrize("k", [1, 3, 5, 8])
def test_no_step_is_longer_than_max_radius(k):
    points = _elongated_cluster()
    ref = karcher_mean(points).point
    far = sphere.exp(ref, 1.0 * sphere._perpendicular(ref))
    res = karcher_mean(points, initial=far, initial_radius=0.05, max_radius=0.05, max_iterations=k)
    assert res.iterations == k
    assert sphere.distance(res.point, far) <= k * 0.05 * (1 + 1e-9)


def test_frechet_gradient_golden_and_finite_differences():
    # F(p) = 1/2 sum d(p, x_i)^2 with x = (e_x, e_y) at p = e_x: grad = -log_p(e_y) = -pi/2 e_y.
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(frechet_gradient(np.stack((ex, ey)), ex), [0, -math.pi / 2, 0],
                               atol=1e-15)
    # Away from the mean: <grad F, u> is the directional derivative of F along exp_p(s u).
    points = _elongated_cluster()
    p = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    g = frechet_gradient(points, p)
    assert abs(g @ p) < 1e-14 and np.linalg.norm(g) > 1.0

    def cost(q):
        return 0.5 * float(np.sum(sphere.distance(q, points) ** 2))

    h = 1e-6
    e1 = sphere._perpendicular(p)
    for u in (e1, np.cross(p, e1)):
        fd = (cost(sphere.exp(p, h * u)) - cost(sphere.exp(p, -h * u))) / (2 * h)
        assert fd == pytest.approx(g @ u, abs=1e-7)
