"""Cloth tote meshes: a parametric generator and an OBJ loader that finds rim and handles.

Bag frame (before placement in the scene): x across the bag's width, y across its depth,
z up; the bottom is the rectangle ``[-W/2, W/2] x [-D/2, D/2]`` at ``z = 0`` and the opening
rim is at ``z = H``. The two handles are loops rising above the rim from the middle of the
two long walls, the *left* one on the ``-y`` wall and the *right* one on the ``+y`` wall.

The generator knows by construction which vertices form the opening rim (the structure of
interest, SOI) and the handles. For an external OBJ, :func:`load_bag_obj` finds them with
the documented rule of :func:`find_rim_and_handles`.

An external mesh with more nodes than the budget (:data:`MAX_NODES`) is simplified to it by
quadric edge collapse with ``fast-simplification`` (the Fast-Quadric-Mesh-Simplification
wrapper that pyvista uses). Both it (0.2.0) and ``pyfqmr`` can keep the open border; we
chose fast-simplification because its ``preserve_border=True`` documents the exact rule we
rely on - no edge that touches a border vertex is collapsed, so every boundary loop keeps
all its vertices at their exact positions (the rim, and the edges of the handle flaps,
which on a tote are boundary too) - because it is a plain function of numpy arrays
(pyfqmr is a stateful object), and because it is kept by the pyvista maintainers as
pyvista's own decimator; it is a small wheel that needs only numpy. Neither library can
lock other vertices, so the loader checks afterwards that the rim and the handles it finds
are those of the original mesh (:func:`load_bag_obj`); the handles themselves stay in the
mesh (the loader's handle-flap rule only takes them out of the rim loop). Before and after
simplification the loader refuses what the cloth simulation cannot use
(:func:`check_cloth_mesh`): coincident vertices (a zero-length edge gives an infinite
stretch ratio at the first physics step), zero-area triangles, edges shared by more than
two triangles, vertices used by no face.

This module is numpy/scipy only (no pybullet): meshes are built and analysed as arrays and
written as OBJ text, which :mod:`davs.sim.scene` then loads as a PyBullet soft body.
"""

from __future__ import annotations

import logging
import math
import os
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BagMesh",
    "BagShape",
    "EXTENT_RANGE",
    "MAX_NODES",
    "check_cloth_mesh",
    "UNSEEN_SCALES",
    "training_shape",
    "unseen_shapes",
    "find_rim_and_handles",
    "generate_bag",
    "load_bag_obj",
    "normalize_pose",
    "rotate_z_quarter",
    "write_obj",
]

log = logging.getLogger(__name__)

#: Node budget of an external mesh; a larger one is simplified to it: at 500 Hz x 8
#: substeps a 1300-node bag costs ~50 ms per action, far from the env's speed target.
MAX_NODES = 1200

#: Allowed largest side (units) of an external tote's bounding box: a factor of 10 either way
#: of the DEDO totes' 2 units, the size the scene is laid out for (camera sphere r = 3, EE
#: box, cube of side 0.28). Inside, the env's reset is the judge: scaled copies of the 2-unit
#: training tote reset and step from 0.8 to 12 units in v3 (1 to 8 in v1, whose cube is
#: dropped in) and fail its checks ("cannot be simulated") at 0.6 and below and at 16 and
#: above (v1: 0.5 and 20). Outside the range they would fail too, but not always cleanly: a
#: tote of 2e9 units or more kills the process in PyBullet's loadSoftBody (SIGSEGV) before
#: any check of the built scene can run, hence this check at load.
EXTENT_RANGE = (0.2, 20.0)


