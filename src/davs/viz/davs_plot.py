"""3-D picture of a DAVS (the paper's Fig. 3 and the second row of Fig. 5).

Draws, in the world frame: the camera hemisphere S²(r) about V0 (grey wireframe), the camera P0
(blue dot), the 3-D SOI (green), the projected SOI on S²(r) (red), the boundary ∂M' and the
DAVS triangle P0-P1-P2 (blue curves), the centroid O0 and P1, P2, and the omega-sector of
directions at P0 (a shaded fan with v0, v1, v2). The legend names every element; the
points' and directions' labels are placed where they cover no other label or point.

Uses ``matplotlib.figure.Figure`` directly (no pyplot, no global backend state), so it works
headless; PNGs are rendered by the Agg canvas.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from davs.geometry import sphere
from davs.geometry.davs import Davs

__all__ = ["davs_legend_handles", "plot_davs", "save_davs_png"]


def _arc(davs: Davs, a: np.ndarray, b: np.ndarray, n: int = 40) -> np.ndarray:
    """``(n, 3)`` world points of the geodesic on S²(r) between world points a and b."""
    ua = (a - davs.center) / davs.radius
    ub = (b - davs.center) / davs.radius
    return davs.center + davs.radius * sphere.geodesic(ua, ub, np.linspace(0.0, 1.0, n))


#: a label's backing: pale, so that a label over a line stays readable
_BACKING = {"boxstyle": "square,pad=0.1", "facecolor": "white", "alpha": 0.75,
            "edgecolor": "none"}


def _renderer(fig: Figure):
    """The figure's renderer (an Agg canvas is attached when it has none)."""
    canvas = fig.canvas
    if not hasattr(canvas, "get_renderer"):
        canvas = FigureCanvasAgg(fig)
    return canvas.get_renderer()


def _place_labels(ax, items: list[tuple[str, np.ndarray, str]], fontsize: float) -> list:
    """Label 3-D points with 2-D annotations that overlap neither each other nor the
    labelled points, and stay in the axes.

    Each label, in order, takes the first free spot on rings of growing radius around its
    point (the same spots in the same order every time, so the picture is deterministic);
    one that had to go further than the first ring is tied to its point by a leader line.
    Positions are computed for the axes' current view and place in the figure, so the view
    must be set first and the layout must not change after (offsets are in points, so a
    different dpi at saving keeps them).

    Args:
        ax: the 3-D axes.
        items: ``(text, (3,) world point, colour)``.
        fontsize: the labels' size (pt).

    Returns:
        The annotations, in the order of ``items``.
    """
    from mpl_toolkits.mplot3d import proj3d

    fig = ax.figure
    renderer = _renderer(fig)
    m = ax.get_proj()
    xy = [proj3d.proj_transform(*np.asarray(p, dtype=float), m)[:2] for _, p, _ in items]
    disp = ax.transData.transform(np.array(xy, dtype=float))
    px = fig.dpi / 72.0  # display pixels per point
    pad = 4.0 * px
    marks = [Bbox.from_extents(x - pad, y - pad, x + pad, y + pad) for x, y in disp]
    frame = ax.get_window_extent(renderer)
    placed: list[Bbox] = []
    out = []
    angles = np.radians([45, 135, -45, -135, 0, 180, 90, -90, 22, 158, -22, -158, 68, 112,
                         -68, -112])
    for i, ((text, _, colour), (x2, y2)) in enumerate(zip(items, xy, strict=True)):
        others = [b for j, b in enumerate(marks) if j != i] + placed
        best = None
        for ring, radius in enumerate((4.0, 11.0, 19.0, 29.0, 41.0, 55.0)):
            for a in angles:
                dx, dy = radius * math.cos(a), radius * math.sin(a)
                ha = "left" if dx > 0.3 * radius else "right" if dx < -0.3 * radius else "center"
                va = "bottom" if dy > 0.3 * radius else "top" if dy < -0.3 * radius else "center"
                ann = ax.annotate(text, xy=(x2, y2), xycoords="data", xytext=(dx, dy),
                                  textcoords="offset points", ha=ha, va=va,
                                  fontsize=fontsize, color=colour, bbox=_BACKING)
                # A little room around each label, so that neighbours do not touch.
                bb = ann.get_window_extent(renderer).padded(1.5 * px)
                fits = frame.contains(bb.x0, bb.y0) and frame.contains(bb.x1, bb.y1)
                if fits and not any(bb.overlaps(o) for o in others):
                    best = (ann, bb, ring)
                    break
                ann.remove()
            if best is not None:
                break
        if best is None:  # nowhere free: the first spot, where it overlaps least harm
            ann = ax.annotate(text, xy=(x2, y2), xycoords="data", xytext=(5.0, 5.0),
                              textcoords="offset points", fontsize=fontsize, color=colour,
                              bbox=_BACKING)
            best = (ann, ann.get_window_extent(renderer), 0)
        ann, bb, ring = best
        if ring > 0:  # far from its point: tie it there
            ann.remove()
            ann = ax.annotate(text, xy=(x2, y2), xycoords="data", xytext=ann.xyann,
                              textcoords="offset points", ha=ann.get_ha(), va=ann.get_va(),
                              fontsize=fontsize, color=colour, bbox=_BACKING,
                              arrowprops={"arrowstyle": "-", "color": colour, "lw": 0.6,
                                          "shrinkA": 1.0, "shrinkB": 3.0})
        placed.append(bb)
        out.append(ann)
    return out


