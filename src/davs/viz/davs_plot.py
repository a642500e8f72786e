"""3-D picture of a DAVS (the paper's Fig. 3 and the second row of Fig. 5).

Draws, in the world frame: the camera hemisphere S²(r) about V0 (grey wireframe), the camera P0
(blue dot), the 3-D SOI (green), the projected SOI on S²(r) (red), the boundary ∂M' and the
DAVS triangle P0-P1-P2 (blue curves), the centroid O0 and P1, P2, and the omega-sector of
directions at P0 (a shaded fan with v0, v1, v2).

Uses ``matplotlib.figure.Figure`` directly (no pyplot, no global backend state), so it works
headless; PNGs are rendered by the Agg canvas.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from davs.geometry import sphere
from davs.geometry.davs import Davs

__all__ = ["plot_davs", "save_davs_png"]


def _arc(davs: Davs, a: np.ndarray, b: np.ndarray, n: int = 40) -> np.ndarray:
    """``(n, 3)`` world points of the geodesic on S²(r) between world points a and b."""
    ua = (a - davs.center) / davs.radius
    ub = (b - davs.center) / davs.radius
    return davs.center + davs.radius * sphere.geodesic(ua, ub, np.linspace(0.0, 1.0, n))


def plot_davs(
    davs: Davs,
    soi_world: np.ndarray | None = None,
    *,
    ax=None,
    omega: float = 1.0,
    title: str | None = None,
    sector_length_rad: float | None = None,
) -> Figure:
    """Draw a DAVS in 3-D.

    Args:
        davs: the :class:`~davs.geometry.davs.Davs` to draw.
        soi_world: ``(N, 3)`` the raw SOI points (world frame); drawn in green with their
            central projections onto S²(r) in red. When None only the polygon vertices
            (``davs.projected``) are drawn in red.
        ax: an existing 3-D axes to draw into; default a new figure.
        omega: the sector parameter in [0, 1].
        title: axes title; default a summary of theta1, theta2 and omega.
        sector_length_rad: radius (rad) of the drawn direction fan; default 0.6 of the
            distance from P0 to O0 (0.15 rad at the centroid).

    Returns:
        The figure.
    """
    lo, hi = davs.sector(omega)
    if ax is None:
        fig = Figure(figsize=(8.0, 6.5), layout="tight")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(projection="3d")
    else:
        fig = ax.figure
    c, r = davs.center, davs.radius

    # Hemisphere wireframe (elevation 0..90 deg).
    el = np.linspace(0.0, math.pi / 2, 10)
    az = np.linspace(-math.pi, math.pi, 37)
    ee, aa = np.meshgrid(el, az)
    xs = c[0] + r * np.cos(ee) * np.cos(aa)
    ys = c[1] + r * np.cos(ee) * np.sin(aa)
    zs = c[2] + r * np.sin(ee)
    ax.plot_wireframe(xs, ys, zs, color="0.8", linewidth=0.4, alpha=0.6)
    ax.scatter(*c, color="k", s=12, marker="x")
    ax.text(*c, " V0", fontsize=8)

    # SOI (green) and its projection (red), with a few ray-tracing lines from V0.
    if soi_world is not None:
        soi = np.asarray(soi_world, dtype=float)
        loop = np.vstack((soi, soi[:1]))
        ax.plot(*loop.T, color="green", linewidth=1.2)
        ax.scatter(*soi.T, color="green", s=10, label="3-D SOI")
        proj = sphere.from_unit(sphere.to_unit(soi, c), c, r)
        ax.scatter(*proj.T, color="red", s=10, label="projected SOI")
        for i in range(0, soi.shape[0], max(1, soi.shape[0] // 6)):
            ax.plot(*np.stack((c, proj[i])).T, color="red", linewidth=0.4, linestyle=":")
    ax.scatter(*davs.projected.T, color="red", s=18, edgecolors="darkred")

    # ∂M' and the DAVS triangle (blue curves).
    bd = np.vstack((davs.boundary, davs.boundary[:1]))
    ax.plot(*bd.T, color="tab:blue", linewidth=1.5, label="∂M'")
    p0, p1, p2 = davs.camera, davs.p1, davs.p2
    for a, b in ((p0, p1), (p1, p2), (p2, p0)):
        ax.plot(*_arc(davs, a, b).T, color="navy", linewidth=1.8)
    ax.plot(*_arc(davs, p0, davs.centroid).T, color="navy", linewidth=0.8, linestyle="--")

    # Points.
    ax.scatter(*p0, color="blue", s=60, label="camera P0", depthshade=False)
    ax.scatter(*davs.centroid, color="black", s=40, marker="*", label="O0", depthshade=False)
    ax.scatter(*np.stack((p1, p2)).T, color="navy", s=25, depthshade=False)
    for name, p in (("P0", p0), ("O0", davs.centroid), ("P1", p1), ("P2", p2)):
        ax.text(*p, f" {name}", fontsize=9)

    # The omega-sector at P0: a fan of geodesic rays in the allowed directions.
    length = sector_length_rad
    if length is None:
        d0 = float(np.linalg.norm(davs.v0)) / r
        length = 0.6 * d0 if d0 > 0.0 else 0.15
    x0 = davs.normal
    e0 = davs.forward
    left = np.cross(x0, e0)
    phis = np.linspace(lo, hi, 25) - davs.theta2  # offsets from v0
    fan = [p0]
    for a in phis:
        d = math.cos(a) * e0 + math.sin(a) * left
        fan.append(c + r * sphere.exp(x0, length * d))
    fan = np.array(fan)
    poly = Poly3DCollection([fan], facecolor="tab:cyan", edgecolor="tab:cyan", alpha=0.35)
    ax.add_collection3d(poly)
    for vec, name, col in (
        (davs.forward, "v0", "black"),
        (davs.v1, "v1", "navy"),
        (davs.v2, "v2", "navy"),
    ):
        n = float(np.linalg.norm(vec))
        if n == 0.0:
            continue
        tip = c + r * sphere.exp(x0, 1.15 * length * vec / n)
        ax.plot(*np.stack((p0, tip)).T, color=col, linewidth=1.0)
        ax.text(*tip, f" {name}", fontsize=8, color=col)

    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2], c[2] + r)
    ax.set_box_aspect((2.0, 2.0, 1.0))
    ax.set_xlabel("x (world units)")
    ax.set_ylabel("y (world units)")
    ax.set_zlabel("z (world units)")
    azim = math.degrees(math.atan2(float(x0[1]), float(x0[0]))) - 40.0
    ax.view_init(elev=28.0, azim=azim)
    if title is None:
        title = (
            f"DAVS: θ1={math.degrees(davs.theta1):.1f}°, θ2={math.degrees(davs.theta2):.1f}°, "
            f"ω={omega:g}" + (" (camera inside M')" if davs.inside else "")
        )
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", fontsize=7)
    return fig


def save_davs_png(
    path: str | Path,
    davs: Davs,
    soi_world: np.ndarray | None = None,
    *,
    omega: float = 1.0,
    dpi: int = 120,
) -> Path:
    """Draw ``davs`` (see :func:`plot_davs`) and save it as a PNG; returns the path."""
    path = Path(path)
    fig = plot_davs(davs, soi_world, omega=omega)
    fig.savefig(path, dpi=dpi)
    return path
