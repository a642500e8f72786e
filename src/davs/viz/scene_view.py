"""The pictures' two views of a bag env, annotated: the third-person view and the camera's.

:func:`third_person_view` renders the env's third-person view
(:meth:`~davs.envs.cube_bag.CubeBagEnv.third_person_camera`, framed to hold the EE's box,
the perceiver's poses and the bag) and draws on it, in image space, what the picture is
about: the lid (or flap) in its own colour, the rim (the SOI) as a loop, bold where it
is in sight and dotted where it is hidden, a ring around the EE, and the perceiver - its
position, its view cone and its line of sight to the look-at point V0. :func:`camera_view`
renders the perceiver's own view with the same lid colour and the rim key-points it sees.
:func:`scene_legend` lists what a scene holds, in these colours.

Everything here works on rendered pixels: the env's scene, its colours and so its
observations and rewards are left as they are (the lid is told from the rest of the tote
by rasterizing the cloth's triangles against the render's depth, in numpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from davs import perception

__all__ = ["COLOURS", "LegendEntry", "ViewPicture", "camera_view", "cover_vertices",
           "crop_to_content", "scene_legend", "third_person_view"]

#: the pictures' colours (RGB in [0, 1]): cube, EE, bag and obstacle are the scene's own
#: (:mod:`davs.sim.scene`); lid, rim and perceiver are drawn on the render
COLOURS = {
    "cube": (0.1, 0.2, 0.9),
    "end-effector": (0.9, 0.2, 0.2),
    "bag": (0.2, 0.6, 0.3),
    "cover": (0.96, 0.62, 0.12),
    "rim": (0.9, 0.1, 0.8),
    "obstacle": (0.55, 0.55, 0.55),
    "perceiver": (0.1, 0.1, 0.1),
}
#: the tote's colour in the render (:mod:`davs.sim.scene`), which the lid's shading is read
#: against
_BAG_RENDER = np.array([0.2, 0.6, 0.3])
#: length (units) of the perceiver's drawn view cone; the env's framing leaves room for it
_CONE_LENGTH = 0.45


@dataclass(frozen=True)
class LegendEntry:
    """One line of a picture's legend.

    Attributes:
        name: what it is.
        colour: RGB in [0, 1].
        kind: ``"patch"`` (a surface), ``"line"`` (a drawn line) or ``"ring"`` (a marker
            drawn around a small object).
    """

    name: str
    colour: tuple[float, float, float]
    kind: str = "patch"


@dataclass(frozen=True)
class ViewPicture:
    """An annotated view and where its annotations went.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 picture.
        ee_pixel: ``(2,)`` float ``(row, col)`` of the EE's centre (nan if behind).
        camera_pixel: ``(2,)`` float ``(row, col)`` of the perceiver (third person only;
            nan otherwise).
        bag_pixels: ``(V, 2)`` float ``(row, col)`` of every cloth node.
        content: ``(row_min, col_min, row_max, col_max)`` of everything that matters: the
            cloth, the EE's ring, the disc and the perceiver's drawing.
    """

    rgb: np.ndarray
    ee_pixel: np.ndarray
    camera_pixel: np.ndarray
    bag_pixels: np.ndarray
    content: tuple[float, float, float, float]


def cover_vertices(mesh: Any) -> tuple[str, np.ndarray] | None:
    """The cloth nodes of a generated tote's lid (and its handle) or flap.

    :func:`davs.sim.bag_mesh.generate_bag` adds them right after the walls, whose top row
    is the rim: the lid is every node after it, the flap its first rows. Meshes read from
    an OBJ have none.

    Args:
        mesh: a :class:`~davs.sim.bag_mesh.BagMesh`.

    Returns:
        ``("lid" | "flap", indices)`` or None.
    """
    shape = mesh.meta.get("shape") if isinstance(mesh.meta, dict) else None
    if shape is None:
        return None
    first = int(np.max(mesh.rim)) + 1
    if getattr(shape, "lid", False):
        return "lid", np.arange(first, mesh.num_nodes)
    if getattr(shape, "flap", 0.0) > 0:
        s = shape.spacing
        rows, per_row = max(2, round(shape.flap / s)), max(2, round(shape.width / s)) + 1
        return "flap", np.arange(first, min(first + rows * per_row, mesh.num_nodes))
    return None


def scene_legend(env: Any) -> list[LegendEntry]:
    """What the pictures of ``env``'s current scene show, in their colours.

    Args:
        env: a reset :class:`~davs.envs.cube_bag.CubeBagEnv` (unwrapped).

    Returns:
        Cube, end-effector, bag, its lid or flap (if it has one), rim, the obstacle (on
        CubeBagObst only) and the perceiver.
    """
    sc = env.scene
    cover = cover_vertices(sc.mesh)
    out = [LegendEntry("cube", COLOURS["cube"]),
           LegendEntry("end-effector (actor)", COLOURS["end-effector"], "ring"),
           LegendEntry("bag", COLOURS["bag"])]
    if cover is not None:
        out.append(LegendEntry(cover[0], COLOURS["cover"]))
    out.append(LegendEntry("rim (SOI): solid in sight, dotted hidden", COLOURS["rim"], "line"))
    if sc.obstacle_id >= 0:
        out.append(LegendEntry("obstacle", COLOURS["obstacle"]))
    out.append(LegendEntry("perceiver: camera, view cone, line of sight to V0 (x)",
                           COLOURS["perceiver"], "line"))
    return out


def _barycentric(tri: np.ndarray, rr: np.ndarray, cc: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Barycentric weights of pixels ``(rr, cc)`` in triangles ``tri`` (``(..., 3, 2)``
    row, col, broadcast against the pixels) and whether each pixel is inside."""
    r0, c0 = tri[..., 0, 0], tri[..., 0, 1]
    r1, c1 = tri[..., 1, 0], tri[..., 1, 1]
    r2, c2 = tri[..., 2, 0], tri[..., 2, 1]
    area = (r1 - r0) * (c2 - c0) - (c1 - c0) * (r2 - r0)
    good = np.abs(area) > 1e-12
    safe = np.where(good, area, 1.0)
    w1 = ((rr - r0) * (c2 - c0) - (cc - c0) * (r2 - r0)) / safe
    w2 = ((r1 - r0) * (cc - c0) - (c1 - c0) * (rr - r0)) / safe
    w0 = 1.0 - w1 - w2
    return w0, w1, w2, good & (w0 >= -1e-6) & (w1 >= -1e-6) & (w2 >= -1e-6)


