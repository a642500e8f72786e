"""Paint for the sim backend of :mod:`davs.real`: a green rim on a cloth-coloured bag.

The sim env draws the whole tote green; a real bag (the paper's) is cloth with a green
band on its opening rim. :class:`RimPaint` recolours a :class:`~davs.sim.scene.BagScene`'s
tote and lays visual-only green spheres (no collision shape, no mass: the physics does not
see them) along the rim loop, moved with the cloth before every render. The spheres stand
proud of the cloth by at most their radius, which is part of the SOI error the deploy
measures.

Only this package imports pybullet.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pybullet as p

from davs.sim.scene import BagScene

__all__ = ["BAG_CLOTH_RGBA", "RIM_RGBA", "RimPaint"]

#: the paper's colours: a green rim; the rest of the tote a beige cloth (not green, not blue)
RIM_RGBA = (0.1, 0.75, 0.2, 1.0)
BAG_CLOTH_RGBA = (0.72, 0.66, 0.55, 1.0)


class RimPaint:
    """Green spheres along a scene's rim loop (call :meth:`attach` after each scene load).

    Args:
        scene: the scene to paint.
        radius: sphere radius (units).
        per_edge: spheres per rim edge (the loop is closed).
    """

    def __init__(self, scene: BagScene, radius: float = 0.015, per_edge: int = 4) -> None:
        self.scene, self.radius, self.per_edge = scene, float(radius), int(per_edge)
        self.ids: list[int] = []

    def attach(self) -> None:
        """Recolour the tote and create the spheres in the scene's current world."""
        sc, c = self.scene, self.scene.client
        p.changeVisualShape(sc.bag_id, -1, rgbaColor=list(BAG_CLOTH_RGBA), physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=self.radius, rgbaColor=list(RIM_RGBA),
                                  physicsClientId=c)
        pts = self.points()
        ids = p.createMultiBody(0, -1, vis, batchPositions=pts.tolist(), physicsClientId=c)
        self.ids = list(ids) if isinstance(ids, list | tuple) else [ids]

    def points(self) -> np.ndarray:
        """``(K, 3)`` the spheres' centres on the rim loop now (PyBullet world frame)."""
        rim = self.scene.bag_nodes_world()[self.scene.mesh.rim]
        nxt = np.roll(rim, -1, axis=0)
        f = np.arange(self.per_edge) / self.per_edge
        return (rim[:, None, :] + f[None, :, None] * (nxt - rim)[:, None, :]).reshape(-1, 3)

    def update(self) -> None:
        """Move the spheres to the cloth's rim now."""
        c = self.scene.client
        for i, q in zip(self.ids, self.points(), strict=True):
            p.resetBasePositionAndOrientation(i, q.tolist(), [0, 0, 0, 1], physicsClientId=c)

    def remove(self) -> None:
        """Remove the spheres from the scene (for good)."""
        for i in self.ids:
            p.removeBody(i, physicsClientId=self.scene.client)
        self.ids = []

    @contextlib.contextmanager
    def hidden(self) -> Iterator[None]:
        """Move the spheres far below the floor (for renders that must not see them)."""
        c = self.scene.client
        for i in self.ids:
            p.resetBasePositionAndOrientation(i, [0, 0, -100.0], [0, 0, 0, 1],
                                              physicsClientId=c)
        try:
            yield
        finally:
            self.update()


class TexturedPlane:
    """A visual-only textured rectangle (e.g. a printed calibration board) in a scene.

    The image's pixel ``(col, row)`` edge grid spans the rectangle: its top-left image corner
    at the plane frame's origin, columns along +x (``width``), rows along +y (``height``).
    Both faces are drawn.

    Args:
        scene: the scene.
        image: ``(H, W)`` or ``(H, W, 3)`` uint8 texture.
        width, height: the rectangle's size (units).
        pose: ``(4, 4)`` plane frame -> PyBullet world.
        path: where to write the texture PNG (PyBullet loads textures from files).
    """

    def __init__(self, scene: BagScene, image: np.ndarray, width: float, height: float,
                 pose: np.ndarray, path: str) -> None:
        import cv2

        self.scene = scene
        img = np.asarray(image, dtype=np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        if not cv2.imwrite(path, img[..., ::-1]):
            raise OSError(f"cannot write the texture {path}")
        c = scene.client
        local = np.array([[0, 0, 0], [width, 0, 0], [width, height, 0], [0, height, 0]],
                         dtype=float)
        pts = local @ np.asarray(pose)[:3, :3].T + np.asarray(pose)[:3, 3]
        # TinyRenderer reads textures bottom row first: v = 1 is the image's top row.
        uvs = [[0, 1], [1, 1], [1, 0], [0, 0]]
        n = (np.asarray(pose)[:3, 2]).tolist()
        # Two copies of the vertices so each face has its own normal (front and back).
        vis = p.createVisualShape(p.GEOM_MESH, vertices=pts.tolist() * 2,
                                  indices=[0, 1, 2, 0, 2, 3, 4, 6, 5, 4, 7, 6],
                                  uvs=uvs * 2, normals=[n] * 4 + [[-v for v in n]] * 4,
                                  physicsClientId=c)
        self.body = p.createMultiBody(0, -1, vis, physicsClientId=c)
        tex = p.loadTexture(path, physicsClientId=c)
        p.changeVisualShape(self.body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                            physicsClientId=c)


def clear_scene(scene: BagScene, keep: tuple[int, ...]) -> None:
    """Remove every body but the floor (body 0) and ``keep``: an empty table for a
    calibration. The scene cannot be stepped or painted afterwards."""
    c = scene.client
    ids = [p.getBodyUniqueId(i, physicsClientId=c) for i in range(p.getNumBodies(
        physicsClientId=c))]
    for b in ids:
        if b != 0 and b not in keep:
            p.removeBody(b, physicsClientId=c)
