"""The Dynamic Active Vision Space (DAVS): Algorithm 2 of the paper, Eqs. (2)-(5).

All points are in the world frame. The camera lives on S²(r), the sphere of radius ``r`` about
the focus ``V0`` (``center``); see :mod:`davs.geometry.sphere` for the pitch/yaw convention.
Internally everything is computed on the unit sphere (unit directions from V0) and scaled back.

Construction (:func:`build_davs`)
---------------------------------
1. **SOI projection** (Eqs. 2-3). Each SOI point ``X_i`` is ray-traced from V0 out onto S²(r):
   ``X'_i = V0 + r (X_i - V0) / |X_i - V0|``, the camera position whose line of sight to V0
   passes through ``X_i``. The paper's two antipodal projections (via the middle sphere of
   radius r*, Eq. 2, then Eq. 3) cancel when composed; this central projection is what remains.
   It is well posed only when V0 lies well below the rim (inside the bag), so all projected
   directions must lie within ``max_spread_deg`` (80 deg) of their mean direction.
2. **SOI polygon X*** (Eq. 2's "convex hull"). The projected directions are mapped by the
   gnomonic projection about their mean direction ``m`` (which maps great circles to straight
   lines, so the planar hull *is* the spherical hull) and their 2-D hull is taken by a
   hand-written monotone chain. Vertices are ordered counter-clockwise seen from outside the
   sphere (about ``m``). A camera direction lies in M' iff it lies in the cone from V0 spanned by
   the hull of the SOI (tested).
3. **Boundary ∂M'**: the geodesic arcs between consecutive vertices, sampled so that no two
   consecutive samples are more than ``boundary_spacing_rad`` apart (the paper's "discrete set of
   path points"). The loop is closed implicitly: the last sample connects back to the first.
4. **Centroid O0** (Eqs. 4-5): the Karcher mean of the polygon's vertices by the hand-written
   Riemannian trust-region method of :mod:`davs.geometry.karcher`. It lies inside the polygon.
5. **P1, P2**: the great circle G through O0, perpendicular at O0 to the geodesic from the
   camera P0 to O0, meets ∂M' in two points. The paper only asks for perpendicularity; passing
   through O0 is our reading. G is the set ``{x : x . t = 0}`` where ``t`` is the unit direction
   of travel at O0 of the geodesic from P0 (``t = cos(d) e0 - sin(d) p0`` with ``e0`` the unit
   direction of ``v0`` and ``d = dist(P0, O0)``; computed this way, not as ``-log_O0(P0)``, so it
   stays consistent with ``v0`` even for antipodal P0). Each of P1, P2 is found by clipping the
   ray along G from O0 against the polygon's edge half-spaces (exact, no sign bookkeeping).
   Labels: P1 is on the left of v0 seen from outside the sphere, ``n_P0 . (v0 x v1) > 0`` with
   ``n_P0`` the outward unit normal at P0, so labels never swap between steps. Equivalently P1
   is at positive angle along G from O0 towards ``b = O0 x t``.
6. **DAVS M**: the geodesic triangle P0, P1, P2 (:meth:`Davs.contains`).
7. **Tangent sector at P0**: ``v0 = log_P0(O0)``, ``v1 = log_P0(P1)``, ``v2 = log_P0(P2)``
   (tangent vectors on S²(r), world frame, their norms are arc lengths in world units);
   ``theta1 = angle(v1, v0)``, ``theta2 = angle(v2, v0)``, both in ``(0, pi)`` with
   ``theta1 + theta2 < pi`` (the angle of the spherical triangle at P0; ``= pi`` only in the
   at-centroid limit below). Measured from v2
   towards v1 (counter-clockwise about ``n_P0``), v0 is at angle ``theta2`` and v1 at
   ``theta2 + theta1``; for ``omega`` in [0, 1] the allowed directions are the angles
   ``[theta2 (1 - omega), theta2 + theta1 omega]``. :meth:`Davs.direction` maps a policy
   output ``u`` in [-1, 1] piecewise linearly onto that range (``u = -1`` and ``u = 1`` are its
   ends, ``u = 0`` is always v0). :func:`step_camera` moves the camera along the geodesic in
   such a direction and keeps it on the upper hemisphere and within its pitch/yaw limits.

Edge cases (decided; each is tested and none returns NaN)
---------------------------------------------------------
* **Fewer than 3 SOI points, NaN/inf input, wrong shapes, non-positive radius, a SOI point or
  the camera at V0**: ``ValueError``.
* **Collinear or degenerate ring** (the hull has fewer than 3 vertices, or its isoperimetric
  ratio ``4 pi A / L^2`` in the gnomonic plane is below ``min_roundness``, default 1e-4):
  ``ValueError``.
* **V0 inside (or level with) the ring**: the projected directions surround V0, spreading
  around a great circle, and the Karcher mean is ill-posed: ``ValueError`` because they are not
  all within ``max_spread_deg`` of their mean (or their mean vanishes).
* **Camera inside M'**: nothing changes - the construction above is well defined for any
  P0 != O0 and is continuous across ∂M', so the policy's action map does not jump when the
  camera enters the region. ``Davs.inside`` flags it.
* **Camera at O0** (within ``centroid_tol_rad``): v0 would be 0 and its direction undefined.
  ``v0`` is stored as the zero vector, ``Davs.at_centroid`` is True, and the DAVS is the limit
  of a camera approaching O0 from behind the reference direction ``e0 = up`` (the local
  increasing-elevation tangent of :func:`davs.geometry.sphere.tangent_frame` at P0): G is the
  great circle through O0 perpendicular to ``up``, ``theta1 = theta2 = pi/2``, and
  :meth:`Davs.direction` rotates ``up`` (so ``omega = 1`` spans the half-plane of directions
  from v2 through ``up`` to v1). M degenerates to the arc P1-P2 through P0; :meth:`contains`
  then tests membership of that arc.
* **Ring below V0** (V0 above the opening): not an error - the projection is well posed - but
  M' then lies below V0's horizon, where :func:`step_camera` cannot take the camera.
* **P0 antipodal to O0**: impossible on the upper hemisphere with a well-posed ring, but
  defined: ``v0`` is :func:`davs.geometry.sphere.log`'s deterministic perpendicular of length
  pi (scaled by r) and G is built from it as above.

Why hand-written: ``build_davs`` runs on every environment step, so it must stay a small part
of a step (target: median <= 0.5 ms for 36 SOI points). scipy's ConvexHull and numpy's generic
``cross`` on 3-vectors cost more than the arithmetic here, so small-array work is written out
(3-vectors as Python floats, (N, 3) arrays with a handful of vectorised numpy calls). This
module imports numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from davs.geometry import sphere
from davs.geometry.karcher import KarcherResult, karcher_mean

__all__ = [
    "Davs",
    "build_davs",
    "step_camera",
]

_Vec = tuple[float, float, float]


# --------------------------------------------------------------------------------------------
# Small 3-vector helpers on Python floats (numpy calls on a single 3-vector cost ~1 us each).
# --------------------------------------------------------------------------------------------
def _v(a: np.ndarray) -> _Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


def _dot3(a: _Vec, b: _Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross3(a: _Vec, b: _Vec) -> _Vec:
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def _scale3(a: _Vec, s: float) -> _Vec:
    return (a[0] * s, a[1] * s, a[2] * s)


def _comb3(a: _Vec, sa: float, b: _Vec, sb: float) -> _Vec:
    return (sa * a[0] + sb * b[0], sa * a[1] + sb * b[1], sa * a[2] + sb * b[2])


def _norm3(a: _Vec) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _unit3(a: _Vec) -> _Vec:
    n = _norm3(a)
    return (a[0] / n, a[1] / n, a[2] / n)


def _angle3(a: _Vec, b: _Vec) -> float:
    """Angle between two 3-vectors, ``atan2(|a x b|, a . b)`` (0 if either is zero)."""
    return math.atan2(_norm3(_cross3(a, b)), _dot3(a, b))


def _log3(x: _Vec, y: _Vec) -> _Vec:
    """``sphere.log`` for one pair of unit vectors, in floats (same conventions)."""
    c = _dot3(x, y)
    d = (y[0] - x[0], y[1] - x[1], y[2] - x[2])
    k = _dot3(x, d)
    w = (d[0] - k * x[0], d[1] - k * x[1], d[2] - k * x[2])
    s = _norm3(w)
    theta = math.atan2(s, c)
    if math.pi - theta < 1e-9:  # antipodal: sphere.log's deterministic perpendicular
        return _v(math.pi * sphere._perpendicular(np.array(x)))
    if theta < 1e-4:
        t2 = theta * theta
        ratio = 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0
    else:
        ratio = theta / s
    return _scale3(w, ratio)


# --------------------------------------------------------------------------------------------
# Stages of Algorithm 2 (separate functions so the benchmark can time each one).
# --------------------------------------------------------------------------------------------
def _validate_inputs(
    soi_world: np.ndarray, camera_world: np.ndarray, center: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    soi = np.asarray(soi_world, dtype=float)
    cam = np.asarray(camera_world, dtype=float)
    ctr = np.asarray(center, dtype=float)
    if soi.ndim != 2 or soi.shape[1] != 3:
        raise ValueError(f"soi_world must have shape (N, 3), got {soi.shape}")
    if soi.shape[0] < 3:
        raise ValueError(f"need at least 3 SOI points to form a ring, got {soi.shape[0]}")
    if cam.shape != (3,):
        raise ValueError(f"camera_world must have shape (3,), got {cam.shape}")
    if ctr.shape != (3,):
        raise ValueError(f"center must have shape (3,), got {ctr.shape}")
    r = float(radius)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"radius must be positive and finite, got {radius}")
    if not (np.isfinite(soi).all() and np.isfinite(cam).all() and np.isfinite(ctr).all()):
        raise ValueError("soi_world, camera_world and center must be finite (no NaN/inf)")
    return soi, cam, ctr, r


def _project_soi(soi: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Eqs. 2-3: unit directions ``(N, 3)`` from V0 to the SOI points (central projection)."""
    d = soi - center
    n = np.sqrt(np.einsum("ij,ij->i", d, d))
    if n.min() <= 1e-12 * max(1.0, float(n.max())):
        raise ValueError("a SOI point coincides with the sphere centre V0; cannot project it")
    return d / n[:, None]