@dataclass(frozen=True)
class BagShape:
    """Parametric tote shape, in simulation units (the bag is ~2 units wide, see scene).

    Attributes:
        width: extent along x of the bottom and opening.
        depth: extent along y.
        height: wall height (bottom to rim).
        handle_width: horizontal span of each handle loop's inner edge.
        handle_height: how far the handle loop rises above the rim.
        opening: rim depth as a fraction of the bottom's depth: the long walls lean inwards
            so that at rest the opening is a slit of depth ``opening * depth`` which hides
            the bag's inside; pulling the handles apart opens it.
        opening_width: rim width as a fraction of the bottom's width: the end walls lean in
            too, so that the slit cannot be looked along from the camera's side.
        spacing: target edge length of the cloth grid; sets the resolution.
        flap: length of a cloth flap hinged on the right wall's rim and lying over the mouth
            towards the left wall and beyond it; the right handle then stands on the flap's
            free edge instead of the right wall (0: no flap, task v0's tote).
        flap_rise: how much the flap rises from its hinge to its free edge, so that it
            clears the left wall's rim.
        lid: a lid instead of the flap (``flap`` must then be 0), task v3's tote (its
            geometry here is v3's; the other layouts measured as candidates are in
            ``docs/task-calibration.md``, "Task v3"): the left wall rises
            ``lid_hinge_height`` above the rim, and from that strip's top a cloth lid runs
            over the mouth, descending to
            ``lid_front_height`` above the right wall's rim at its free edge,
            ``lid_overhang`` beyond that rim, and widening by ``lid_flare`` (a fraction of
            the rim's width) so that it covers the slit's ends. Both lips then lie under the
            lid, which a side view must look through to see them.
        lid_hinge_height, lid_overhang, lid_front_height, lid_flare: the lid's geometry
            (units; ``lid_flare`` a fraction; ``lid_front_height`` may be negative).
        The world holds the right wall's rim within ``handle_width / 2`` of its middle
        (the front lip clamped: the *left* anchor set), and the EE's handle stands on the
        lid's free edge. (Other clamps, a low front wall and an EE tab were measured as
        candidates with variants of this generator; ``docs/task-calibration.md``.)
    """

    width: float = 2.0
    depth: float = 1.0
    height: float = 1.0
    handle_width: float = 0.67
    handle_height: float = 0.5
    opening: float = 0.2
    opening_width: float = 0.6
    spacing: float = 1.0 / 6.0
    flap: float = 0.0
    flap_rise: float = 0.08
    lid: bool = False
    lid_hinge_height: float = 0.5
    lid_overhang: float = 0.12
    lid_front_height: float = 0.05
    lid_flare: float = 0.3

    def __post_init__(self) -> None:
        for name in (
            "width", "depth", "height", "handle_width", "handle_height", "opening",
            "opening_width", "spacing",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"BagShape.{name} must be a positive finite number, got {v!r}")
        for name in ("flap", "flap_rise", "lid_hinge_height", "lid_overhang", "lid_flare"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"BagShape.{name} must be a non-negative finite number, "
                                 f"got {v!r}")
        if self.opening > 1.0 or self.opening_width > 1.0:
            raise ValueError("BagShape.opening and opening_width must be in (0, 1]")
        if not (isinstance(self.lid_front_height, int | float)
                and abs(self.lid_front_height) <= self.height):
            raise ValueError("BagShape.lid_front_height must be a number within +-height, got "
                             f"{self.lid_front_height!r}")
        if not isinstance(self.lid, bool):
            raise ValueError(f"BagShape.lid must be True or False, got {self.lid!r}")
        if self.lid and self.flap > 0:
            raise ValueError("BagShape: a tote has a flap or a lid, not both")
        if self.handle_width >= self.opening_width * self.width - 2 * self.spacing:
            raise ValueError("BagShape.handle_width must leave room on the wall for its feet")


@dataclass(frozen=True)
class BagMesh:
    """A triangle mesh of a tote with its structure of interest.

    Attributes:
        vertices: ``(V, 3)`` rest positions, bag frame.
        faces: ``(F, 3)`` vertex indices (0-based), counter-clockwise seen from outside.
        rim: ``(N,)`` vertex indices of the opening rim, ordered around the loop (the SOI).
        left_handle: vertex indices anchored to the world (the pinned handle's top).
        right_handle: vertex indices anchored to the end-effector.
        source: ``"generated"`` or the OBJ path.
    """

    vertices: np.ndarray
    faces: np.ndarray
    rim: np.ndarray
    left_handle: np.ndarray
    right_handle: np.ndarray
    source: str = "generated"
    meta: dict = field(default_factory=dict)

    @property
    def num_nodes(self) -> int:
        return int(self.vertices.shape[0])

    def edges(self) -> np.ndarray:
        """``(E, 2)`` unique undirected edges of the triangles."""
        return _unique_edges(self.faces)


def _edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(E, 2)`` unique undirected edges and ``(E,)`` how many triangles use each."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    return np.unique(np.sort(e, axis=1), axis=0, return_counts=True)


def _unique_edges(faces: np.ndarray) -> np.ndarray:
    return _edge_counts(faces)[0]


