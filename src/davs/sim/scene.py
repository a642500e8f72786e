"""The bag world in PyBullet: a hanging cloth tote, a cube inside, an end-effector, a camera.

Layout (world frame, z up, simulation units; the tote is 2 units wide like the DEDO totes)
------------------------------------------------------------------------------------------
* The tote hangs in the air from its two handles, opening up; its bottom starts at
  ``z = bag_base_z``. The env hands over the mesh turned so that its slit-shaped mouth runs
  along y (:func:`davs.sim.bag_mesh.rotate_z_quarter`): the **left** handle, on the far
  (``-x``) wall, is anchored to the world; the **right** handle, on the near (``+x``) wall,
  is anchored to the end-effector. The camera works on the ``+x`` side (yaw 45..135 deg).
* The bag does not touch anything but the cube: soft-body contact with a ground plane costs
  ~45 ms per action in PyBullet 3.2.7 (measured: 3 ms without it), so the floor is visual only.
* The end-effector is a small rigid sphere without collision shape, driven by a force-limited
  velocity controller (force = m (v_des - v) / dt + gravity compensation, clipped to
  ``ee_max_force``) and kept inside its bounding box. With ``ee_hold_position`` (task v1)
  the controller also tracks a set-point that integrates the commanded velocity, so that a
  zero action holds a loaded handle where it is, as a real arm's position controller does;
  without it (task v0) a loaded handle drifts at a speed proportional to its load.

Physics (chosen for stability first; see the README's "Simulation parameters")
* time step 1/500 s, 8 steps per action (16 ms of simulated time per action);
* mass-spring cloth: total mass 1.0, elastic stiffness 100 (``dynamics="seen"``), damping 0.1,
  bending 1.0, collision margin 0.04, friction 0.5, no self-collision, no face contact.

Only this package imports pybullet.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import pybullet as p

from davs.sim.bag_mesh import BagMesh, write_obj

__all__ = ["BagScene", "SceneParams", "SimFailure"]

#: largest distance (units) between the EE and its set-point (``ee_hold_position``). At 0.05
#: the set-point ran ahead of the force-limited EE and a one-action proportional command law
#: (the oracle's) oscillated by +-0.07 units; at 0.01 it settles (docs/task-calibration.md).
_SETPOINT_LEASH = 0.01


@dataclass(frozen=True)
class SceneParams:
    """Physical parameters of one episode's scene (drawn by the env from its seed)."""

    elastic_stiffness: float = 100.0
    damping_stiffness: float = 0.1
    bending_stiffness: float = 1.0
    bag_mass: float = 1.0
    friction: float = 0.5
    collision_margin: float = 0.04
    time_step: float = 1.0 / 500.0
    substeps: int = 8
    bag_base_z: float = 0.6
    cube_half_extent: float = 0.14
    cube_mass: float = 0.1
    ee_mass: float = 0.1
    ee_max_force: float = 20.0
    obstacle: bool = False
    obstacle_radius: float = 0.45
    obstacle_thickness: float = 0.04
    #: the disc's centre: ``(x, y)`` from the bag's axis and ``z`` above the rim's mean
    #: height at rest (world frame, units)
    obstacle_offset: tuple[float, float, float] = (0.0, 0.0, 0.6)
    #: ``(tilt, azimuth)`` of the disc's normal in deg: ``tilt`` from the vertical, leaning
    #: towards the world direction ``azimuth`` (counter-clockwise from +x)
    obstacle_tilt_deg: tuple[float, float] = (0.0, 0.0)
    #: hold position under a zero action (set-point tracking; task v1) or not (task v0)
    ee_hold_position: bool = False


def disc_orientation(tilt_deg: float, azimuth_deg: float) -> list[float]:
    """Quaternion ``[x, y, z, w]`` that turns a level disc (normal +z) so that its normal
    leans ``tilt_deg`` from the vertical towards the world direction ``azimuth_deg``
    (counter-clockwise from +x): a rotation by ``tilt`` about the horizontal axis
    ``z x n``, i.e. ``(-sin azimuth, cos azimuth, 0)``."""
    t, a = math.radians(float(tilt_deg)), math.radians(float(azimuth_deg))
    s = math.sin(t / 2.0)
    return [-math.sin(a) * s, math.cos(a) * s, 0.0, math.cos(t / 2.0)]


