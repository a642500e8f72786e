"""The speed reference of ``davs bench env``: one action of a DEDO-style tote.

DEDO (Antonova et al., the suite whose totes the paper's 36 unseen shapes were adapted from)
simulates its totes with PyBullet's deformable world and the settings below, taken from its
``load_deform_object`` / ``reset_bullet`` and the ``HangBag`` totes' presets:

* ``RESET_USE_DEFORMABLE_WORLD``, gravity -9.8, 500 Hz, 8 physics steps per action, a
  ``plane.urdf`` floor, ``sparseSdfVoxelSize=0.25``;
* ``loadSoftBody``: mass 1, scale 1, elastic stiffness 50, damping 0.1, bending 1, friction 0,
  PyBullet's default collision margin, ``springDampingAllDirections=1``,
  ``useFaceContact=1``, mass-spring with bending springs, no Neo-Hookean, no self-collision
  (DEDO's totes set ``disable_self_collision``);
* two anchors (small rigid spheres) holding the handles, velocity-commanded by a force each
  physics step, and the mesh read back once per action (DEDO's reward does).

DEDO's own meshes are not available here, so the tote is one of ours generated at the
resolution of DEDO's totes (1277-1317 nodes; :data:`DEDO_TOTE_NODES`) and hung in the air
from its two handles. The reference is a physics-only step: no camera, as DEDO's default
observation is the anchors' state.

Only this package imports pybullet.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from davs.sim.bag_mesh import BagShape, generate_bag, write_obj

__all__ = ["DEDO_TOTE_NODES", "DedoStepResult", "dedo_tote_step"]

#: node count of the smallest DEDO tote (the issue's figure; DEDO's totes have 1277-1317)
DEDO_TOTE_NODES = 1277
#: grid spacings tried for the generated tote; the one nearest DEDO_TOTE_NODES is used
_SPACINGS = np.linspace(0.078, 0.084, 13)
_ANCHOR_MASS = 0.1


@dataclass(frozen=True)
class DedoStepResult:
    """One measurement of the reference.

    Attributes:
        nodes: cloth nodes of the generated tote.
        ms_per_action: wall milliseconds per action (8 physics steps), median over blocks.
        actions: actions timed.
    """

    nodes: int
    ms_per_action: float
    actions: int


def _tote(nodes: int):
    best = None
    for s in _SPACINGS:
        mesh = generate_bag(BagShape(spacing=float(s)))
        if best is None or abs(len(mesh.vertices) - nodes) < abs(len(best.vertices) - nodes):
            best = mesh
    return best


def dedo_tote_step(actions: int = 150, warmup: int = 20, seed: int = 0,
                   nodes: int = DEDO_TOTE_NODES) -> DedoStepResult:
    """Time actions of the DEDO-style tote (random anchor velocities up to 0.3 units/s).

    Args:
        actions: actions timed, in 5 blocks; the median block gives ``ms_per_action``.
        warmup: untimed actions first (the first steps after a load initialise the solver).
        seed: seed of the anchor velocities.
        nodes: node count to generate the tote at.
    """
    mesh = _tote(nodes)
    rng = np.random.default_rng(seed)
    c = p.connect(p.DIRECT)
    with tempfile.TemporaryDirectory(prefix="davs_dedo_") as tmp:
        try:
            path = os.path.join(tmp, "tote.obj")
            write_obj(mesh, path)
            p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=c)
            p.setGravity(0, 0, -9.8, physicsClientId=c)
            p.setTimeStep(1.0 / 500.0, physicsClientId=c)
            p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
            p.loadURDF("plane.urdf", physicsClientId=c)
            base_z = 1.0
            bag = p.loadSoftBody(
                path, basePosition=[0, 0, base_z], scale=1.0, mass=1.0,
                springElasticStiffness=50, springDampingStiffness=0.1,
                springBendingStiffness=1.0, frictionCoeff=0.0, useSelfCollision=0,
                springDampingAllDirections=1, useFaceContact=1, useNeoHookean=0,
                useMassSpring=1, useBendingSprings=1, physicsClientId=c,
            )
            p.setPhysicsEngineParameter(sparseSdfVoxelSize=0.25, physicsClientId=c)
            anchors = []
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.05, physicsClientId=c)
            for handle in (mesh.left_handle, mesh.right_handle):
                pos = mesh.vertices[handle].mean(axis=0) + [0.0, 0.0, base_z]
                a = p.createMultiBody(_ANCHOR_MASS, -1, vis, basePosition=pos.tolist(),
                                      physicsClientId=c)
                for i in handle:
                    p.createSoftBodyAnchor(bag, int(i), a, -1, physicsClientId=c)
                anchors.append(a)

            def action(v: np.ndarray) -> None:
                for _ in range(8):
                    for a in anchors:
                        pos, _ = p.getBasePositionAndOrientation(a, physicsClientId=c)
                        vel, _ = p.getBaseVelocity(a, physicsClientId=c)
                        f = [_ANCHOR_MASS * (float(v[k]) - vel[k]) * 500.0 for k in range(3)]
                        f[2] += _ANCHOR_MASS * 9.8
                        p.applyExternalForce(a, -1, f, pos, p.WORLD_FRAME, physicsClientId=c)
                    p.stepSimulation(physicsClientId=c)
                p.getMeshData(bag, -1, flags=p.MESH_DATA_SIMULATION_MESH, physicsClientId=c)

            for _ in range(warmup):
                action(np.zeros(3))
            blocks = []
            per_block = max(1, actions // 5)
            for _ in range(5):
                vs = rng.uniform(-0.3, 0.3, size=(per_block, 3))
                t0 = time.perf_counter()
                for v in vs:
                    action(v)
                blocks.append((time.perf_counter() - t0) / per_block)
        finally:
            p.disconnect(physicsClientId=c)
    return DedoStepResult(nodes=len(mesh.vertices), ms_per_action=1000.0 * float(np.median(blocks)),
                          actions=per_block * 5)