def generate_bag(shape: BagShape | None = None) -> BagMesh:
    """Generate a tote: a rectangular bottom, four walls and two handle loops.

    The walls are a band of ``nu`` vertices around the perimeter and ``nv`` rows up; the top
    row is the rim. Each handle is a strip of quads whose two edges are arches from the rim
    on the middle of a long wall; the three top vertices of each arch's outer edge and
    inner edge form the handle's anchor set.

    Args:
        shape: the parametric shape (defaults to :class:`BagShape`'s training shape).

    Returns:
        The mesh, with rim and handle vertex indices.
    """
    shape = shape or BagShape()
    s = shape.spacing
    nx = max(2, round(shape.width / s))  # intervals along x
    ny = max(2, round(shape.depth / s))
    nz = max(2, round(shape.height / s))
    W, D, H = shape.width, shape.depth, shape.height
    xs = np.linspace(-W / 2, W / 2, nx + 1)
    ys = np.linspace(-D / 2, D / 2, ny + 1)
    zs = np.linspace(0.0, H, nz + 1)

    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []

    # Bottom grid (nx+1) x (ny+1); index b(i, j).
    bottom = np.empty((nx + 1, ny + 1), dtype=int)
    for i in range(nx + 1):
        for j in range(ny + 1):
            bottom[i, j] = len(verts)
            verts.append((xs[i], ys[j], 0.0))
    for i in range(nx):
        for j in range(ny):
            a, b, c, d = bottom[i, j], bottom[i + 1, j], bottom[i + 1, j + 1], bottom[i, j + 1]
            # Bottom faces point down (outside is -z): clockwise seen from above.
            if (i + j) % 2 == 0:
                faces += [(a, c, b), (a, d, c)]
            else:
                faces += [(a, d, b), (b, d, c)]

    # Perimeter loop of the bottom, counter-clockwise seen from above, starting at (-W/2,-D/2).
    perim: list[tuple[int, int]] = []
    perim += [(i, 0) for i in range(nx)]
    perim += [(nx, j) for j in range(ny)]
    perim += [(i, ny) for i in range(nx, 0, -1)]
    perim += [(0, j) for j in range(ny, 0, -1)]
    nu = len(perim)
    wall = np.empty((nz + 1, nu), dtype=int)
    for k, (i, j) in enumerate(perim):
        wall[0, k] = bottom[i, j]
    for r in range(1, nz + 1):
        for k, (i, j) in enumerate(perim):
            wall[r, k] = len(verts)
            # The long walls lean in linearly from depth D at the bottom to opening * D.
            taper = 1.0 - (1.0 - shape.opening) * zs[r] / H
            taper_x = 1.0 - (1.0 - shape.opening_width) * zs[r] / H
            verts.append((xs[i] * taper_x, ys[j] * taper, zs[r]))
    for r in range(nz):
        for k in range(nu):
            k2 = (k + 1) % nu
            a, b, c, d = wall[r, k], wall[r, k2], wall[r + 1, k2], wall[r + 1, k]
            # Outward normals: perimeter runs CCW from above, so (a, b, c) faces outwards.
            if (r + k) % 2 == 0:
                faces += [(a, b, c), (a, c, d)]
            else:
                faces += [(a, b, d), (b, c, d)]
    rim = wall[nz].copy()

    # Rim vertices of each long wall, sorted by x: y = -D/2 (left) and y = +D/2 (right).
    def wall_rim(j_wall: int) -> list[int]:
        ks = sorted((k for k, (_, j) in enumerate(perim) if j == j_wall),
                    key=lambda k: xs[perim[k][0]])
        return [int(wall[nz, k]) for k in ks]

    left_edge = wall_rim(0)
    right_edge = wall_rim(ny)
    flap_edge: list[int] | None = None
    if shape.flap > 0:
        # The flap: a cloth panel hinged on the right wall's rim, lying over the mouth towards
        # -y and a little beyond the left wall, rising slightly so that it clears the far rim.
        nf = max(2, round(shape.flap / s))
        prev = right_edge
        y0 = float(verts[right_edge[0]][1])
        xs_edge = [float(verts[i][0]) for i in right_edge]
        for q in range(1, nf + 1):
            row = []
            for x in xs_edge:
                row.append(len(verts))
                verts.append((x, y0 - shape.flap * q / nf, H + shape.flap_rise * q / nf))
            for i in range(len(row) - 1):
                a, b, c, d = prev[i], prev[i + 1], row[i + 1], row[i]
                # Outside (+z) faces counter-clockwise seen from above.
                if (i + q) % 2 == 0:
                    faces += [(a, c, b), (a, d, c)]
                else:
                    faces += [(a, d, b), (b, d, c)]
            prev = row
        flap_edge = prev

    if shape.lid:
        # The lid (a task-v3 candidate): a strip raises the left wall's rim to the hinge, and
        # the lid runs from there over the mouth, down to just above the right wall's rim
        # and beyond it. A side view's ray to either lip must then pass through the lid,
        # more than the visibility tolerance in front of it (davs.perception), where a
        # flap hinged on a lip leaves that lip on the silhouette.
        hinge = []
        for i in left_edge:
            x, y, z = verts[i]
            hinge.append(len(verts))
            verts.append((x, y, z + shape.lid_hinge_height))
        _add_strip(faces, left_edge, hinge, flip=True)
        y0 = float(verts[left_edge[0]][1])
        y1 = float(verts[right_edge[0]][1]) + shape.lid_overhang
        z0 = H + shape.lid_hinge_height
        z1 = float(verts[right_edge[0]][2]) + shape.lid_front_height
        nl = max(2, round((y1 - y0) / s))
        xs_edge = [float(verts[i][0]) for i in left_edge]
        prev = hinge
        for q in range(1, nl + 1):
            f = q / nl
            row = []
            for x in xs_edge:
                row.append(len(verts))
                verts.append((x * (1.0 + shape.lid_flare * f), y0 + (y1 - y0) * f,
                              z0 + (z1 - z0) * f))
            _add_strip(faces, prev, row, flip=bool(q % 2))
            prev = row
        hw = shape.handle_width / 2
        clamp = np.array([i for i in right_edge if abs(verts[i][0]) <= hw + 1e-9], dtype=int)
        handles = [clamp, _add_handle(verts, faces, prev, shape, +1)]
    else:
        handles = []
        for side, edge in ((-1, left_edge),
                           (+1, flap_edge if flap_edge is not None else right_edge)):
            handles.append(_add_handle(verts, faces, edge, shape, side))

    return BagMesh(
        vertices=np.asarray(verts, dtype=float),
        faces=np.asarray(faces, dtype=int),
        rim=rim,
        left_handle=handles[0],
        right_handle=handles[1],
        source="generated",
        meta={"shape": shape},
    )