class SimFailure(RuntimeError):
    """The simulation left its valid regime (blow-up, cube escaped, runaway step time)."""


class BagScene:
    """One PyBullet world (own ``p.DIRECT`` client) holding the bag task.

    The scene is rebuilt from scratch at every :meth:`load` because ``saveState`` does not
    restore soft bodies.
    """

    #: segmentation value of pixels that show nothing
    BACKGROUND = -1

    def __init__(self) -> None:
        self._client = p.connect(p.DIRECT)
        self._tmpdir = tempfile.TemporaryDirectory(prefix="davs_mesh_")
        self._mesh_path: str | None = None
        self._mesh_key: object = None
        self.mesh: BagMesh | None = None
        self.params: SceneParams | None = None
        self.bag_id = self.cube_id = self.ee_id = self.obstacle_id = -1
        self._edges: np.ndarray | None = None
        self._ee_setpoint = [0.0, 0.0, 0.0]
        self._rest_len: np.ndarray | None = None
        self._handle_edges: np.ndarray | None = None
        self.ee_low = np.zeros(3)
        self.ee_high = np.zeros(3)
        self.time_physics = 0.0  # seconds of wall time spent in stepSimulation (cumulative)
        # The same in CPU time of this process: the runaway check reads it, because wall time
        # also counts the time a loaded machine gives to other processes.
        self.cpu_physics = 0.0
        self.time_render = 0.0

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if self._client is not None and self._client >= 0:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:  # already disconnected
                pass
            self._client = -1
        self._tmpdir.cleanup()

    def __del__(self) -> None:  # best effort; gym envs call close()
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _mesh_file(self, mesh: BagMesh) -> str:
        key = (mesh.source, mesh.vertices.tobytes(), mesh.faces.tobytes())
        if key != self._mesh_key:
            path = os.path.join(self._tmpdir.name, f"bag_{abs(hash(key))}.obj")
            write_obj(mesh, path)
            self._mesh_path, self._mesh_key = path, key
        assert self._mesh_path is not None
        return self._mesh_path

    def load(
        self,
        mesh: BagMesh,
        params: SceneParams,
        ee_low: np.ndarray,
        ee_high: np.ndarray,
        cloth_nodes_world: np.ndarray | None = None,
    ) -> None:
        """Build a fresh world: floor (visual), bag, anchors, end-effector, optional obstacle.

        Args:
            mesh: the tote, in world orientation (its vertices are lifted by
                ``params.bag_base_z``).
            params: physical parameters.
            ee_low, ee_high: ``(3,)`` corners of the end-effector box, world frame.
            cloth_nodes_world: ``(V, 3)`` cloth node positions (world frame, OBJ vertex
                order) to start from, at rest, instead of the mesh's own shape; e.g. a
                settled bag from an earlier load of the same mesh and parameters.
        """
        c = self._client
        self.mesh, self.params = mesh, params
        p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=c)
        p.setGravity(0, 0, -9.8, physicsClientId=c)
        p.setTimeStep(params.time_step, physicsClientId=c)
        # Visual-only floor: gives the depth image a background; no soft contact (see header).
        floor_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[6, 6, 0.01], rgbaColor=[0.8, 0.8, 0.8, 1], physicsClientId=c
        )
        p.createMultiBody(0, -1, floor_vis, basePosition=[0, 0, -0.01], physicsClientId=c)
        self.bag_id = p.loadSoftBody(
            self._mesh_file(mesh),
            basePosition=[0, 0, params.bag_base_z],
            scale=1.0,
            mass=params.bag_mass,
            useNeoHookean=0,
            useBendingSprings=1,
            useMassSpring=1,
            springElasticStiffness=params.elastic_stiffness,
            springDampingStiffness=params.damping_stiffness,
            springDampingAllDirections=1,
            springBendingStiffness=params.bending_stiffness,
            useSelfCollision=0,
            collisionMargin=params.collision_margin,
            frictionCoeff=params.friction,
            useFaceContact=0,
            physicsClientId=c,
        )
        p.changeVisualShape(self.bag_id, -1, rgbaColor=[0.2, 0.6, 0.3, 1], physicsClientId=c)
        for i in mesh.left_handle:
            p.createSoftBodyAnchor(self.bag_id, int(i), -1, -1, physicsClientId=c)
        handle = mesh.vertices[mesh.right_handle].mean(axis=0) + [0, 0, params.bag_base_z]
        ee_vis = p.createVisualShape(
            p.GEOM_SPHERE, radius=0.06, rgbaColor=[0.9, 0.2, 0.2, 1], physicsClientId=c
        )
        self.ee_id = p.createMultiBody(
            params.ee_mass, -1, ee_vis, basePosition=handle.tolist(), physicsClientId=c
        )
        for i in mesh.right_handle:
            p.createSoftBodyAnchor(self.bag_id, int(i), self.ee_id, -1, physicsClientId=c)
        self._ee_setpoint = [float(v) for v in handle]
        self.ee_low = np.asarray(ee_low, dtype=float)
        self.ee_high = np.asarray(ee_high, dtype=float)
        self.obstacle_id = -1
        if params.obstacle:
            rim_z = params.bag_base_z + float(mesh.vertices[mesh.rim, 2].mean())
            col = p.createCollisionShape(
                p.GEOM_CYLINDER,
                radius=params.obstacle_radius,
                height=params.obstacle_thickness,
                physicsClientId=c,
            )
            vis = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=params.obstacle_radius,
                length=params.obstacle_thickness,
                # Grey: blue is the cube's colour, green the bag's (the paper's colours), so
                # that colour segmentation (davs.real) cannot confuse the disc with either.
                rgbaColor=[0.55, 0.55, 0.55, 1],
                physicsClientId=c,
            )
            self.obstacle_id = p.createMultiBody(
                0,
                col,
                vis,
                basePosition=[float(params.obstacle_offset[0]),
                              float(params.obstacle_offset[1]),
                              rim_z + float(params.obstacle_offset[2])],
                baseOrientation=disc_orientation(*params.obstacle_tilt_deg),
                physicsClientId=c,
            )
        self.cube_id = -1
        e = mesh.edges()
        self._edges = e
        self._rest_len = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
        # The edges at the EE-held handle carry the actor's whole pull: task v3's speed rule
        # compares their largest stretch under the oracle across versions.
        held = np.zeros(len(mesh.vertices), dtype=bool)
        held[np.asarray(mesh.right_handle, dtype=int)] = True
        self._handle_edges = np.flatnonzero(held[e[:, 0]] | held[e[:, 1]])
        if cloth_nodes_world is not None:
            # One physics step first: the first step after a load initialises solver state
            # from the nodes' positions at that time, so nodes moved before it fall freely
            # for a while (measured: the whole settled bag dropped 1 cm in 3 actions); moved
            # after it, they stay at rest. A fresh world plus this fixed step keeps the
            # result independent of what ran before.
            p.stepSimulation(physicsClientId=c)
            self._set_cloth_nodes(cloth_nodes_world)
            p.resetBasePositionAndOrientation(self.ee_id, handle.tolist(), [0, 0, 0, 1],
                                              physicsClientId=c)
            p.resetBaseVelocity(self.ee_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)

    def spawn_cube(self, position_world: np.ndarray, yaw_rad: float) -> None:
        """Create the cube at ``position_world`` (3,), rotated by ``yaw_rad`` about z."""
        c = self._client
        h = self.params.cube_half_extent
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[h, h, h], physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[h, h, h], rgbaColor=[0.1, 0.2, 0.9, 1], physicsClientId=c
        )
        self.cube_id = p.createMultiBody(
            self.params.cube_mass,
            col,
            vis,
            basePosition=list(map(float, position_world)),
            baseOrientation=p.getQuaternionFromEuler([0, 0, yaw_rad]),
            physicsClientId=c,
        )
        p.changeDynamics(self.cube_id, -1, lateralFriction=0.8, physicsClientId=c)

    def set_cube_collisions(self, enabled: bool) -> None:
        """Switch the cube's contacts (with the cloth and the obstacle) on or off."""
        g = 1 if enabled else 0
        p.setCollisionFilterGroupMask(self.cube_id, -1, g, g, physicsClientId=self._client)

    def set_cube_velocity(self, velocity_world: np.ndarray) -> None:
        """Set the cube's linear velocity ``(3,)`` (units/s, world frame); no spin."""
        p.resetBaseVelocity(
            self.cube_id, list(map(float, velocity_world)), [0, 0, 0], physicsClientId=self._client
        )

    def cube_velocity(self) -> np.ndarray:
        v, _ = p.getBaseVelocity(self.cube_id, physicsClientId=self._client)
        return np.asarray(v, dtype=float)

    def _set_cloth_nodes(self, nodes_world: np.ndarray) -> None:
        """Put the cloth's nodes at ``nodes_world`` ``(V, 3)`` (world frame), at rest.

        ``resetMeshData`` sets the positions only; ``resetBaseVelocity`` on a soft body zeroes
        every node's velocity (PyBullet 3.2.7), without which the old velocities would carry
        on.
        """
        c = self._client
        p.resetMeshData(self.bag_id, vertices=np.asarray(nodes_world, dtype=float).tolist(),
                        physicsClientId=c)
        p.resetBaseVelocity(self.bag_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)

    def stop_motion(self) -> None:
        """Zero the velocities of the cloth, the cube and the end-effector (positions kept).

        The reset's kinetic damping (dynamic relaxation): used only while a scene settles.
        """
        c = self._client
        for body in (self.bag_id, self.cube_id, self.ee_id):
            if body >= 0:
                p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=c)

    # ------------------------------------------------------------------ stepping
    def step(self, ee_velocity_world: np.ndarray, n_steps: int | None = None) -> None:
        """Advance one action: ``substeps`` physics steps with the EE tracking a velocity.

        Args:
            ee_velocity_world: ``(3,)`` desired end-effector velocity (units/s, world frame).
                Components that would leave the bounding box are zeroed; outside the box the
                controller steers back in.
            n_steps: physics steps to run (default ``params.substeps``).
        """
        c = self._client
        prm = self.params
        dt = prm.time_step
        mass, fmax = prm.ee_mass, prm.ee_max_force
        v_in = [float(v) for v in ee_velocity_world]
        lo = [float(v) for v in self.ee_low]
        hi = [float(v) for v in self.ee_high]
        gain = 1.0 / (4 * dt)
        hold = prm.ee_hold_position
        sp = self._ee_setpoint
        ee = self.ee_id
        t0 = time.perf_counter()
        c0 = time.process_time()
        # Plain floats, not numpy: this loop runs 8x per action and numpy's per-call overhead
        # on 3-vectors cost ~1 ms per action (measured).
        for _ in range(prm.substeps if n_steps is None else n_steps):
            pos, _ = p.getBasePositionAndOrientation(ee, physicsClientId=c)
            vel, _ = p.getBaseVelocity(ee, physicsClientId=c)
            force = [0.0, 0.0, 0.0]
            for k in range(3):
                v = v_in[k]
                if hold:
                    # Set-point: integrates the command inside the box, kept within
                    # _SETPOINT_LEASH of the EE so that a force-limited (stalled) EE does not
                    # wind up a spring that would fling the cloth once released.
                    s_k = min(max(sp[k] + v * dt, lo[k]), hi[k])
                    s_k = min(max(s_k, pos[k] - _SETPOINT_LEASH), pos[k] + _SETPOINT_LEASH)
                    sp[k] = s_k
                    v += (s_k - pos[k]) * gain
                # Box: no motion outward at a face, and a proportional pull back if outside.
                nxt = pos[k] + v * dt
                if nxt > hi[k]:
                    v = min(v, (hi[k] - pos[k]) * gain)
                elif nxt < lo[k]:
                    v = max(v, (lo[k] - pos[k]) * gain)
                force[k] = mass * (v - vel[k]) / dt
            force[2] += mass * 9.8
            norm = math.sqrt(force[0] ** 2 + force[1] ** 2 + force[2] ** 2)
            if norm > fmax:
                scale = fmax / norm
                force = [f * scale for f in force]
            p.applyExternalForce(ee, -1, force, pos, p.WORLD_FRAME, physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
        self.time_physics += time.perf_counter() - t0
        self.cpu_physics += time.process_time() - c0

    # ------------------------------------------------------------------ state
    def bag_nodes_world(self) -> np.ndarray:
        """``(V, 3)`` world positions of the bag's simulation nodes, in OBJ vertex order."""
        _, pos = p.getMeshData(
            self.bag_id, -1, flags=p.MESH_DATA_SIMULATION_MESH, physicsClientId=self._client
        )
        return np.asarray(pos, dtype=float)

    def ee_world(self) -> np.ndarray:
        pos, _ = p.getBasePositionAndOrientation(self.ee_id, physicsClientId=self._client)
        return np.asarray(pos, dtype=float)

    def cube_world(self) -> np.ndarray:
        pos, _ = p.getBasePositionAndOrientation(self.cube_id, physicsClientId=self._client)
        return np.asarray(pos, dtype=float)

    def max_stretch(self, nodes_world: np.ndarray) -> float:
        """Largest ratio of current to rest edge length (blow-ups show as huge stretch).

        Args:
            nodes_world: ``(V, 3)`` cloth node positions, world frame, OBJ vertex order.
        """
        return float(np.max(self._stretch(nodes_world, slice(None))))

    def handle_stretch(self, nodes_world: np.ndarray) -> float:
        """Largest stretch ratio (current over rest length) of the edges with an end at the
        EE-held handle's nodes.

        Args:
            nodes_world: ``(V, 3)`` cloth node positions, world frame, OBJ vertex order.
        """
        return float(np.max(self._stretch(nodes_world, self._handle_edges)))

    def _stretch(self, nodes_world: np.ndarray, which: slice | np.ndarray) -> np.ndarray:
        """Current over rest length of the edges ``which`` (indices into the edge list)."""
        e = self._edges[which]
        lengths = np.linalg.norm(nodes_world[e[:, 0]] - nodes_world[e[:, 1]], axis=1)
        return lengths / self._rest_len[which]

    def check(self, nodes_world: np.ndarray, max_stretch: float, bag_box_margin: float) -> None:
        """Raise :class:`SimFailure` if the cloth blew up or the cube left the bag.

        Args:
            nodes_world: ``(V, 3)`` cloth node positions, world frame.
            max_stretch: edge stretch ratio that counts as a blow-up.
            bag_box_margin: the cube must stay within the nodes' bounding box grown by this
                margin (units).
        """
        if not np.all(np.isfinite(nodes_world)):
            raise SimFailure("non-finite cloth node positions")
        s = self.max_stretch(nodes_world)
        if s > max_stretch:
            raise SimFailure(f"cloth edge stretch {s:.2f} exceeds {max_stretch:.2f}")
        if self.cube_id >= 0:
            cube = self.cube_world()
            if not np.all(np.isfinite(cube)):
                raise SimFailure("non-finite cube position")
            lo = nodes_world.min(axis=0) - bag_box_margin
            hi = nodes_world.max(axis=0) + bag_box_margin
            if np.any(cube < lo) or np.any(cube > hi):
                raise SimFailure("cube left the bag")

    # ------------------------------------------------------------------ camera
    def render(
        self,
        view_matrix: np.ndarray,
        projection_matrix: np.ndarray,
        width: int,
        height: int,
        near: float,
        far: float,
        rgb: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Render with TinyRenderer.

        Args:
            view_matrix, projection_matrix: ``(4, 4)`` OpenGL matrices acting on column
                vectors (see :mod:`davs.perception`).
            width, height: image size in pixels.
            near, far: the projection's clip planes (to linearise depth).
            rgb: also return the colour image.

        Returns:
            ``(depth_m, seg, rgb)``: ``(H, W)`` float32 linear camera depth (distance along
            the optical axis, units), ``(H, W)`` int32 body ids (-1 background), and
            ``(H, W, 3)`` uint8 colour or None.
        """
        t0 = time.perf_counter()
        _, _, color, depth, seg = p.getCameraImage(
            width,
            height,
            # PyBullet wants flat column-major matrices.
            viewMatrix=np.asarray(view_matrix, dtype=float).T.ravel().tolist(),
            projectionMatrix=np.asarray(projection_matrix, dtype=float).T.ravel().tolist(),
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=self._client,
        )
        d = np.asarray(depth, dtype=np.float32).reshape(height, width)
        # Linearise the OpenGL depth buffer: d in [0, 1] is (1/z - 1/near) / (1/far - 1/near),
        # so z = far * near / (far - (far - near) * d).
        z = far * near / (far - (far - near) * d)
        seg = np.asarray(seg, dtype=np.int32).reshape(height, width)
        # PyBullet packs link index into the high bits of segmentation ids; keep the body id.
        seg = np.where(seg >= 0, seg & ((1 << 24) - 1), -1).astype(np.int32)
        col = None
        if rgb:
            col = np.asarray(color, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()
        self.time_render += time.perf_counter() - t0
        return z.astype(np.float32), seg, col

    @property
    def client(self) -> int:
        return self._client
