"""Karcher (Fréchet) mean on the unit sphere by a Riemannian trust-region method (Eqs. 4-5).

The DAVS centroid ``O0`` is the minimiser of the Fréchet variance of the projected SOI
polygon's vertices (Eq. 4). We minimise

    F(p) = 1/2 * sum_i d(p, x_i)^2,       p on the unit sphere S²,

which is half the paper's Ψ and has the same minimiser. The paper (Eq. 5) solves this with a
Riemannian trust-region method; so do we:

* gradient ``grad F(p) = -sum_i log_p(x_i)``;
* exact Riemannian Hessian: for one point at distance t in direction u (unit tangent),
  ``Hess 1/2 d² [xi] = (xi . u) u + t cot(t) (xi - (xi . u) u)``; summed over the points;
* the trust-region subproblem (Eq. 5) lives in the 2-D tangent plane ``T_p S²``, so it is
  solved *exactly* (Moré-Sorensen on a closed-form 2x2 eigendecomposition, including the hard
  case) instead of by truncated CG;
* retraction: the exponential map; standard radius update and a regularised acceptance ratio
  (as in Absil, Baker & Gallivan 2007 and pymanopt's ``TrustRegions``).

Why hand-written: :func:`karcher_mean` runs on every environment step (inside
``build_davs``), so it must take well under a millisecond; a general-purpose solver such as
pymanopt (used only in the tests, as an oracle, and in the benchmark) costs milliseconds of
Python overhead per solve. Everything here works on small arrays (a few dozen points) with
numpy, and on single 3-vectors with plain Python floats, where numpy's per-call overhead
would dominate.

This module imports numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from davs.geometry import sphere

__all__ = ["KarcherResult", "karcher_mean", "frechet_gradient"]

# Below this angle (rad) ratios such as t / sin(t) use their Taylor series.
_SMALL_ANGLE = 1e-4
# Acceptance-ratio regularisation (pymanopt's ``rho_regularization``): near the optimum the
# actual and predicted decreases are both at rounding level, and the plain ratio is noise.
_RHO_REGULARIZATION = 1e3


@dataclass(frozen=True)
class KarcherResult:
    """Result of :func:`karcher_mean`.

    Attributes:
        point: ``(3,)`` unit vector, the Karcher mean (read-only array).
        iterations: number of trust-region iterations performed (accepted or not).
        grad_norm: ``|sum_i log_point(x_i)|`` (rad) at ``point``, the Riemannian gradient
            norm of ``F``.
        converged: whether ``grad_norm <= grad_tol`` was reached.
    """

    point: np.ndarray
    iterations: int
    grad_norm: float
    converged: bool


def _tangent_basis(p: tuple[float, float, float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Deterministic orthonormal basis ``(e1, e2)`` of ``T_p S²`` with ``e1 x e2 = p``."""
    px, py, pz = p
    ax, ay, az = abs(px), abs(py), abs(pz)
    # e1 = p x (world axis least aligned with p), so it is never tiny.
    if ax <= ay and ax <= az:  # axis x: p x ex = (0, pz, -py)
        e1 = (0.0, pz, -py)
    elif ay <= az:  # axis y: p x ey = (-pz, 0, px)
        e1 = (-pz, 0.0, px)
    else:  # axis z: p x ez = (py, -px, 0)
        e1 = (py, -px, 0.0)
    n = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e1 = (e1[0] / n, e1[1] / n, e1[2] / n)
    e2 = (
        py * e1[2] - pz * e1[1],
        pz * e1[0] - px * e1[2],
        px * e1[1] - py * e1[0],
    )
    return e1, e2


def _frame(p: tuple[float, float, float]) -> np.ndarray:
    """``(3, 3)`` matrix with columns ``p, e1, e2`` (the point and its tangent basis)."""
    e1, e2 = _tangent_basis(p)
    return np.array(((p[0], e1[0], e2[0]), (p[1], e1[1], e2[1]), (p[2], e1[2], e2[2])), dtype=float)