def _add_strip(faces: list, a_row: list[int], b_row: list[int], flip: bool) -> None:
    """Triangulate the quads between two vertex rows of equal length (alternating diagonals,
    as the walls); ``flip`` reverses the winding."""
    for i in range(len(a_row) - 1):
        a, b, c, d = a_row[i], a_row[i + 1], b_row[i + 1], b_row[i]
        tri = [(a, b, c), (a, c, d)] if i % 2 == 0 else [(a, b, d), (b, c, d)]
        faces += [(t[0], t[2], t[1]) for t in tri] if flip else tri


def _add_handle(verts: list, faces: list, edge: list[int], shape: BagShape, side: int
                ) -> np.ndarray:
    """Add a handle loop standing on ``edge`` (vertex ids sorted by x, all at one y and z).

    The loop is a strip of quads between two half-ellipse arches in the plane of the edge:
    the inner arch spans ``handle_width`` around x = 0, the outer one the next edge vertex
    further out on each side. Returns the anchor set: the three top vertices of each arch.
    """
    s = shape.spacing
    ex = np.array([verts[i][0] for i in edge])
    y = float(verts[edge[0]][1])
    z0 = float(verts[edge[0]][2])
    hw = shape.handle_width / 2
    il = int(np.argmin(np.abs(ex + hw)))
    ir = int(np.argmin(np.abs(ex - hw)))
    inner_l, inner_r, outer_l, outer_r = edge[il], edge[ir], edge[il - 1], edge[ir + 1]
    x_il, x_ir, x_ol, x_or = ex[il], ex[ir], ex[il - 1], ex[ir + 1]
    # Arch samples: half-ellipse, enough points that edges are ~spacing long.
    n_arch = max(5, round(math.pi * (shape.handle_width / 2 + shape.handle_height) / 2 / s))
    t = np.linspace(math.pi, 0.0, n_arch + 1)[1:-1]  # interior points, left to right
    inner_pts = [(0.5 * (x_il + x_ir) + 0.5 * (x_ir - x_il) * math.cos(a), y,
                  z0 + shape.handle_height * math.sin(a)) for a in t]
    outer_pts = [(0.5 * (x_ol + x_or) + 0.5 * (x_or - x_ol) * math.cos(a), y,
                  z0 + (shape.handle_height + s) * math.sin(a)) for a in t]
    inner_idx = [inner_l] + [len(verts) + q for q in range(len(inner_pts))] + [inner_r]
    verts += inner_pts
    outer_idx = [outer_l] + [len(verts) + q for q in range(len(outer_pts))] + [outer_r]
    verts += outer_pts
    for q in range(len(inner_idx) - 1):
        a, b = outer_idx[q], outer_idx[q + 1]
        c, d = inner_idx[q + 1], inner_idx[q]
        if side > 0:
            faces += [(a, b, c), (a, c, d)]
        else:
            faces += [(a, c, b), (a, d, c)]
    mid = len(inner_idx) // 2
    top = [inner_idx[mid - 1], inner_idx[mid], inner_idx[mid + 1],
           outer_idx[mid - 1], outer_idx[mid], outer_idx[mid + 1]]
    return np.array(sorted(set(top)), dtype=int)