def _face_labels(nodes: np.ndarray, faces: np.ndarray, face_flag: np.ndarray,
                 view: np.ndarray, proj: np.ndarray, width: int, height: int) -> np.ndarray:
    """``(H, W)`` int8: the flag of the nearest cloth triangle at each pixel (-1: none).

    A z-buffer rasterizer over the cloth's triangles at the render's pixel centres
    (inverse depth, exact under perspective, interpolated). The many small triangles are
    done all at once, over every pixel of their bounding boxes; the few large ones (near
    the camera) one by one, so that no bounding box is repeated for each of them."""
    pix, depth = perception.project_points(nodes, view, proj, width, height)
    ok = (np.isfinite(pix).all(axis=1) & (depth > 1e-6))[faces].all(axis=1)
    tri = pix[faces[ok]]  # (F, 3, 2) row, col
    inv = 1.0 / depth[faces[ok]]  # (F, 3)
    flags = face_flag[ok]
    zbuf = np.zeros(height * width)  # inverse depth of the nearest triangle: 0 is none
    out = np.full(height * width, -1, dtype=np.int8)
    if len(tri) == 0:
        return out.reshape(height, width)
    lo = np.clip(np.ceil(tri.min(axis=1)), 0, [height - 1, width - 1]).astype(int)
    hi = np.clip(np.floor(tri.max(axis=1)), 0, [height - 1, width - 1]).astype(int)
    n_r = np.where(tri[:, :, 0].max(axis=1) >= 0, hi[:, 0] - lo[:, 0] + 1, 0)
    n_c = np.where(tri[:, :, 1].max(axis=1) >= 0, hi[:, 1] - lo[:, 1] + 1, 0)
    count = np.clip(n_r, 0, None) * np.clip(n_c, 0, None)

    def write(cell: np.ndarray, z: np.ndarray, flag: np.ndarray) -> None:
        # The nearest candidate of each pixel, where it is nearer than what is there.
        order = np.lexsort((-z, cell))
        cell, z, flag = cell[order], z[order], flag[order]
        first = np.ones(len(cell), dtype=bool)
        first[1:] = cell[1:] != cell[:-1]
        cell, z, flag = cell[first], z[first], flag[first]
        nearer = z > zbuf[cell]
        zbuf[cell[nearer]] = z[nearer]
        out[cell[nearer]] = flag[nearer]

    small = np.flatnonzero((count > 0) & (count <= 2000))
    if len(small):
        cnt = count[small]
        f = np.repeat(small, cnt)
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        rr = lo[f, 0] + k // n_c[f]
        cc = lo[f, 1] + k % n_c[f]
        w0, w1, w2, inside = _barycentric(tri[f], rr, cc)
        f, rr, cc = f[inside], rr[inside], cc[inside]
        z = w0[inside] * inv[f, 0] + w1[inside] * inv[f, 1] + w2[inside] * inv[f, 2]
        write(rr * width + cc, z, flags[f])
    zimg, oimg = zbuf.reshape(height, width), out.reshape(height, width)
    for i in np.flatnonzero(count > 2000):
        r0, c0 = lo[i]
        rr, cc = np.ogrid[r0:r0 + n_r[i], c0:c0 + n_c[i]]
        w0, w1, w2, inside = _barycentric(tri[i], rr, cc)
        z = w0 * inv[i, 0] + w1 * inv[i, 1] + w2 * inv[i, 2]
        sub_z = zimg[r0:r0 + n_r[i], c0:c0 + n_c[i]]
        nearer = inside & (z > sub_z)
        sub_z[nearer] = z[nearer]
        oimg[r0:r0 + n_r[i], c0:c0 + n_c[i]][nearer] = flags[i]
    return oimg