def _mean_frame(dirs: np.ndarray, max_spread_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean direction frame ``(3, 3)`` = columns ``(m, e1, e2)`` and coordinates ``(N, 3)``.

    Raises if the directions are not all within ``max_spread_deg`` of their mean (V0 inside or
    level with the ring: Eq. 3's projection is then ill-posed).
    """
    mean = sphere.extrinsic_mean(dirs)
    if mean is None:
        raise ValueError(
            "the projected SOI directions have no mean direction: V0 is inside the ring; "
            "the focus point must lie well below the rim"
        )
    m = (float(mean[0]), float(mean[1]), float(mean[2]))
    e1 = _unit3(_cross3(m, _least_aligned_axis(m)))
    e2 = _cross3(m, e1)
    frame = np.array(((m[0], e1[0], e2[0]), (m[1], e1[1], e2[1]), (m[2], e1[2], e2[2])))
    coords = dirs @ frame
    cos_min = float(coords[:, 0].min())
    if cos_min < math.cos(math.radians(max_spread_deg)):
        worst = math.degrees(math.acos(max(-1.0, min(1.0, cos_min))))
        raise ValueError(
            f"projected SOI directions are not all within {max_spread_deg:g} deg of their mean "
            f"(worst {worst:.1f} deg): V0 must lie well below the rim, inside the ring"
        )
    return frame, coords


def _least_aligned_axis(m: _Vec) -> _Vec:
    ax, ay, az = abs(m[0]), abs(m[1]), abs(m[2])
    if ax <= ay and ax <= az:
        return (1.0, 0.0, 0.0)
    if ay <= az:
        return (0.0, 1.0, 0.0)
    return (0.0, 0.0, 1.0)


def _monotone_chain(x: list[float], y: list[float], order: list[int]) -> list[int]:
    """Indices of the 2-D convex hull, counter-clockwise (Andrew's monotone chain).

    Collinear and duplicate points are dropped (``<= 0`` pops).
    """

    def half(idx: list[int]) -> list[int]:
        h: list[int] = []
        for i in idx:
            xi, yi = x[i], y[i]
            while len(h) >= 2:
                a, b = h[-2], h[-1]
                xa, ya = x[a], y[a]
                if (x[b] - xa) * (yi - ya) - (y[b] - ya) * (xi - xa) <= 0.0:
                    h.pop()
                else:
                    break
            h.append(i)
        return h

    lower = half(order)
    upper = half(order[::-1])
    return lower[:-1] + upper[:-1]


def _soi_polygon(coords: np.ndarray, min_roundness: float) -> np.ndarray:
    """Hull indices ``(K,)`` of the gnomonic coordinates, CCW seen from outside the sphere."""
    # Gnomonic projection about the mean direction m: (x . e1, x . e2) / (x . m). Great
    # circles become straight lines, so the planar hull is the spherical hull (Eq. 2's X*).
    gx = coords[:, 1] / coords[:, 0]
    gy = coords[:, 2] / coords[:, 0]
    order = np.lexsort((gy, gx)).tolist()
    xs, ys = gx.tolist(), gy.tolist()
    hull = _monotone_chain(xs, ys, order)
    if len(hull) < 3:
        raise ValueError("the SOI ring is degenerate (collinear points): its hull has no area")
    hx = [xs[i] for i in hull]
    hy = [ys[i] for i in hull]
    area2 = 0.0
    perim = 0.0
    k = len(hull)
    for j in range(k):
        x0, y0, x1, y1 = hx[j - 1], hy[j - 1], hx[j], hy[j]
        area2 += x0 * y1 - x1 * y0
        perim += math.hypot(x1 - x0, y1 - y0)
    roundness = 2.0 * math.pi * area2 / (perim * perim)  # 4 pi A / L^2, 1 for a disc
    if not roundness >= min_roundness:
        raise ValueError(
            f"the SOI ring is degenerate (nearly collinear): isoperimetric ratio "
            f"{roundness:.2e} < min_roundness={min_roundness:g}"
        )
    # e1 x e2 = m, so counter-clockwise in the (e1, e2) plane is counter-clockwise about m.
    return np.asarray(hull, dtype=np.intp)


def _edge_normals(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Next vertices ``(K, 3)`` and unnormalised inward edge normals ``a_i x a_{i+1}`` ``(K, 3)``.

    For the counter-clockwise polygon ``x . n_i >= 0`` for all i is the region M' (its cone).
    """
    nxt = np.concatenate((verts[1:], verts[:1]))
    a0, a1, a2 = verts[:, 0], verts[:, 1], verts[:, 2]
    b0, b1, b2 = nxt[:, 0], nxt[:, 1], nxt[:, 2]
    normals = np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=1)
    return nxt, normals


def _sample_boundary(
    verts: np.ndarray, nxt: np.ndarray, normals: np.ndarray, spacing: float
) -> np.ndarray:
    """∂M': geodesic arcs between consecutive unit vertices ``(K, 3)``, sampled ``(M, 3)``.

    Each arc a -> b of angle ``th`` gets ``ceil(th / spacing)`` samples (slerp, b excluded).
    ``nxt`` and ``normals`` are :func:`_edge_normals`' outputs (``|a x b| = sin th``).
    """
    sn = np.sqrt(np.einsum("ij,ij->i", normals, normals))
    th = np.arctan2(sn, np.einsum("ij,ij->i", verts, nxt))
    counts = np.maximum(np.ceil(th / spacing), 1.0).astype(np.intp)
    edge = np.repeat(np.arange(verts.shape[0]), counts)
    starts = np.cumsum(counts) - counts
    tau = (np.arange(edge.shape[0]) - starts[edge]) / counts[edge]
    the = th[edge]
    # slerp weights sin((1 - tau) th) / sin th and sin(tau th) / sin th; th > 0 (distinct
    # hull vertices) and th < pi (all within 80 deg of the mean), so sin th > 0.
    inv = 1.0 / sn[edge]
    wa = np.sin((1.0 - tau) * the) * inv
    wb = np.sin(tau * the) * inv
    return wa[:, None] * verts[edge] + wb[:, None] * nxt[edge]


def _clip_ray(normals: np.ndarray, o: _Vec, b: _Vec) -> _Vec:
    """First exit ``cos(phi) o + sin(phi) b``, ``phi in (0, pi)``, of the ray from ``o`` along
    the great circle towards ``b`` through the cone ``{x : x . n_i >= 0}``.

    With ``A_i = o . n_i > 0`` (o inside) and ``B_i = b . n_i``, the ray leaves half-space i at
    ``phi_i = atan2(A_i, -B_i)``; the exit is at the smallest one.
    """
    a = normals @ np.array(o)
    bb = normals @ np.array(b)
    phi = float(np.arctan2(a, -bb).min())
    return _unit3(_comb3(o, math.cos(phi), b, math.sin(phi)))


# --------------------------------------------------------------------------------------------
# The DAVS
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Davs:
    """One step's Dynamic Active Vision Space. Arrays are read-only, world frame.

    Attributes:
        center: ``(3,)`` the focus V0.
        radius: r (m).
        projected: ``(K, 3)`` the SOI polygon X* ray-traced onto S²(r), counter-clockwise seen
            from outside the sphere (Eqs. 2-3).
        hull_indices: ``(K,)`` indices into ``soi_world`` of the polygon's vertices.
        boundary: ``(M, 3)`` samples of ∂M' on S²(r), a closed loop (the last sample connects
            back to the first).
        centroid: ``(3,)`` O0 on S²(r) (Eqs. 4-5).
        p1, p2: ``(3,)`` P1 (left of v0) and P2 (right of v0) on ∂M', on S²(r).
        camera: ``(3,)`` P0, the camera projected radially onto S²(r).
        normal: ``(3,)`` ``n_P0``, outward unit normal of the sphere at P0.
        v0, v1, v2: ``(3,)`` tangent vectors at P0 (world frame, on S²(r): norms are arc
            lengths in world units) towards O0, P1, P2. ``v0`` is zero when ``at_centroid``.
        forward: ``(3,)`` unit tangent at P0 that :meth:`direction` returns for ``u = 0``:
            the direction of ``v0`` (the reference ``up`` tangent when ``at_centroid``).
        cut_normal: ``(3,)`` unit normal ``t`` of the great circle G through O0, P1, P2.
        theta1, theta2: ``angle(v1, v0)`` and ``angle(v2, v0)`` (rad).
        inside: whether P0 lies in M' (the SOI polygon's region).
        at_centroid: whether P0 is within ``centroid_tol_rad`` of O0.
        karcher: the :class:`KarcherResult` of the centroid solve.
    """

    center: np.ndarray
    radius: float
    projected: np.ndarray
    hull_indices: np.ndarray
    boundary: np.ndarray
    centroid: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    camera: np.ndarray
    normal: np.ndarray
    v0: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    forward: np.ndarray
    cut_normal: np.ndarray
    theta1: float
    theta2: float
    inside: bool
    at_centroid: bool
    karcher: KarcherResult

    # ---- the omega-sector -------------------------------------------------------------------
    def sector(self, omega: float = 1.0) -> tuple[float, float]:
        """Allowed direction angles ``(low, high)`` (rad), measured from v2 towards v1.

        ``[theta2 (1 - omega), theta2 + theta1 omega]``; v0 is at ``theta2``.
        """
        omega = _check_omega(omega)
        return self.theta2 * (1.0 - omega), self.theta2 + self.theta1 * omega

    def angle(self, u: float, omega: float = 1.0) -> float:
        """Direction angle (rad, measured from v2 towards v1) for a policy output ``u``.

        Piecewise linear: ``u in [-1, 0] -> [theta2 (1 - omega), theta2]`` and
        ``u in [0, 1] -> [theta2, theta2 + theta1 omega]``.
        """
        u = _check_u(u)
        omega = _check_omega(omega)
        return self.theta2 + self._offset(u, omega)

    def _offset(self, u: float, omega: float) -> float:
        """Signed rotation (rad) from v0 towards v1 (positive) or v2 (negative)."""
        return u * omega * (self.theta1 if u >= 0.0 else self.theta2)

    def direction(self, u: float, omega: float = 1.0) -> np.ndarray:
        """Unit tangent at P0 (world frame, ``(3,)``) for a policy output ``u`` in [-1, 1].

        ``u = 0`` (or ``omega = 0``) is the direction of v0, straight to the centroid;
        with ``omega = 1``, ``u = 1`` is v1's direction and ``u = -1`` is v2's. Computed as
        ``cos(a) e0 + sin(a) (n_P0 x e0)`` with ``e0 = forward`` and ``a`` the offset from v0:
        rotating counter-clockwise about ``n_P0`` takes v0 towards v1 (P1 is on the left),
        so the two sides never swap.

        Raises:
            ValueError: ``u`` outside [-1, 1] or ``omega`` outside [0, 1], or NaN.
        """
        u = _check_u(u)
        omega = _check_omega(omega)
        a = self._offset(u, omega)
        n = _v(self.normal)
        e0 = _v(self.forward)
        left = _cross3(n, e0)
        ca, sa = math.cos(a), math.sin(a)
        return np.array(_comb3(e0, ca, left, sa))

    # ---- membership -------------------------------------------------------------------------
    def _unit(self, point: np.ndarray) -> _Vec:
        p = np.asarray(point, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"point must be a finite (3,) world position, got {p!r}")
        d = _v(p - self.center)
        n = _norm3(d)
        if n == 0.0:
            raise ValueError("point coincides with the sphere centre")
        return (d[0] / n, d[1] / n, d[2] / n)

    def contains(self, point: np.ndarray, *, tol: float = 1e-9) -> bool:
        """Whether a world point (``(3,)``, radially projected onto S²(r)) lies in M.

        M is the geodesic triangle P0, P1, P2 (boundary included, within ``tol`` rad). When
        ``at_centroid`` the triangle degenerates to the arc P1-P2 through P0, and membership
        of that arc is tested.
        """
        x = self._unit(point)
        c = self._unit(self.camera)
        p1 = self._unit(self.p1)
        p2 = self._unit(self.p2)
        det = _dot3(c, _cross3(p1, p2))
        if self.at_centroid or abs(det) < 1e-12:
            d12 = _angle3(p1, p2)
            return _angle3(p1, x) + _angle3(x, p2) <= d12 + tol
        sgn = 1.0 if det > 0.0 else -1.0
        for a, b in ((c, p1), (p1, p2), (p2, c)):
            nrm = _cross3(a, b)
            if sgn * _dot3(x, nrm) < -tol * _norm3(nrm):
                return False
        return True

    def region_contains(self, point: np.ndarray, *, tol: float = 1e-9) -> bool:
        """Whether a world point (radially projected onto S²(r)) lies in M', the SOI region.

        Equivalently, whether the ray from V0 through ``point`` lies in the cone spanned by
        the hull of the SOI (boundary included, within ``tol``).
        """
        x = np.array(self._unit(point))
        verts = (self.projected - self.center) / self.radius
        _, nrm = _edge_normals(verts)
        lens = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
        return bool(np.all(nrm @ x >= -tol * lens))

    # ---- camera helpers ---------------------------------------------------------------------
    def camera_pitch_yaw(self) -> tuple[float, float]:
        """P0's ``(pitch_rad, yaw_rad)`` in the sphere module's convention."""
        p, y = sphere.pitch_yaw_from_unit(self.normal)
        return float(p), float(y)

    def step(
        self,
        u: float,
        step_rad: float,
        *,
        omega: float = 1.0,
        pitch_yaw: tuple[float, float] | None = None,
        pitch_limits_rad: tuple[float, float] = (-math.pi / 2, 0.0),
        yaw_limits_rad: tuple[float, float] = (-math.pi, math.pi),
    ) -> tuple[float, float]:
        """New camera ``(pitch_rad, yaw_rad)`` after moving ``step_rad`` along ``direction``.

        Args:
            u, omega: as for :meth:`direction`.
            step_rad: geodesic step angle (rad on the unit sphere; arc length / r).
            pitch_yaw: the camera's current angles, if known (at the pole, where yaw is
                undefined, the caller's yaw keeps the local frame continuous); default
                :meth:`camera_pitch_yaw`.
            pitch_limits_rad, yaw_limits_rad: camera limits; see :func:`step_camera`.
        """
        pitch, yaw = self.camera_pitch_yaw() if pitch_yaw is None else pitch_yaw
        return step_camera(
            self.direction(u, omega),
            step_rad,
            pitch,
            yaw,
            pitch_limits_rad=pitch_limits_rad,
            yaw_limits_rad=yaw_limits_rad,
        )


def _check_u(u: float) -> float:
    u = float(u)
    if not (-1.0 <= u <= 1.0):  # also rejects NaN
        raise ValueError(f"u must be in [-1, 1], got {u}")
    return u


def _check_omega(omega: float) -> float:
    omega = float(omega)
    if not (0.0 <= omega <= 1.0):  # also rejects NaN
        raise ValueError(f"omega must be in [0, 1], got {omega}")
    return omega


def _readonly(a: np.ndarray | _Vec) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


def step_camera(
    direction: np.ndarray,
    step_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    *,
    pitch_limits_rad: tuple[float, float] = (-math.pi / 2, 0.0),
    yaw_limits_rad: tuple[float, float] = (-math.pi, math.pi),
) -> tuple[float, float]:
    """Move the camera ``step_rad`` along the geodesic in a tangent ``direction``.

    The direction is decomposed into the local ``(up, side)`` frame
    (:func:`davs.geometry.sphere.tangent_to_up_side`) and passed to
    :func:`davs.geometry.sphere.move_on_sphere`, which follows the geodesic (exp map) and
    clips to the limits. The pitch limits are intersected with ``[-pi/2, 0]`` so the camera
    stays on the upper hemisphere ``z >= z(V0)``.

    Args:
        direction: ``(3,)`` unit tangent at the camera position
            ``unit_from_pitch_yaw(pitch_rad, yaw_rad)`` (world frame).
        step_rad: geodesic step angle (rad on the unit sphere), ``>= 0``.
        pitch_rad, yaw_rad: current camera angles.
        pitch_limits_rad, yaw_limits_rad: ``(low, high)`` camera limits.

    Returns:
        New ``(pitch_rad, yaw_rad)``.

    Raises:
        ValueError: NaN or negative step, bad direction, or empty/unordered limits.
    """
    step = float(step_rad)
    if not (step >= 0.0 and math.isfinite(step)):
        raise ValueError(f"step_rad must be finite and >= 0, got {step_rad}")
    plo, phi = float(pitch_limits_rad[0]), float(pitch_limits_rad[1])
    ylo, yhi = float(yaw_limits_rad[0]), float(yaw_limits_rad[1])
    if not (plo <= phi and ylo <= yhi):
        raise ValueError("limits must be ordered (low <= high) and not NaN")
    plo, phi = max(plo, -math.pi / 2), min(phi, 0.0)
    if plo > phi:
        raise ValueError("pitch limits do not intersect the upper hemisphere [-pi/2, 0]")
    d = np.asarray(direction, dtype=float)
    if d.shape != (3,) or not np.isfinite(d).all():
        raise ValueError(f"direction must be a finite (3,) vector, got {d!r}")
    a_up, a_side = sphere.tangent_to_up_side(d, pitch_rad, yaw_rad)
    return sphere.move_on_sphere(
        float(pitch_rad), float(yaw_rad), step * a_up, step * a_side, (plo, phi), (ylo, yhi)
    )


def build_davs(
    soi_world: np.ndarray,
    camera_world: np.ndarray,
    center: np.ndarray,
    radius: float,
    *,
    boundary_spacing_rad: float = math.radians(2.0),
    max_spread_deg: float = 80.0,
    min_roundness: float = 1e-4,
    centroid_tol_rad: float = 1e-9,
    karcher_grad_tol: float = 1e-12,
) -> Davs:
    """Build the DAVS for one step (Algorithm 2). See the module docstring.

    Args:
        soi_world: ``(N, 3)`` SOI key-points (the bag opening's ring), world frame, ``N >= 3``.
        camera_world: ``(3,)`` camera position P0, world frame; projected radially onto S²(r)
            (so a position off the sphere by rounding is harmless).
        center: ``(3,)`` focus V0, world frame; must lie well below the ring.
        radius: r (m), the viewing sphere's radius.
        boundary_spacing_rad: largest angle (rad) between consecutive samples of ∂M'.
        max_spread_deg: all projected SOI directions must lie within this angle of their mean.
        min_roundness: smallest accepted isoperimetric ratio ``4 pi A / L^2`` of the SOI
            polygon (in the gnomonic plane); below it the ring counts as degenerate.
        centroid_tol_rad: P0 closer than this to O0 counts as ``at_centroid``.
        karcher_grad_tol: gradient tolerance (rad) of the Karcher-mean solve.

    Returns:
        The :class:`Davs`.

    Raises:
        ValueError: bad shapes, NaN/inf, fewer than 3 points, bad options, a degenerate ring,
            V0 not well below the ring, or the camera at V0.
    """
    soi, cam, ctr, r = _validate_inputs(soi_world, camera_world, center, radius)
    if not (boundary_spacing_rad > 0.0 and math.isfinite(boundary_spacing_rad)):
        raise ValueError(f"boundary_spacing_rad must be positive, got {boundary_spacing_rad}")
    if not (0.0 < max_spread_deg < 90.0):
        raise ValueError(f"max_spread_deg must be in (0, 90), got {max_spread_deg}")
    if not (min_roundness >= 0.0 and centroid_tol_rad >= 0.0):
        raise ValueError("min_roundness and centroid_tol_rad must be >= 0")

    # Camera P0 on the unit sphere; its outward normal n_P0 is the same vector.
    dc = _v(cam - ctr)
    ncam = _norm3(dc)
    if ncam <= 1e-12 * r:
        raise ValueError("the camera coincides with the sphere centre V0")
    c = (dc[0] / ncam, dc[1] / ncam, dc[2] / ncam)

    # 1-2. Eqs. 2-3 and the SOI polygon X*.
    dirs = _project_soi(soi, ctr)
    _, coords = _mean_frame(dirs, max_spread_deg)
    hull = _soi_polygon(coords, min_roundness)
    verts = dirs[hull]

    # 3. ∂M' sampled.
    nxt, normals = _edge_normals(verts)
    boundary_unit = _sample_boundary(verts, nxt, normals, boundary_spacing_rad)

    # 4. Eqs. 4-5: centroid O0, the Karcher mean of the polygon's vertices.
    kres = karcher_mean(verts, grad_tol=karcher_grad_tol, validate=False)
    o = _v(kres.point)

    # 7 (first part). v0 and its unit direction e0 ("forward").
    v0u = _log3(c, o)
    d0 = _norm3(v0u)
    at_centroid = d0 <= centroid_tol_rad
    if at_centroid:
        # Reference direction: the local "up" tangent at P0 (module docstring).
        pitch, yaw = sphere.pitch_yaw_from_unit(np.array(c))
        up, _ = sphere.tangent_frame(float(pitch), float(yaw))
        e0 = _v(up)
        v0u = (0.0, 0.0, 0.0)
        d0 = 0.0
    else:
        e0 = _scale3(v0u, 1.0 / d0)
    # 5. The cut great circle G = {x : x . t = 0}: t is the direction of travel at O0 of the
    # geodesic from P0 (started along e0), so G is perpendicular to that geodesic at O0.
    t = _unit3(_comb3(e0, math.cos(d0), c, -math.sin(d0)))
    b = _unit3(_cross3(o, t))  # along G; P1 is on the left of v0, towards +b
    p1u = _clip_ray(normals, o, b)
    p2u = _clip_ray(normals, o, (-b[0], -b[1], -b[2]))

    # 7. Tangent vectors at P0 and the sector angles (measured against e0, which is v0's
    # direction, or the reference direction at the centroid).
    v1u = _log3(c, p1u)
    v2u = _log3(c, p2u)
    theta1 = _angle3(v1u, e0)
    theta2 = _angle3(v2u, e0)

    # P0 in M' iff it is on the inner side of every edge's great circle.
    inside = bool(np.all(normals @ np.array(c) >= 0.0))

    def world(u: _Vec) -> np.ndarray:
        return _readonly(_comb3(_v(ctr), 1.0, u, r))

    projected = ctr + r * verts
    projected.flags.writeable = False
    boundary = ctr + r * boundary_unit
    boundary.flags.writeable = False
    hull.flags.writeable = False
    return Davs(
        center=_readonly(ctr),
        radius=r,
        projected=projected,
        hull_indices=hull,
        boundary=boundary,
        centroid=world(o),
        p1=world(p1u),
        p2=world(p2u),
        camera=world(c),
        normal=_readonly(c),
        v0=_readonly(_scale3(v0u, r)),
        v1=_readonly(_scale3(v1u, r)),
        v2=_readonly(_scale3(v2u, r)),
        forward=_readonly(e0),
        cut_normal=_readonly(t),
        theta1=theta1,
        theta2=theta2,
        inside=inside,
        at_centroid=at_centroid,
        karcher=kres,
    )