def rotate_z_quarter(mesh: BagMesh) -> BagMesh:
    """The mesh turned by -90 deg about z: bag-frame ``(x, y)`` becomes world ``(y, -x)``.

    The scene uses this so that the slit-shaped mouth runs along world y, across the
    camera's line of sight from the +x side, with the right (EE) handle on the near (+x)
    wall and the left (pinned) handle on the far (-x) wall.
    """
    v = mesh.vertices
    rotated = np.stack([v[:, 1], -v[:, 0], v[:, 2]], axis=1)
    return BagMesh(rotated, mesh.faces, mesh.rim, mesh.left_handle, mesh.right_handle,
                   mesh.source, dict(mesh.meta))


def write_obj(mesh: BagMesh, path: str | os.PathLike) -> None:
    """Write ``mesh`` as a Wavefront OBJ (vertex order preserved, 1-based faces)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    with open(path, "w") as fh:
        fh.write("# davs generated tote\n" + "\n".join(lines) + "\n")


def _read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    try:
        with open(path) as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"bag mesh {str(path)!r} is unreadable: {exc}") from exc
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            if parts[0] == "v":
                verts.append([float(v) for v in parts[1:4]])
                if len(verts[-1]) != 3:
                    raise ValueError("vertex needs 3 coordinates")
            elif parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                if len(idx) < 3:
                    raise ValueError("face needs at least 3 vertices")
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                for q in range(1, len(idx) - 1):  # fan-triangulate polygons
                    faces.append([idx[0], idx[q], idx[q + 1]])
        except ValueError as exc:
            raise ValueError(f"bag mesh {str(path)!r} line {lineno} is malformed: {exc}") from exc
    if not verts:
        raise ValueError(f"bag mesh {str(path)!r} has no vertices")
    if not faces:
        raise ValueError(f"bag mesh {str(path)!r} has no faces")
    v = np.asarray(verts, dtype=float)
    f = np.asarray(faces, dtype=int)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"bag mesh {str(path)!r} has non-finite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"bag mesh {str(path)!r} has a face index out of range")
    return v, f


def _boundary_loops(faces: np.ndarray) -> list[list[int]]:
    """Boundary loops (edges used by exactly one triangle), each as an ordered vertex list."""
    count: dict[tuple[int, int], int] = defaultdict(int)
    for a, b, c in faces:
        for u, w in ((a, b), (b, c), (c, a)):
            count[(min(u, w), max(u, w))] += 1
    adj: dict[int, list[int]] = defaultdict(list)
    for (u, w), n in count.items():
        if n == 1:
            adj[u].append(w)
            adj[w].append(u)
    loops: list[list[int]] = []
    seen: set[int] = set()
    for start in sorted(adj):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        prev, cur = -1, start
        while True:
            nxt = [n for n in adj[cur] if n != prev and (n not in seen or n == start)]
            if not nxt:
                break
            n = nxt[0]
            if n == start:
                break
            loop.append(n)
            seen.add(n)
            prev, cur = cur, n
        if len(loop) >= 3:
            loops.append(loop)
    return loops


def _bridge_gaps(
    loop: list[int], low: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """Drop loop vertices not in ``low`` and bridge each gap by a shortest low path."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    keep = [i for i in loop if low[i]]
    if len(keep) == len(loop) or len(keep) < 2:
        return np.array(keep, dtype=int)
    e = _unique_edges(faces)
    e = e[low[e[:, 0]] & low[e[:, 1]]]
    # Edge length plus a penalty on dropping below the rim: the bridge follows the rim
    # height rather than cutting across a short, tapered wall.
    z_rim = float(np.quantile(vertices[loop, 2], 0.2))
    drop = np.maximum(0.0, z_rim - 0.5 * (vertices[e[:, 0], 2] + vertices[e[:, 1], 2]))
    w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1) + 10.0 * drop + 1e-12
    n = len(vertices)
    graph = coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                       shape=(n, n)).tocsr()
    out: list[int] = []
    m = len(loop)
    for k in range(m):
        a = loop[k]
        if not low[a]:
            continue
        out.append(a)
        if low[loop[(k + 1) % m]]:
            continue
        # find the next kept vertex after the gap
        j = (k + 1) % m
        while not low[loop[j]]:
            j = (j + 1) % m
        b = loop[j]
        _, pred = dijkstra(graph, indices=a, return_predecessors=True)
        if pred[b] < 0:
            continue  # no low path: leave the gap
        path = []
        v = pred[b]
        while v != a and v >= 0:
            path.append(int(v))
            v = pred[v]
        out.extend(reversed(path))
    # a vertex may appear twice if paths touch the loop; keep first occurrences
    seen: set[int] = set()
    uniq = [v for v in out if not (v in seen or seen.add(v))]
    return np.array(uniq, dtype=int)