def _recolour_cover(rgb: np.ndarray, seg: np.ndarray, env: Any, view: np.ndarray,
                    proj: np.ndarray) -> np.ndarray:
    """``rgb`` with the tote's lid (or flap) pixels in the cover colour, shaded as
    rendered."""
    sc = env.scene
    cover = cover_vertices(sc.mesh)
    if cover is None:
        return rgb
    nodes = sc.bag_nodes_world()
    flag = np.zeros(sc.mesh.num_nodes, dtype=bool)
    flag[cover[1]] = True
    faces = np.asarray(sc.mesh.faces)
    face_flag = flag[faces].all(axis=1).astype(np.int8)
    h, w = seg.shape
    labels = _face_labels(nodes, faces, face_flag, view, proj, w, h)
    mask = (seg == sc.bag_id) & (labels == 1)
    out = rgb.copy()
    # The render's shading, read as the brightness of the tote's own colour.
    shade = rgb[mask].astype(float).mean(axis=1) / (255.0 * _BAG_RENDER.mean())
    col = np.clip(shade[:, None] * np.asarray(COLOURS["cover"]) * 255.0, 0, 255)
    out[mask] = col.astype(np.uint8)
    return out


def _background_as_floor(rgb: np.ndarray, seg: np.ndarray, sc: Any) -> np.ndarray:
    """``rgb`` with the empty background in the floor's colour: the floor's far edge would
    otherwise cross the view as a false horizon."""
    known = {sc.bag_id, sc.cube_id, sc.ee_id, sc.obstacle_id, -1}
    floor = ~np.isin(seg, list(known))
    if not floor.any():
        return rgb
    out = rgb.copy()
    out[seg == -1] = np.median(rgb[floor], axis=0).astype(np.uint8)
    return out


def _rgb255(name: str) -> tuple[int, int, int]:
    return tuple(round(255 * c) for c in COLOURS[name])


def _xy(pixel: np.ndarray) -> tuple[float, float]:
    """PIL's ``(x, y)`` of a ``(row, col)`` pixel."""
    return float(pixel[1]), float(pixel[0])