def _evaluate(
    points: np.ndarray, frame: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cost, distances, logs in the tangent basis and cosines at the frame's point.

    Working in the basis ``(p, e1, e2)`` gives ``log_p(x_i)`` directly as 2-vectors: the
    tangent part of ``x_i`` is ``b_i = (x_i . e1, x_i . e2)`` with ``|b_i| = sin t_i``, so
    ``log_p(x_i) = (t_i / sin t_i) b_i``. This costs one (N, 3) x (3, 3) product, and ``b_i``
    has no cancellation even when ``x_i`` is close to ``p``.

    Returns:
        ``(F, t, logs, ratio, cos_t)`` with ``t`` ``(N,)``, ``logs`` ``(N, 2)``, ``ratio``
        ``(N,)`` = t / sin t, ``cos_t`` ``(N,)``.
    """
    a = points @ frame
    c = a[:, 0]
    b = a[:, 1:]
    s = np.hypot(b[:, 0], b[:, 1])
    t = np.arctan2(s, c)
    if t.min() < _SMALL_ANGLE:
        small = t < _SMALL_ANGLE
        t2 = t * t
        ratio = np.where(small, 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0, t / np.where(small, 1.0, s))
    else:
        ratio = t / s
    logs = b * ratio[:, None]
    return 0.5 * float(t @ t), t, logs, ratio, c


def frechet_gradient(points: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Riemannian gradient ``-sum_i log_p(x_i)`` ``(3,)`` of ``F`` at unit ``p`` ``(3,)``.

    Args:
        points: ``(N, 3)`` unit vectors (unit sphere).
        p: ``(3,)`` unit vector.

    Returns:
        ``(3,)`` tangent vector at ``p`` (world frame).
    """
    p = np.asarray(p, dtype=float)
    frame = _frame((float(p[0]), float(p[1]), float(p[2])))
    _, _, logs, _, _ = _evaluate(np.asarray(points, dtype=float), frame)
    return -(frame[:, 1:] @ logs.sum(axis=0))


def _eig2(h11: float, h12: float, h22: float) -> tuple[float, float, tuple, tuple]:
    """Eigen-decomposition of a symmetric 2x2 matrix: ``mu1 <= mu2`` and unit eigenvectors."""
    mean = 0.5 * (h11 + h22)
    half = 0.5 * (h11 - h22)
    rad = math.hypot(half, h12)
    mu1, mu2 = mean - rad, mean + rad
    if rad == 0.0:
        return mu1, mu2, (1.0, 0.0), (0.0, 1.0)
    # Eigenvector of mu2 from the angle of the (half, h12) pair: stable for all signs.
    phi = 0.5 * math.atan2(h12, half)
    q2 = (math.cos(phi), math.sin(phi))
    q1 = (-q2[1], q2[0])
    return mu1, mu2, q1, q2


def _solve_subproblem(
    g: tuple[float, float], h: tuple[float, float, float], radius: float
) -> tuple[float, float]:
    """Exact minimiser of ``g.eta + 1/2 eta^T H eta`` subject to ``|eta| <= radius`` (2-D).

    Moré-Sorensen: ``(H + lam I) eta = -g`` with ``lam >= max(0, -mu1)``, ``H + lam I``
    positive semi-definite and ``lam (radius - |eta|) = 0``, solved on the eigenbasis of H
    (Eq. 5's subproblem), including the "hard case" (g orthogonal to the lowest eigenvector).

    Args:
        g: gradient components in an orthonormal basis of the tangent plane.
        h: ``(h11, h12, h22)``, the symmetric Hessian in that basis.
        radius: trust-region radius > 0.

    Returns:
        ``(eta1, eta2)`` in the same basis.
    """
    mu1, mu2, q1, q2 = _eig2(*h)
    gnorm = math.hypot(g[0], g[1])
    if mu1 == mu2 and gnorm > 0.0:
        # H = mu I: any basis is an eigenbasis; align q1 with g so that g2 = 0.
        q1 = (g[0] / gnorm, g[1] / gnorm)
        q2 = (-q1[1], q1[0])
    g1 = g[0] * q1[0] + g[1] * q1[1]
    g2 = g[0] * q2[0] + g[1] * q2[1]

    def back(a1: float, a2: float) -> tuple[float, float]:
        return a1 * q1[0] + a2 * q2[0], a1 * q1[1] + a2 * q2[1]

    if mu1 > 0.0:
        a1, a2 = -g1 / mu1, -g2 / mu2
        if math.hypot(a1, a2) <= radius:  # interior Newton step
            return back(a1, a2)
    lam_low = max(0.0, -mu1)
    scale_h = max(abs(mu1), abs(mu2))
    g1_zero = abs(g1) <= 1e-13 * (gnorm + scale_h * radius)
    if g1_zero and mu1 <= 0.0:
        # g has (numerically) no component on the lowest eigenvector: lam = -mu1 if the
        # resulting step fits (the hard case), else the boundary step along q2 in closed form.
        d2 = mu2 + lam_low
        a2 = -g2 / d2 if d2 > 0.0 else 0.0
        if abs(a2) <= radius:
            return back(math.sqrt(max(radius * radius - a2 * a2, 0.0)), a2)
        return back(0.0, -math.copysign(radius, g2))
    # Boundary solution: Newton on 1/|eta(lam)| - 1/radius, which is nearly linear in lam,
    # started left of the root (|eta(lam)| > radius there).
    lam = 0.0 if mu1 > 0.0 else lam_low + 0.5 * abs(g1) / radius
    # |eta(lam)| >= |g| / (mu2 + lam), so the root is at least |g| / radius - mu2.
    lam = max(lam, gnorm / radius - mu2)
    a1, a2 = -g1 / (mu1 + lam), -g2 / (mu2 + lam)
    for _ in range(60):
        d1, d2 = mu1 + lam, mu2 + lam
        if d1 <= 0.0 or d2 <= 0.0:
            break
        a1, a2 = -g1 / d1, -g2 / d2
        norm = math.hypot(a1, a2)
        # d|eta|/dlam = -(a1^2/d1 + a2^2/d2)/|eta|, so d(1/|eta|)/dlam = (...)/|eta|^3;
        # written with a_i/|eta| so that nothing overflows.
        b1, b2 = a1 / norm, a2 / norm
        slope = (b1 * b1 / d1 + b2 * b2 / d2) / norm
        lam_new = lam - (1.0 / norm - 1.0 / radius) / slope
        if lam_new <= lam_low:  # safeguard (cannot happen in exact arithmetic)
            lam_new = 0.5 * (lam + lam_low)
        if abs(lam_new - lam) <= 1e-15 * max(1.0, abs(lam)):
            d1, d2 = mu1 + lam_new, mu2 + lam_new
            if d1 > 0.0 and d2 > 0.0:
                a1, a2 = -g1 / d1, -g2 / d2
            break
        lam = lam_new
    norm = math.hypot(a1, a2)
    if norm > 0.0:
        a1, a2 = a1 * radius / norm, a2 * radius / norm  # land exactly on the boundary
    return back(a1, a2)


def _validate_points(points: np.ndarray) -> np.ndarray:
    x = np.asarray(points, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 1:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("points contain NaN or infinite values")
    n = np.sqrt(np.einsum("ij,ij->i", x, x))
    if np.any(np.abs(n - 1.0) > 1e-6):
        raise ValueError("points must be unit vectors (|x| = 1 within 1e-6)")
    return x / n[:, None]


def karcher_mean(
    points: np.ndarray,
    initial: np.ndarray | None = None,
    *,
    grad_tol: float = 1e-12,
    max_iterations: int = 50,
    initial_radius: float = math.pi / 8,
    max_radius: float = math.pi / 2,
    validate: bool = True,
) -> KarcherResult:
    """Karcher mean of unit vectors by a Riemannian trust-region method (Eqs. 4-5).

    Args:
        points: ``(N, 3)`` unit vectors (world frame, unit sphere), ``N >= 1``. The mean is
            unique when they lie in an open ball of radius pi/2 (e.g. within 80 deg of their
            mean direction, as ``build_davs`` guarantees).
        initial: optional ``(3,)`` starting point on the unit sphere; default the normalised
            extrinsic mean ``sum x_i / |sum x_i|`` (typically within 1e-3 rad of the answer,
            so Newton steps converge in 2-4 iterations).
        grad_tol: stop when ``|grad F| = |sum_i log_p(x_i)| <= grad_tol`` (rad).
        max_iterations: maximum number of trust-region iterations.
        initial_radius: initial trust-region radius (rad).
        max_radius: largest trust-region radius (rad).
        validate: check shapes, finiteness and unit norms (``build_davs`` passes False for
            points it has just normalised itself).

    Returns:
        A :class:`KarcherResult`.

    Raises:
        ValueError: bad shapes, NaN/inf, non-unit points, bad options, or (without
            ``initial``) points whose extrinsic mean vanishes (e.g. antipodal pairs), where
            the Karcher mean is ill-posed.
    """
    if validate:
        x = _validate_points(points)
        if not (grad_tol > 0.0 and math.isfinite(grad_tol)):
            raise ValueError(f"grad_tol must be positive and finite, got {grad_tol}")
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
        if not (0.0 < initial_radius <= max_radius <= math.pi):
            raise ValueError("need 0 < initial_radius <= max_radius <= pi")
    else:
        x = points
    if initial is None:
        p = sphere.extrinsic_mean(x)
        if p is None:
            raise ValueError(
                "the points' extrinsic mean vanishes (they surround the origin, e.g. a ring "
                "on a great circle); their Karcher mean is ill-posed"
            )
    else:
        p = np.asarray(initial, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"initial must be a finite (3,) vector, got {p!r}")
        npn = math.sqrt(float(p @ p))
        if abs(npn - 1.0) > 1e-6:
            raise ValueError("initial must be a unit vector")
        p = p / npn

    radius = initial_radius
    pt = (float(p[0]), float(p[1]), float(p[2]))
    frame = _frame(pt)
    f, t, logs, ratio, c = _evaluate(x, frame)
    iterations = 0
    eps_f = _RHO_REGULARIZATION * float(np.finfo(float).eps)
    new_point = True
    while True:
        if new_point:
            gs = logs.sum(axis=0)
            g = (-float(gs[0]), -float(gs[1]))  # grad F in the basis (e1, e2)
            grad_norm = math.hypot(*g)
            if grad_norm <= grad_tol or iterations >= max_iterations:
                break
            # Riemannian Hessian in the basis: sum_i [k_i I + (1 - k_i) u_i u_i^T] with
            # k_i = t cot t = ratio * cos t and u_i = log_i / t_i; written with the logs
            # themselves: (1 - k_i) / t_i^2 (l_i l_i^T), series 1/3 + t^2/45 near t = 0.
            k = ratio * c
            if t.min() < 1e-3:
                t2 = t * t
                small = t < 1e-3
                q = np.where(small, 1.0 / 3.0 + t2 / 45.0, (1.0 - k) / np.where(small, 1.0, t2))
            else:
                q = (1.0 - k) / (t * t)
            hm = (logs * q[:, None]).T @ logs
            ksum = float(k.sum())
            h11, h12, h22 = ksum + float(hm[0, 0]), float(hm[0, 1]), ksum + float(hm[1, 1])
        iterations += 1
        e_a, e_b = _solve_subproblem(g, (h11, h12, h22), radius)
        pred = -(
            g[0] * e_a
            + g[1] * e_b
            + 0.5 * (h11 * e_a * e_a + 2.0 * h12 * e_a * e_b + h22 * e_b * e_b)
        )
        eta_norm = math.hypot(e_a, e_b)
        # Retraction: the exponential map, exp_p(v) = cos|v| p + sin|v| v/|v|, in floats.
        cn = math.cos(eta_norm)
        sc = math.sin(eta_norm) / eta_norm if eta_norm > 0.0 else 1.0
        ca, cb = sc * e_a, sc * e_b
        cand = [cn * frame[i, 0] + ca * frame[i, 1] + cb * frame[i, 2] for i in range(3)]
        nc = math.sqrt(cand[0] * cand[0] + cand[1] * cand[1] + cand[2] * cand[2])
        cand_pt = (cand[0] / nc, cand[1] / nc, cand[2] / nc)
        cand_frame = _frame(cand_pt)
        ev = _evaluate(x, cand_frame)
        f_new = ev[0]
        reg = eps_f * max(1.0, abs(f))
        rho = (f - f_new + reg) / (pred + reg)
        if rho < 0.25:
            radius *= 0.25
        elif rho > 0.75 and eta_norm >= 0.99 * radius:
            radius = min(2.0 * radius, max_radius)
        if rho > 0.1:
            pt, frame = cand_pt, cand_frame
            f, t, logs, ratio, c = ev
            new_point = True
        else:
            new_point = False
            if iterations >= max_iterations or radius < 1e-300:
                break
    p = np.array(pt)
    point = p.copy()
    point.flags.writeable = False
    return KarcherResult(
        point=point,
        iterations=iterations,
        grad_norm=grad_norm,
        converged=grad_norm <= grad_tol,
    )