def find_rim_and_handles(
    vertices: np.ndarray, faces: np.ndarray, handle_margin: float = 0.1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Find the opening rim and the two handles of a tote mesh (z up).

    Rule (documented in the README):
      1. Take the boundary loops of the mesh (edges used by one triangle); the opening is the
         loop of greatest length.
      2. Handle flaps: with ``z_rim`` the 20 % quantile of that loop's vertex heights and ``h`` the
         mesh's height, loop vertices higher than ``z_rim + handle_margin * h`` belong to
         handle flaps and are removed. Each gap this leaves is bridged by the shortest mesh
         path between its two ends through vertices below that height (edge weight:
         length plus 10 x its drop below ``z_rim``) - on a tote, the stretch of rim under
         the handle. The result, in loop order, is the rim.
      3. Handles: all mesh vertices higher than that threshold, split by the sign of their
         coordinate along the mesh's horizontal axis of least extent (the depth axis, through
         the mesh's horizontal centre); in each group the vertices within 10 % of ``h`` of
         the group's top form the anchor set. Negative side = left handle.

    Args:
        vertices: ``(V, 3)`` mesh vertices, bag frame (z up).
        faces: ``(F, 3)`` triangles.
        handle_margin: fraction of the mesh height above the rim's 20 % height quantile
            that marks a handle.

    Returns:
        ``(rim, left_handle, right_handle)`` vertex index arrays.

    Raises:
        ValueError: no boundary loop, a rim of fewer than 8 vertices, or no handles on both
            sides.
    """
    loops = _boundary_loops(faces)
    if not loops:
        raise ValueError("bag mesh has no boundary loop (a closed surface has no opening)")

    def loop_len(loop: list[int]) -> float:
        p = vertices[loop]
        return float(np.sum(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1)))

    opening = max(loops, key=loop_len)
    h = float(np.ptp(vertices[:, 2]))
    if h <= 0:
        raise ValueError("bag mesh is flat (zero height)")
    # A low quantile, not the median: on small totes the handle arches can hold most of
    # the loop's vertices.
    z_rim = float(np.quantile(vertices[opening, 2], 0.2))
    thresh = z_rim + handle_margin * h
    low = vertices[:, 2] <= thresh
    rim = _bridge_gaps(opening, low, vertices, faces)
    if len(rim) < 8:
        raise ValueError(f"bag mesh opening rim has only {len(rim)} vertices (need >= 8)")
    high = np.flatnonzero(vertices[:, 2] > thresh)
    centre = 0.5 * (vertices[:, :2].min(axis=0) + vertices[:, :2].max(axis=0))
    extent = np.ptp(vertices[:, :2], axis=0)
    axis = int(np.argmin(extent))
    groups = []
    for sign in (-1, 1):
        g = high[sign * (vertices[high, axis] - centre[axis]) > 0]
        if len(g) == 0:
            raise ValueError(
                "bag mesh has no handle on the "
                + ("left (-)" if sign < 0 else "right (+)")
                + f" side of its depth axis (no vertices above z = {thresh:.3f})"
            )
        top = vertices[g, 2].max()
        groups.append(g[vertices[g, 2] >= top - 0.1 * h])
    return rim, groups[0], groups[1]


def normalize_pose(vertices: np.ndarray) -> np.ndarray:
    """Put a tote into the bag frame: depth along y, centred on the z axis, bottom at z = 0.

    Args:
        vertices: ``(V, 3)`` mesh vertices, z up, any horizontal orientation and offset.

    Returns:
        ``(V, 3)`` vertices turned by 90 deg about z if the mesh's x extent is the smaller
        one (so that the handles, on the long walls, face -y and +y), with the horizontal
        bounding-box centre at the origin and the lowest vertex at z = 0. The scale is kept.
    """
    v = np.asarray(vertices, dtype=float).copy()
    ext = np.ptp(v[:, :2], axis=0)
    if ext[0] < ext[1]:
        v = np.stack([v[:, 1], -v[:, 0], v[:, 2]], axis=1)
    centre = 0.5 * (v[:, :2].min(axis=0) + v[:, :2].max(axis=0))
    v[:, :2] -= centre
    v[:, 2] -= v[:, 2].min()
    return v


def check_cloth_mesh(vertices: np.ndarray, faces: np.ndarray) -> None:
    """Refuse a triangle mesh that the mass-spring cloth cannot simulate.

    Tolerances are relative to the bounding-box diagonal ``d``: vertices closer than
    ``1e-6 d`` coincide, a triangle with area below ``1e-12 d^2`` has zero area.

    Args:
        vertices: ``(V, 3)`` vertex positions, any frame.
        faces: ``(F, 3)`` vertex indices of the triangles.

    Raises:
        ValueError: naming the first defect found - a triangle that uses a vertex twice,
            coincident (duplicate) vertices, zero-area triangles, edges shared by more than
            two triangles (non-manifold), or vertices that no triangle uses.
    """
    from scipy.spatial import cKDTree

    rep = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    if rep.any():
        k = int(np.flatnonzero(rep)[0])
        raise ValueError(f"{int(rep.sum())} degenerate triangles use a vertex twice "
                         f"(e.g. face {k}: vertices {faces[k].tolist()})")
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    if diag <= 0:
        raise ValueError("all vertices coincide")
    pairs = cKDTree(vertices).query_pairs(1e-6 * diag, output_type="ndarray")
    if len(pairs):
        edges, _ = _edge_counts(faces)
        edge_set = {(int(a), int(b)) for a, b in edges}
        joined = sum((int(min(a, b)), int(max(a, b))) in edge_set for a, b in pairs)
        a, b = sorted(int(x) for x in pairs[0])
        # A joined pair is a zero-length rest edge: its stretch ratio is infinite as soon as
        # the two nodes move apart (the "edge stretch inf" a scene build then reports).
        why = []
        if joined:
            why.append(f"{joined} joined by a zero-length edge, whose stretch ratio would be "
                       f"infinite")
        if joined < len(pairs):
            why.append(f"{len(pairs) - joined} not joined, a seam the cloth would come apart at")
        raise ValueError(f"{len(pairs)} pairs of duplicate (coincident) vertices, e.g. {a} and "
                         f"{b} ({'; '.join(why)}); weld them before loading")
    p0, p1, p2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1)
    flat = area < 1e-12 * diag**2
    if flat.any():
        k = int(np.flatnonzero(flat)[0])
        raise ValueError(f"{int(flat.sum())} zero-area triangles (e.g. face {k}: vertices "
                         f"{faces[k].tolist()})")
    edges, counts = _edge_counts(faces)
    over = counts > 2
    if over.any():
        a, b = edges[np.flatnonzero(over)[0]].tolist()
        raise ValueError(f"{int(over.sum())} edges shared by more than two triangles "
                         f"(non-manifold, e.g. the edge {a}-{b})")
    unused = np.setdiff1d(np.arange(len(vertices)), faces.ravel())
    if len(unused):
        raise ValueError(f"{len(unused)} vertices used by no triangle (e.g. vertex "
                         f"{int(unused[0])})")


def _simplify(vertices: np.ndarray, faces: np.ndarray, max_nodes: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge collapse down to at most ``max_nodes`` nodes, every border vertex kept.

    Raises:
        ValueError: the border alone needs more nodes, or the budget is not reached.
    """
    import fast_simplification

    edges, counts = _edge_counts(faces)
    n_border = len(np.unique(edges[counts == 1]))
    if n_border >= max_nodes:
        raise ValueError(f"it cannot be simplified to {max_nodes} nodes: its boundary loops "
                         f"alone have {n_border} vertices, all of which are kept")
    # Target in triangles: on a surface with boundary, V ~ F/2 + B/2 (Euler); aim a little
    # below and tighten until the node count fits.
    target = 2 * max_nodes - n_border - 8
    n_out = len(vertices)
    for _ in range(6):
        if target < 4:
            break
        pv, pf = fast_simplification.simplify(
            vertices, faces, target_count=min(target, len(faces) - 1), preserve_border=True
        )
        n_out = len(pv)
        if n_out <= max_nodes:
            return np.asarray(pv, dtype=float), np.asarray(pf, dtype=int)
        target -= 2 * (n_out - max_nodes) + 8
    raise ValueError(f"it could not be simplified to {max_nodes} nodes (got {n_out})")


def _loop_length(vertices: np.ndarray, loop: np.ndarray) -> float:
    q = vertices[loop]
    return float(np.sum(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)))