def davs_legend_handles(omega: float = 1.0, with_soi: bool = True) -> list:
    """One matplotlib legend handle per element :func:`plot_davs` draws, in its style.

    Args:
        omega: the sector parameter drawn (named in the sector's entry).
        with_soi: the raw SOI was drawn (its key-points, projections and rays).
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    h = [Line2D([], [], color="0.7", lw=1.0, label="camera hemisphere S²(r) about V0"),
         Line2D([], [], color="k", marker="x", ls="none", ms=6,
                label="V0: the focus (sphere's centre)")]
    if with_soi:
        h += [Line2D([], [], color="green", marker="o", ms=4, lw=1.2,
                     label="SOI key-points (3-D)"),
              Line2D([], [], color="red", marker="o", ls="none", ms=4,
                     label="SOI projected onto S²(r)"),
              Line2D([], [], color="red", ls=":", lw=0.8, label="projection rays from V0")]
    h += [Line2D([], [], color="red", marker="o", ls="none", ms=5, markeredgecolor="darkred",
                 label="SOI polygon X* (its vertices)"),
          Line2D([], [], color="tab:blue", lw=1.5, label="∂M': the polygon's boundary"),
          Line2D([], [], color="navy", lw=1.8, label="DAVS triangle P0–P1–P2"),
          Line2D([], [], color="navy", lw=0.8, ls="--", label="geodesic P0 → O0"),
          Line2D([], [], color="blue", marker="o", ls="none", ms=8, label="camera P0"),
          Line2D([], [], color="k", marker="*", ls="none", ms=9,
                 label="O0: Karcher mean of X*"),
          Line2D([], [], color="navy", marker="o", ls="none", ms=5,
                 label="P1, P2: where ∂M' meets the great circle\n"
                       "through O0 perpendicular to P0–O0"),
          Patch(facecolor="tab:cyan", edgecolor="tab:cyan", alpha=0.35,
                label=f"ω-sector at P0 (ω = {omega:g}): allowed directions"),
          Line2D([], [], color="k", lw=1.0, label="v0: direction towards O0"),
          Line2D([], [], color="navy", lw=1.0, label="v1, v2: directions towards P1, P2")]
    return h


def plot_davs(
    davs: Davs,
    soi_world: np.ndarray | None = None,
    *,
    ax=None,
    omega: float = 1.0,
    title: str | None = None,
    sector_length_rad: float | None = None,
    legend: bool = True,
    labels: bool = True,
) -> Figure:
    """Draw a DAVS in 3-D.

    Args:
        davs: the :class:`~davs.geometry.davs.Davs` to draw.
        soi_world: ``(N, 3)`` the raw SOI points (world frame); drawn in green with their
            central projections onto S²(r) in red. When None only the polygon vertices
            (``davs.projected``) are drawn in red.
        ax: an existing 3-D axes to draw into (its place in the figure must be final: the
            labels are placed for it); default a new figure, with the legend beside the
            axes.
        omega: the sector parameter in [0, 1].
        title: axes title; default a summary of theta1, theta2 and omega.
        sector_length_rad: radius (rad) of the drawn direction fan; default 0.6 of the
            distance from P0 to O0 (0.15 rad at the centroid).
        legend: draw the legend, one entry per element drawn (inside ``ax`` when given).
        labels: name the points P0, O0, P1, P2, V0 and the directions v0, v1, v2 beside
            them, none over another label or point.

    Returns:
        The figure.
    """
    lo, hi = davs.sector(omega)
    own = ax is None
    if own:
        fig = Figure(figsize=(11.0, 6.0))
        FigureCanvasAgg(fig)
        # A fixed layout, not a tight one: the labels are placed for the axes' final place.
        ax = fig.add_axes((-0.02, -0.04, 0.68, 0.98), projection="3d")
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
    ax.scatter(*c, color="k", s=16, marker="x")

    # SOI (green) and its projection (red), with a few ray-tracing lines from V0.
    if soi_world is not None:
        soi = np.asarray(soi_world, dtype=float)
        loop = np.vstack((soi, soi[:1]))
        ax.plot(*loop.T, color="green", linewidth=1.2)
        ax.scatter(*soi.T, color="green", s=10)
        proj = sphere.from_unit(sphere.to_unit(soi, c), c, r)
        ax.scatter(*proj.T, color="red", s=10)
        for i in range(0, soi.shape[0], max(1, soi.shape[0] // 6)):
            ax.plot(*np.stack((c, proj[i])).T, color="red", linewidth=0.4, linestyle=":")
    ax.scatter(*davs.projected.T, color="red", s=18, edgecolors="darkred")

    # ∂M' and the DAVS triangle (blue curves).
    bd = np.vstack((davs.boundary, davs.boundary[:1]))
    ax.plot(*bd.T, color="tab:blue", linewidth=1.5)
    p0, p1, p2 = davs.camera, davs.p1, davs.p2
    for a, b in ((p0, p1), (p1, p2), (p2, p0)):
        ax.plot(*_arc(davs, a, b).T, color="navy", linewidth=1.8)
    ax.plot(*_arc(davs, p0, davs.centroid).T, color="navy", linewidth=0.8, linestyle="--")

    # Points.
    ax.scatter(*p0, color="blue", s=60, depthshade=False)
    ax.scatter(*davs.centroid, color="black", s=40, marker="*", depthshade=False)
    ax.scatter(*np.stack((p1, p2)).T, color="navy", s=25, depthshade=False)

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
    tips = []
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
        tips.append((name, tip, col))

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
    if own:
        fig.suptitle(title, fontsize=11, x=0.33, y=0.9)
    else:
        ax.set_title(title, fontsize=10)
    if labels:
        # Points first (they matter most), then the directions' tips.
        items = [("P0", p0, "black"), ("O0", davs.centroid, "black"), ("P1", p1, "navy"),
                 ("P2", p2, "navy"), ("V0", c, "black"), *tips]
        _place_labels(ax, items, 9.0 if own else 7.0)
    if legend:
        handles = davs_legend_handles(omega, soi_world is not None)
        if own:
            fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.65, 0.5),
                       fontsize=9, frameon=False)
        else:
            ax.legend(handles=handles, loc="upper left", fontsize=6)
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