def _dotted(draw: Any, a: np.ndarray, b: np.ndarray, fill: tuple, width: int,
            dash: float) -> None:
    """A dotted (dashed) line from pixel ``a`` to ``b`` (``(row, col)``)."""
    n = float(np.linalg.norm(b - a))
    if not math.isfinite(n) or n == 0.0:
        return
    steps = max(1, int(n / dash))
    for k in range(0, steps, 2):
        p0 = a + (b - a) * (k / steps)
        p1 = a + (b - a) * (min(k + 1, steps) / steps)
        draw.line([_xy(p0), _xy(p1)], fill=fill, width=width)


def _draw_rim(draw: Any, pix: np.ndarray, seen: np.ndarray, width: int) -> None:
    """The rim loop: bold between key-points in sight, dotted elsewhere."""
    n = len(pix)
    col = _rgb255("rim")
    for i in range(n):
        a, b = pix[i], pix[(i + 1) % n]
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            continue
        if seen[i] and seen[(i + 1) % n]:
            draw.line([_xy(a), _xy(b)], fill=col, width=width)
        else:
            _dotted(draw, a, b, col, max(1, width // 2), dash=max(2.0, 1.5 * width))
    r = max(1.5, 0.6 * width)
    for p, s in zip(pix, seen, strict=True):
        if s and np.isfinite(p).all():
            x, y = _xy(p)
            draw.ellipse([x - r, y - r, x + r, y + r], fill=col)


def _draw_perceiver(draw: Any, env: Any, view: np.ndarray, proj: np.ndarray, size: int,
                    width: int) -> np.ndarray:
    """The perceiver's view cone (apex at the camera, base ``_CONE_LENGTH`` ahead), its
    line of sight to V0 and V0; returns the ``(6, 2)`` pixels drawn: camera, V0 and the
    cone's four far corners."""
    cam = env.camera
    eye = cam.position_world
    v0 = cam.focus_world
    inv = np.linalg.inv(cam.view_matrix())
    right, up, fwd = inv[:3, 0], inv[:3, 1], -inv[:3, 2]
    half = _CONE_LENGTH * math.tan(math.radians(cam.fov_deg) / 2.0)
    base = [eye + _CONE_LENGTH * fwd + half * (sx * right + sy * up)
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    pts = np.vstack([eye, v0, *base])
    pix, _ = perception.project_points(pts, view, proj, size, size)
    col = _rgb255("perceiver")
    _dotted(draw, pix[0], pix[1], col, max(1, width // 2), dash=max(3.0, 2.0 * width))
    x, y = _xy(pix[1])
    r = max(3.0, 1.5 * width)
    draw.line([x - r, y - r, x + r, y + r], fill=col, width=max(1, width // 2))
    draw.line([x - r, y + r, x + r, y - r], fill=col, width=max(1, width // 2))
    corners = pix[2:]
    # The cone's far face, lightly filled so that its direction reads at a glance.
    draw.polygon([_xy(c) for c in corners], fill=(*col, 60), outline=col, width=width)
    for c in corners:
        draw.line([_xy(pix[0]), _xy(c)], fill=col, width=width)
    x, y = _xy(pix[0])
    r = max(3.0, 1.6 * width)
    draw.ellipse([x - r, y - r, x + r, y + r], fill=col)
    return pix


def third_person_view(env: Any, size: int = 480) -> ViewPicture:
    """The env's third-person view, annotated (module docstring).

    Args:
        env: a reset :class:`~davs.envs.cube_bag.CubeBagEnv` (unwrapped).
        size: image side in pixels.

    Returns:
        The picture and where the EE, the perceiver and the cloth nodes are in it.
    """
    from PIL import Image, ImageDraw

    view, proj = env.third_person_camera()
    depth, seg, rgb = env.third_person_render(size)
    rgb = _recolour_cover(rgb, seg, env, view, proj)
    rgb = _background_as_floor(rgb, seg, env.scene)
    sc = env.scene
    nodes = sc.bag_nodes_world()
    width = max(1, round(size / 160))
    img = Image.fromarray(rgb).convert("RGBA")
    layer = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    rim = nodes[sc.mesh.rim]
    seen, rim_pix = perception.visible_points(rim, depth, view, proj)
    _draw_rim(draw, rim_pix, seen, width + 1)
    cone = _draw_perceiver(draw, env, view, proj, size, width)
    ee = sc.ee_world()
    ee_pix = perception.project_points(ee[None], view, proj, size, size)[0][0]
    r = max(5.0, size / 45)
    if np.isfinite(ee_pix).all():
        x, y = _xy(ee_pix)
        draw.ellipse([x - r, y - r, x + r, y + r], outline=_rgb255("end-effector"),
                     width=width + 1)
    img = Image.alpha_composite(img, layer).convert("RGB")
    bag_pix = perception.project_points(nodes, view, proj, size, size)[0]
    pts = [bag_pix, cone, ee_pix[None] - r, ee_pix[None] + r]
    if sc.obstacle_id >= 0 and (seg == sc.obstacle_id).any():
        rows, cols = np.nonzero(seg == sc.obstacle_id)
        pts.append(np.array([[rows.min(), cols.min()], [rows.max(), cols.max()]], float))
    allp = np.vstack(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return ViewPicture(np.asarray(img), ee_pix, cone[0], bag_pix,
                       (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))


def crop_to_content(pictures: list[ViewPicture], size: int, margin: float = 0.06
                    ) -> tuple[list[np.ndarray], tuple[int, int, int]]:
    """Crop every picture of an episode to one square that holds the content of all of them
    (:attr:`ViewPicture.content`, plus ``margin`` of its side), resized to ``size``.

    The view stays still from frame to frame (one crop for the episode) and is no larger
    than what the episode used: the EE, the bag and the perceiver are in every frame.

    Args:
        pictures: one episode's third-person pictures, all of one size.
        size: the side of the pictures returned (px).
        margin: room around the content, as a fraction of the crop's side.

    Returns:
        ``(images, (row0, col0, side))``: the ``(size, size, 3)`` uint8 pictures and the
        crop in the pictures' pixels (a point at ``(r, c)`` there is at
        ``((r - row0) * size / side, (c - col0) * size / side)`` in the images).
    """
    from PIL import Image

    if not pictures:
        return [], (0, 0, 0)
    h, w = pictures[0].rgb.shape[:2]
    box = np.array([p.content for p in pictures])
    r0, c0 = box[:, 0].min(), box[:, 1].min()
    r1, c1 = box[:, 2].max(), box[:, 3].max()
    side = max(r1 - r0, c1 - c0) / (1.0 - 2.0 * margin)
    side = int(min(max(h, w), max(16, math.ceil(side))))
    # Centred on the content, then slid (not shrunk) to lie within the picture.
    row0 = int(round(0.5 * (r0 + r1) - side / 2))
    col0 = int(round(0.5 * (c0 + c1) - side / 2))
    row0 = min(max(row0, 0), max(0, h - side))
    col0 = min(max(col0, 0), max(0, w - side))
    out = []
    for p in pictures:
        im = Image.fromarray(p.rgb).crop((col0, row0, col0 + side, row0 + side))
        out.append(np.asarray(im.resize((size, size), Image.LANCZOS)))
    return out, (row0, col0, side)


def camera_view(env: Any, size: int = 480) -> np.ndarray:
    """The perceiver's colour view with the lid in its colour and the rim key-points it
    sees (those the SOI heatmap marks) as dots.

    Args:
        env: a reset :class:`~davs.envs.cube_bag.CubeBagEnv` (unwrapped).
        size: image side in pixels.

    Returns:
        ``(size, size, 3)`` uint8.
    """
    from PIL import Image, ImageDraw

    cam, sc = env.camera, env.scene
    view, proj = cam.view_matrix(), cam.projection_matrix()
    depth, seg, rgb = sc.render(view, proj, size, size, cam.near, cam.far, rgb=True)
    rgb = _background_as_floor(_recolour_cover(rgb, seg, env, view, proj), seg, sc)
    rim = sc.bag_nodes_world()[sc.mesh.rim]
    seen, pix = perception.visible_points(rim, depth, view, proj)
    img = Image.fromarray(rgb)
    draw = ImageDraw.Draw(img)
    r = max(2.0, size / 110)
    for p in pix[seen]:
        x, y = _xy(p)
        draw.ellipse([x - r, y - r, x + r, y + r], fill=_rgb255("rim"))
    return np.asarray(img)