def load_bag_obj(path: str | os.PathLike, max_nodes: int = MAX_NODES) -> BagMesh:
    """Load an OBJ tote and find its rim and handles (see :func:`find_rim_and_handles`).

    The mesh is first put into the bag frame by :func:`normalize_pose` (z must be up; the
    scale is kept, so a tote should be about 2 units wide like the DEDO totes: the largest
    side of its bounding box must lie in :data:`EXTENT_RANGE`). A mesh with
    more than ``max_nodes`` nodes is simplified to at most ``max_nodes`` (quadric edge
    collapse, boundary loops kept vertex for vertex; see the module header), logged at INFO
    level; the checks then run again on the result, and the rim and handles found on it must
    match those of the original (rim length within 5 %, each handle's anchor centre within
    5 % of the mesh height).

    Args:
        path: the OBJ file (z up).
        max_nodes: node budget.

    Returns:
        The mesh; ``meta["simplified_from_nodes"]`` holds the original node count if it was
        simplified.

    Raises:
        ValueError: naming the file and the reason: unreadable or malformed file, a size
            outside :data:`EXTENT_RANGE`, a defect the cloth cannot simulate
            (:func:`check_cloth_mesh`), no usable opening or
            handles, or a mesh that cannot be brought within the budget.
    """
    if isinstance(max_nodes, bool) or not isinstance(max_nodes, int) or max_nodes < 8:
        raise ValueError(f"max_nodes must be an integer >= 8, got {max_nodes!r}")
    where = f"bag mesh {str(path)!r}"
    v, f = _read_obj(path)
    v = normalize_pose(v)
    # The cloth checks below are scale-free (tolerances relative to the mesh's size), so the
    # scale is checked here; see EXTENT_RANGE.
    extent = float(np.max(np.ptp(v, axis=0)))
    lo, hi = EXTENT_RANGE
    if not lo <= extent <= hi:
        raise ValueError(f"{where}: extent {extent:.3g} units (the largest side of its "
                         f"bounding box) is outside [{lo:g}, {hi:g}]; the totes are about 2 "
                         f"units wide: scale it")
    try:
        check_cloth_mesh(v, f)
        rim, left, right = find_rim_and_handles(v, f)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc
    meta: dict = {}
    if len(v) > max_nodes:
        n0 = len(v)
        try:
            sv, sf = _simplify(v, f, max_nodes)
            check_cloth_mesh(sv, sf)
            s_rim, s_left, s_right = find_rim_and_handles(sv, sf)
        except ValueError as exc:
            raise ValueError(f"{where} has {n0} nodes, more than the limit of {max_nodes}, "
                             f"and after simplification: {exc}") from exc
        h = float(np.ptp(v[:, 2]))
        len0, len1 = _loop_length(v, rim), _loop_length(sv, s_rim)
        if abs(len1 - len0) > 0.05 * len0:
            raise ValueError(f"{where}: simplification to {len(sv)} nodes changed the rim's "
                             f"length from {len0:.3f} to {len1:.3f}")
        for name, a, b in (("left", left, s_left), ("right", right, s_right)):
            shift = float(np.linalg.norm(v[a].mean(axis=0) - sv[b].mean(axis=0)))
            if shift > 0.05 * h:
                raise ValueError(f"{where}: simplification to {len(sv)} nodes moved the "
                                 f"{name} handle by {shift:.3f}")
        log.info("%s: simplified from %d to %d nodes (limit %d), boundary loops kept",
                 where, n0, len(sv), max_nodes)
        v, f, rim, left, right = sv, sf, s_rim, s_left, s_right
        meta["simplified_from_nodes"] = n0
    return BagMesh(v, f, rim, left, right, source=str(path), meta=meta)


#: height and depth scale factors of the unseen-shape grid (6 x 6 = 36 shapes; 1.0 left out)
UNSEEN_SCALES = (0.5, 0.64, 0.78, 0.92, 1.06, 1.2)


def training_shape() -> BagShape:
    """The one shape used for training."""
    return BagShape()


def unseen_shapes() -> list[BagShape]:
    """The 36 held-out shapes: a 6 x 6 grid of height and depth scales of the training tote.

    Scales are :data:`UNSEEN_SCALES` (none is 1.0). As further variation, the opening
    fraction alternates between 0.15 and 0.28 over the grid and the width between 1.8 and
    2.2 (by row), so no unseen shape equals the training shape in any single dimension pair.
    """
    base = training_shape()
    out = []
    for i, hs in enumerate(UNSEEN_SCALES):
        for j, ds in enumerate(UNSEEN_SCALES):
            out.append(
                BagShape(
                    width=base.width * (0.9 if i % 2 == 0 else 1.1),
                    depth=base.depth * ds,
                    height=base.height * hs,
                    handle_width=base.handle_width,
                    handle_height=base.handle_height,
                    opening=0.15 if (i + j) % 2 == 0 else 0.28,
                    opening_width=base.opening_width,
                    spacing=base.spacing,
                )
            )
    return out
