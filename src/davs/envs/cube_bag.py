"""CubeBagClean and CubeBagObst: find a cube inside a cloth bag with a moving camera.

The env composes a :class:`~davs.sim.scene.BagScene` (physics and rendering), a
:class:`~davs.envs.camera.SphereCamera` (the perceiver), the end-effector controller of the
scene (the actor), the rim vertices as structure of interest (SOI), the perception module
and the pure reward function of :mod:`davs.envs.reward`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from davs import perception
from davs.env_specs import DEPRECATION_REASONS, env_id_for, env_spec
from davs.envs import spaces as env_spaces
from davs.envs.action import check_action
from davs.envs.camera import SphereCamera, fit_view
from davs.envs.config import CubeBagConfig
from davs.envs.reward import Visibility, is_success, potential, reward
from davs.geometry import sphere
from davs.sim.bag_mesh import (
    BagMesh,
    generate_bag,
    load_bag_obj,
    rotate_z_quarter,
    training_shape,
    unseen_shapes,
)
from davs.sim.scene import BagScene, SceneParams, SimFailure

__all__ = ["CubeBagCleanEnv", "CubeBagCleanV0Env", "CubeBagCleanV1Env", "CubeBagCleanV2Env",
           "CubeBagEnv", "CubeBagObstEnv", "CubeBagObstV0Env", "CubeBagObstV1Env",
           "CubeBagObstV2Env"]

log = logging.getLogger(__name__)

# Reset: physics steps per settling chunk, and limits of the settling phase.
_SETTLE_CHUNK = 5
_SETTLE_MAX_STEPS = 320
#: the drop (v0, v1): the cube's speed (units/s, downwards) at release, fewest settling steps
_DROP_SPEED = 3.0
_DROP_SETTLE_MIN_STEPS = 120
#: physics steps of the empty bag's settling (once per tote and dynamics, then cached)
_EMPTY_STEPS = 400
#: largest motion of the cube (units per chunk) that counts as rest
_REST_TOLERANCE = 2e-4
#: gap (units) between the cube's contact margin and the highest cloth node under it when
#: it is placed: negative, so that it starts in contact (a cube placed above the margin falls
#: freely for ~25 physics steps first)
_CUBE_GAP = -0.02
#: settled empty bags by (mesh, physics, EE box): process-wide, oldest dropped first
_SETTLED: dict[tuple, np.ndarray] = {}
_SETTLED_MAX = 64
_MAX_BIRTH_TRIES = 50
#: the third-person view: the direction it looks from (beside, a little in front and above:
#: the perceiver's poses are on the +x side, the lid folds back towards -x) and its vertical
#: field of view (deg; narrow, so that the near side of the framed box is not magnified)
_THIRD_PERSON_FROM = (1.4, -2.6, 1.3)
_THIRD_PERSON_FOV_DEG = 15.0


def _settle_key(mesh: BagMesh, params: SceneParams, low: np.ndarray, high: np.ndarray) -> tuple:
    return (mesh.vertices.tobytes(), mesh.faces.tobytes(), mesh.left_handle.tobytes(),
            mesh.right_handle.tobytes(), params, low.tobytes(), high.tobytes())


@dataclass
class _Frame:
    """Everything observed at one step (kept to build obs and info)."""

    obs: dict[str, np.ndarray]
    vis: Visibility
    ring_mask: np.ndarray
    ring_pixels: np.ndarray
    cube_pixels: int
    soi_world: np.ndarray
    ee_world: np.ndarray
    cube_world: np.ndarray


class CubeBagEnv(gym.Env):
    """Base class of the two bag tasks; see :class:`CubeBagCleanEnv` for the task sheet."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    #: the registered id this class implements (:mod:`davs.env_specs`)
    ENV_ID = "CubeBagClean-v5"
    #: what ``gym.make`` set as :attr:`spec` (None: the class was built directly)
    _made_spec: EnvSpec | None = None

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}; choose one of [None, 'rgb_array']")
        spec = env_spec(self.ENV_ID)
        if spec.deprecated:
            msg = (f"{self.ENV_ID} is deprecated: {DEPRECATION_REASONS[spec.version]}; use "
                   f"{env_id_for(spec.obstacle)} (see the task sheet's version history)")
            warnings.warn(msg, DeprecationWarning, stacklevel=2)
            log.warning(msg)
        self.config = CubeBagConfig.for_env(self.ENV_ID, **kwargs)
        self.render_mode = render_mode
        cfg = self.config
        self._external_mesh: BagMesh | None = None
        if cfg.bag_mesh is not None:
            self._external_mesh = load_bag_obj(cfg.bag_mesh)  # ValueError on a bad mesh
        self._unseen = unseen_shapes()
        self.observation_space = env_spaces.observation_space(cfg.image_size)
        self.action_space = env_spaces.action_space()
        self._scene = BagScene()
        self._camera: SphereCamera | None = None
        self._frame: _Frame | None = None
        #: the third-person framing (camera it was computed for, view, proj, near, far)
        self._third_person: tuple | None = None
        self._t = 0
        self._done = True
        self._ee_rest = np.zeros(3)
        self._episode_info: dict[str, Any] = {}
        self._timing = {"physics": 0.0, "render": 0.0, "perception": 0.0, "reward": 0.0}
        #: wall time of the last reset and step (kept out of ``info`` so that it stays
        #: deterministic)
        self.last_reset_seconds = 0.0
        self.last_step_seconds = 0.0

    @property
    def spec(self) -> EnvSpec | None:
        """The spec ``gym.make`` gave this env, with ``max_episode_steps`` its horizon: its
        ``max_steps`` (200 by default; ``gym.make(id, max_steps=300)`` says 300).

        The env truncates its episodes itself, so the ids are registered without a
        ``TimeLimit`` (which would cut a longer ``max_steps`` at the registered horizon and
        set ``truncated`` on a success at the last step); this is where the tools that read
        ``env.spec.max_episode_steps`` find the horizon. ``gym.make(env.spec)`` (as
        ``check_env`` does) adds a ``TimeLimit`` at that same horizon: the same episodes, but
        for a success at the last step, which then reads ``truncated`` too. None when the
        class was built directly, as Gymnasium has it.
        """
        s = self._made_spec
        if s is None or s.max_episode_steps == self.config.max_steps:
            return s
        return dataclasses.replace(s, max_episode_steps=self.config.max_steps)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._made_spec = value

    # ------------------------------------------------------------------ scene draws
    def _draw_scene(self, rng: np.random.Generator) -> tuple[BagMesh, SceneParams, dict]:
        """Draw shape and dynamics from ``rng`` (always the same number of draws)."""
        cfg = self.config
        shape_index = int(rng.integers(len(self._unseen)))
        elastic = float(rng.uniform(*cfg.new_elastic_range))
        damping = float(rng.uniform(*cfg.new_damping_range))
        if self._external_mesh is not None:
            mesh = self._external_mesh
            shape_desc = {"bag_mesh": cfg.bag_mesh}
        else:
            if cfg.shape == "unseen":
                shape = self._unseen[shape_index]
            else:
                shape, shape_index = training_shape(), -1
            # Every shape of a task version carries that version's flap (none in v0) or lid.
            shape = dataclasses.replace(shape, flap=cfg.flap_length, spacing=cfg.cloth_spacing,
                                        lid=cfg.tote == "lid")
            mesh = generate_bag(shape)
            shape_desc = {"shape_index": shape_index, **shape.__dict__}
        params = SceneParams(obstacle=cfg.obstacle,
                             obstacle_offset=tuple(map(float, cfg.obstacle_offset)),
                             obstacle_radius=float(cfg.obstacle_radius),
                             obstacle_tilt_deg=tuple(map(float, cfg.obstacle_tilt_deg)),
                             ee_hold_position=cfg.ee_hold_position,
                             time_step=cfg.physics_time_step,
                             substeps=cfg.physics_substeps)
        if cfg.dynamics == "new":
            params = dataclasses.replace(
                params, elastic_stiffness=elastic, damping_stiffness=damping
            )
        return mesh, params, shape_desc

    def _bottom_vertices(self, mesh: BagMesh) -> np.ndarray:
        z = mesh.vertices[:, 2]
        h = float(np.ptp(z))
        return np.flatnonzero(z <= z.min() + 0.05 * h)

    def _build(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw and build the scene: the bag with the cube inside, the EE at its birth pose."""
        cfg = self.config
        mesh, params, shape_desc = self._draw_scene(rng)
        # World layout: mouth along y, pinned handle on the far (-x) wall, EE on the near one.
        mesh = rotate_z_quarter(mesh)
        rest_handle = mesh.vertices[mesh.right_handle].mean(axis=0) + [0, 0, params.bag_base_z]
        low = rest_handle + np.asarray(cfg.ee_box_low)
        high = rest_handle + np.asarray(cfg.ee_box_high)
        # Draws in a fixed order: cube (x, y, height, yaw), EE random offset.
        extent = np.ptp(mesh.vertices[mesh.rim], axis=0)
        cube_xy = rng.uniform(-1.0, 1.0, size=2) * np.array([0.02, 0.25 * extent[1]])
        cube_h = float(rng.uniform(0.1, 0.4))  # drop height above the rim (v0 only)
        cube_yaw = float(rng.uniform(0.0, math.pi / 2))
        ee_rand = rng.uniform(cfg.ee_random_low, cfg.ee_random_high)
        offset = np.asarray(cfg.ee_fixed_offset) if cfg.ee_birth == "fixed" else ee_rand
        ee_target = rest_handle + offset

        self._ee_rest = rest_handle.copy()
        if cfg.cube_placement == "drop":
            nodes, n = self._drop_cube(mesh, params, low, high, cube_xy, cube_h, cube_yaw,
                                       ee_target)
        else:
            nodes, n = self._place_cube(mesh, params, low, high, cube_xy, cube_yaw,
                                        rest_handle, ee_target)
        self._scene.check(nodes, cfg.max_stretch, bag_box_margin=0.0)
        bottom = nodes[self._bottom_vertices(mesh)]
        focus = bottom.mean(axis=0) + np.asarray(cfg.focus_offset)
        return {
            "mesh": mesh,
            "params": params,
            "shape": shape_desc,
            "focus": focus,
            "settle_steps": n,
        }

    def _place_cube(self, mesh: BagMesh, params: SceneParams, low: np.ndarray,
                    high: np.ndarray, cube_xy: np.ndarray, cube_yaw: float,
                    rest_handle: np.ndarray, ee_target: np.ndarray) -> tuple[np.ndarray, int]:
        """``cube_placement="laid"`` (v2): a settled empty bag, the cube laid on its bottom,
        settled together.

        Args:
            mesh, params, low, high: as for :meth:`BagScene.load` (world frame).
            cube_xy: ``(2,)`` the cube's centre in the horizontal plane (world frame).
            cube_yaw: the cube's rotation about z (rad).
            rest_handle, ee_target: ``(3,)`` the EE's rest pose and birth pose (world).

        Returns:
            ``(nodes_world, physics_steps)`` at the end of the settling.
        """
        sc = self._scene
        # 1. The empty bag hanging at rest with the EE at its rest pose depends on the tote,
        #    its dynamics and the EE box, not on the seed: it is settled once per process and
        #    cached. The scene is then loaded afresh with its cloth there (a fresh world
        #    carries no history, so a cold and a warm cache give the same scene bit for bit).
        key = _settle_key(mesh, params, low, high)
        rest_nodes = _SETTLED.get(key)
        if rest_nodes is None:
            sc.load(mesh, params, low, high)
            rest_nodes, _ = self._relax(rest_handle, _EMPTY_STEPS)
            # A blown-up empty bag must not be cached: every later reset would start from it.
            sc.check(rest_nodes, self.config.max_stretch, bag_box_margin=0.0)
            rest_nodes.setflags(write=False)
            _SETTLED[key] = rest_nodes
            while len(_SETTLED) > _SETTLED_MAX:
                _SETTLED.pop(next(iter(_SETTLED)))
        sc.load(mesh, params, low, high, cloth_nodes_world=rest_nodes)
        # 2. The cube, laid in contact with the highest bottom node under its footprint, as
        #    if lowered into the open bag.
        h = params.cube_half_extent
        bottom = rest_nodes[self._bottom_vertices(mesh)]
        bed = bottom[np.linalg.norm(bottom[:, :2] - cube_xy, axis=1) < math.sqrt(2.0) * h]
        if len(bed) == 0:
            raise SimFailure("no cloth under the cube's footprint")
        z = float(bed[:, 2].max()) + h + params.collision_margin + _CUBE_GAP
        sc.spawn_cube(np.array([cube_xy[0], cube_xy[1], z]), cube_yaw)
        # 3. Cube, cloth and EE (going to its birth pose) settle together.
        return self._relax(ee_target, _SETTLE_MAX_STEPS)

    def _drop_cube(self, mesh: BagMesh, params: SceneParams, low: np.ndarray,
                   high: np.ndarray, cube_xy: np.ndarray, cube_h: float, cube_yaw: float,
                   ee_target: np.ndarray) -> tuple[np.ndarray, int]:
        """``cube_placement="drop"`` (v0, v1), as released: the cube dropped from above the
        rim.

        The cube passes the (pinched) opening without contact, as if it had been dropped
        into an open bag; contact is enabled once its centre is below 35 % of the mesh's
        height (handles included) above the bag's base. Arguments as for
        :meth:`_place_cube`, plus ``cube_h``, the drop height above the rim (units).
        """
        sc = self._scene
        sc.load(mesh, params, low, high)
        height = float(np.ptp(mesh.vertices[:, 2]))
        rim_z = params.bag_base_z + float(mesh.vertices[mesh.rim, 2].mean())
        sc.spawn_cube(np.array([cube_xy[0], cube_xy[1], rim_z + cube_h]), cube_yaw)
        sc.set_cube_collisions(False)
        sc.set_cube_velocity(np.array([0.0, 0.0, -_DROP_SPEED]))
        n, colliding = 0, False
        while n < _SETTLE_MAX_STEPS:
            ee = self._settle_chunk(ee_target)
            n += _SETTLE_CHUNK
            cube = sc.cube_world()
            if not colliding and cube[2] < params.bag_base_z + 0.35 * height:
                # Land softly: a hard landing sets the hanging bag bouncing for seconds.
                sc.set_cube_velocity(np.array([0.0, 0.0, -0.5]))
                sc.set_cube_collisions(True)
                colliding = True
            if (
                n >= _DROP_SETTLE_MIN_STEPS
                and colliding
                and np.linalg.norm(sc.cube_velocity()) < 0.15
                and np.linalg.norm(ee_target - ee) < 0.02
            ):
                break
        if not colliding:
            raise SimFailure("cube did not fall into the bag during reset")
        return sc.bag_nodes_world(), n

    def _settle_chunk(self, ee_target: np.ndarray) -> np.ndarray:
        """``_SETTLE_CHUNK`` physics steps with the EE steered towards ``ee_target``
        ``(3,)`` (world frame); returns the EE position ``(3,)`` from before them."""
        cfg = self.config
        sc = self._scene
        ee = sc.ee_world()
        v = np.clip((ee_target - ee) * 10.0, -cfg.ee_max_speed, cfg.ee_max_speed)
        sc.step(v, n_steps=_SETTLE_CHUNK)
        return ee

    def _relax(self, ee_target: np.ndarray, max_steps: int) -> tuple[np.ndarray, int]:
        """Settle the scene by dynamic relaxation while the EE goes to ``ee_target`` (3,).

        Steps in chunks of ``_SETTLE_CHUNK`` physics steps and tracks the kinetic energy of
        the cube (of the cloth while there is no cube), estimated from each chunk's
        displacements. When it starts to fall, every velocity is zeroed (kinetic damping):
        the slow mode, the bottom sagging under the cube, is stopped near its
        potential-energy minimum instead of swinging through it on the cloth's light
        damping. With a cube it stops once the cube has been stopped at least once, moved
        less than ``_REST_TOLERANCE`` units in the last chunk, and the EE is at its target;
        without one it runs ``max_steps``. It always ends with every velocity zeroed.

        Returns:
            ``(nodes_world, steps)``: ``(V, 3)`` cloth nodes at the end, physics steps run.
        """
        sc = self._scene
        has_cube = sc.cube_id >= 0
        # With a cube only the cube is tracked; the cloth is read once, at the end.
        prev = sc.cube_world() if has_cube else sc.bag_nodes_world()
        n, ke_prev, stops = 0, 0.0, 0
        while n < max_steps:
            self._settle_chunk(ee_target)
            n += _SETTLE_CHUNK
            now = sc.cube_world() if has_cube else sc.bag_nodes_world()
            d = now - prev
            prev = now
            if has_cube:
                moved = float(np.linalg.norm(d))
                if (stops > 0 and moved < _REST_TOLERANCE
                        and np.linalg.norm(ee_target - sc.ee_world()) < 0.02):
                    break
                ke = moved * moved
            else:
                ke = float(np.einsum("ij,ij->", d, d))
            if ke < ke_prev:
                sc.stop_motion()
                stops += 1
                ke = 0.0
            ke_prev = ke
        sc.stop_motion()
        return sc.bag_nodes_world(), n

    # ------------------------------------------------------------------ observation
    def _observe(self, nodes: np.ndarray | None = None) -> _Frame:
        cfg = self.config
        cam = self._camera
        sc = self._scene
        n = cfg.image_size
        view = cam.view_matrix()
        proj = cam.projection_matrix()
        depth, seg, _ = sc.render(view, proj, n, n, cam.near, cam.far)
        t0 = time.perf_counter()
        if nodes is None:
            nodes = sc.bag_nodes_world()
        soi = nodes[sc.mesh.rim]
        mask, pix = perception.visible_points(soi, depth, view, proj)
        heat = perception.soi_heatmap(pix, mask, n, n)
        cube_px = perception.count_pixels(seg, sc.cube_id)
        image = np.stack([perception.quantize_depth(depth, *cfg.depth_range), heat])
        ee = sc.ee_world()
        obs = {
            "image": image,
            "ee": self._normalized_ee(ee),
            "camera": np.clip(cam.normalized_pose(), -1.0, 1.0),
        }
        cube = sc.cube_world()
        vis = Visibility(
            cube_fraction=cube_px / float(n * n),
            ring_visible=int(mask.sum()),
            ring_total=len(mask),
            camera_cube_distance=float(np.linalg.norm(cam.position_world - cube)),
        )
        self._timing["perception"] += time.perf_counter() - t0
        return _Frame(obs, vis, mask, pix, cube_px, soi, ee, cube)

    def _normalized_ee(self, ee_world: np.ndarray) -> np.ndarray:
        """``(3,)`` float32 EE position (world frame) mapped from its box to [-1, 1]."""
        sc = self._scene
        x = 2.0 * (ee_world - sc.ee_low) / (sc.ee_high - sc.ee_low) - 1.0
        return np.clip(x, -1.0, 1.0).astype(np.float32)

    def _info(self, frame: _Frame) -> dict[str, Any]:
        cfg = self.config
        cam = self._camera
        return {
            "success": is_success(frame.vis, cfg.success_cube_fraction, cfg.success_ring_fraction),
            # Eq. 6's potential at this state and pose: the shaping terms are its differences.
            "potential": potential(frame.vis, radius=cfg.sphere_radius,
                                   cube_threshold=cfg.success_cube_fraction,
                                   shaping_rigid=cfg.shaping_rigid,
                                   shaping_ring=cfg.shaping_ring),
            # How far the bag is opened: the area the rim encloses (units^2).
            "mouth_area": perception.loop_area(frame.soi_world),
            "cube_pixels": frame.cube_pixels,
            "cube_fraction": frame.vis.cube_fraction,
            "ring_visible": frame.vis.ring_visible,
            "ring_fraction": frame.vis.ring_fraction,
            "ring_visible_mask": frame.ring_mask.copy(),
            "ring_pixels": np.nan_to_num(frame.ring_pixels, nan=-1.0),
            "soi_world": frame.soi_world.copy(),
            "camera_world": cam.position_world,
            "focus_world": cam.focus_world.copy(),
            "sphere_radius": cam.radius,
            "camera_pitch_yaw": np.array([cam.pitch_rad, cam.yaw_rad]),
            "pitch_limits": np.array(cam.pitch_limits_rad),
            "yaw_limits": np.array(cam.yaw_limits_rad),
            "camera_max_step": cam.max_step_rad,
            "ee_world": frame.ee_world.copy(),
            "ee_rest_world": self._ee_rest.copy(),
            "cube_world": frame.cube_world.copy(),
            "t": self._t,
            **{k: (dict(v) if isinstance(v, dict) else v) for k, v in self._episode_info.items()},
        }

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        cfg = self.config
        t0 = time.perf_counter()
        last_exc: Exception | None = None
        for attempt in range(3):
            try:
                built = self._build(rng)
                break
            except SimFailure as exc:  # a rare bad drop: draw the scene again
                last_exc = exc
                log.warning("reset attempt %d failed (%s); redrawing the scene", attempt, exc)
        else:
            if self._external_mesh is not None:
                # Three draws failing on one external mesh is the mesh's fault, not bad luck:
                # report it as bad input, as the loader does.
                raise ValueError(f"bag mesh {cfg.bag_mesh!r} cannot be simulated: every scene "
                                 f"built from it failed its checks ({last_exc})")
            raise RuntimeError(f"could not build a valid scene: {last_exc}")
        plim = tuple(math.radians(x) for x in cfg.pitch_limits_deg)
        ylim = tuple(math.radians(x) for x in cfg.yaw_limits_deg)
        self._camera = SphereCamera(
            focus_world=built["focus"],
            radius=cfg.sphere_radius,
            pitch_rad=math.radians(cfg.camera_fixed_deg[0]),
            yaw_rad=math.radians(cfg.camera_fixed_deg[1]),
            pitch_limits_rad=plim,
            yaw_limits_rad=ylim,
            max_step_rad=math.radians(cfg.camera_max_step_deg),
            fov_deg=cfg.fov_deg,
        )
        self._t = 0
        tries = 0
        frame = None
        if cfg.camera_birth == "fixed":
            frame = self._observe()
        else:
            for tries in range(1, _MAX_BIRTH_TRIES + 1):  # noqa: B007 - reported in info
                self._camera.pitch_rad = float(rng.uniform(*plim))
                self._camera.yaw_rad = float(rng.uniform(*ylim))
                frame = self._observe()
                ok = is_success(frame.vis, cfg.success_cube_fraction, cfg.success_ring_fraction)
                if not ok:
                    break
            else:  # every draw was already solved: fall back to the (hiding) fixed pose
                log.warning("no unsolved random camera birth in %d draws; using the fixed "
                            "pose", _MAX_BIRTH_TRIES)
                self._camera.pitch_rad = math.radians(cfg.camera_fixed_deg[0])
                self._camera.yaw_rad = math.radians(cfg.camera_fixed_deg[1])
                frame = self._observe()
        self._frame = frame
        self._done = False
        self._episode_info = {
            "shape": built["shape"],
            "elastic_stiffness": built["params"].elastic_stiffness,
            "damping_stiffness": built["params"].damping_stiffness,
            "settle_steps": built["settle_steps"],
        }
        info = self._info(frame)
        self.last_reset_seconds = time.perf_counter() - t0
        info["camera_birth_tries"] = tries
        return self._copy_obs(frame.obs), info

    @staticmethod
    def _copy_obs(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in obs.items()}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._frame is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended; call reset()")
        a = check_action(action, 5)
        cfg = self.config
        sc = self._scene
        self._t += 1
        t0 = time.perf_counter()
        failure: str | None = None
        prev = self._frame
        cpu0 = sc.cpu_physics
        pose0 = (self._camera.pitch_rad, self._camera.yaw_rad)
        try:
            self._camera.move(float(a[3]), float(a[4]))
            sc.step(a[:3] * cfg.ee_max_speed)
            nodes = sc.bag_nodes_world()
            sc.check(nodes, cfg.max_stretch, bag_box_margin=0.3)
            # CPU, not wall, time: a starved process on a loaded machine is not a blow-up.
            if sc.cpu_physics - cpu0 > cfg.max_step_seconds:
                raise SimFailure(
                    f"runaway step time {sc.cpu_physics - cpu0:.2f} s CPU "
                    f"> {cfg.max_step_seconds:.2f} s"
                )
            frame = self._observe(nodes)
            for v in frame.obs.values():
                if not np.all(np.isfinite(v)):
                    raise SimFailure("non-finite observation")
        except SimFailure as exc:
            failure = str(exc)
        if failure is not None:
            # End cleanly: keep the last valid observation (and the camera pose it was taken
            # from, so that info matches it), no reward, report why.
            self._camera.pitch_rad, self._camera.yaw_rad = pose0
            self._done = True
            info = self._info(prev)
            info.update(
                sim_failure=failure,
                success=False,
                reward_terms={"rigid": 0.0, "ring": 0.0, "final": 0.0},
            )
            log.warning("simulation failure at t=%d: %s", self._t, failure)
            return self._copy_obs(prev.obs), 0.0, False, True, info
        t1 = time.perf_counter()
        r, terms = reward(
            prev.vis,
            frame.vis,
            self._t,
            t_max=cfg.max_steps,
            radius=cfg.sphere_radius,
            cube_threshold=cfg.success_cube_fraction,
            ring_threshold=cfg.success_ring_fraction,
            shaping_rigid=cfg.shaping_rigid,
            shaping_ring=cfg.shaping_ring,
            final_scale=cfg.final_scale,
        )
        self._timing["reward"] += time.perf_counter() - t1
        self._frame = frame
        info = self._info(frame)
        info["reward_terms"] = terms
        info["sim_failure"] = None
        self.last_step_seconds = time.perf_counter() - t0
        terminated = bool(info["success"])
        truncated = (not terminated) and self._t >= cfg.max_steps
        self._done = terminated or truncated
        return self._copy_obs(frame.obs), float(r), terminated, truncated, info

    # ------------------------------------------------------------------ analysis
    def view_from(self, pitch_deg: float, yaw_deg: float) -> dict[str, Any]:
        """Render and measure from another camera pose, at the current physics state.

        Neither steps the physics nor moves the env's camera: the next :meth:`step` is the
        same as without this call.

        Args:
            pitch_deg, yaw_deg: the camera pose on the sphere (any values; not clipped to the
                camera limits).

        Returns:
            ``success``, ``cube_pixels``, ``cube_fraction``, ``ring_fraction``,
            ``ring_visible``, ``camera_world`` (``(3,)``, world frame), ``potential`` (Eq. 6's
            potential from that pose), ``pitch_deg``, ``yaw_deg``.
        """
        if self._camera is None:
            raise RuntimeError("call reset() before view_from()")
        p_deg, y_deg = float(pitch_deg), float(yaw_deg)
        if not (math.isfinite(p_deg) and math.isfinite(y_deg)):
            raise ValueError(f"pitch_deg and yaw_deg must be finite, got {pitch_deg}, {yaw_deg}")
        cam = self._camera
        saved = (cam.pitch_rad, cam.yaw_rad)
        timing = dict(self._timing)
        cam.pitch_rad, cam.yaw_rad = math.radians(p_deg), math.radians(y_deg)
        try:
            info = self._info(self._observe())
        finally:
            cam.pitch_rad, cam.yaw_rad = saved
            self._timing = timing
        keys = ("success", "cube_pixels", "cube_fraction", "ring_fraction", "ring_visible",
                "camera_world", "potential")
        return {**{k: info[k] for k in keys}, "pitch_deg": p_deg, "yaw_deg": y_deg}

    # ------------------------------------------------------------------ extras
    def render(self) -> np.ndarray | None:
        """``rgb_array``: the camera's colour view beside a third-person view, (H, 2H, 3)."""
        if self.render_mode != "rgb_array" or self._camera is None:
            return None
        return np.concatenate([self.camera_rgb(160), self.third_person_rgb(160)], axis=1)

    def camera_rgb(self, size: int = 160) -> np.ndarray:
        """``(size, size, 3)`` uint8 colour image from the perceiver's pose."""
        cam = self._camera
        _, _, rgb = self._scene.render(
            cam.view_matrix(), cam.projection_matrix(), size, size, cam.near, cam.far, rgb=True
        )
        return rgb

    def third_person_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """The third-person view's ``(view, projection)`` matrices (square image), fixed for
        the episode.

        It looks from beside (-y), a little in front (+x) and above, framed by
        :func:`~davs.envs.camera.fit_view` on a box that holds the EE's whole box, every
        pose the perceiver can take, the bag as it hangs at the first call after the reset
        (and its unsettled rest shape), and the disc, each with a margin: the EE, kept in
        its box, and the perceiver never leave the picture, nor does the bag while it
        hangs between the EE and its pinned handle. Nothing is stepped or moved.
        """
        if self._camera is None:
            raise RuntimeError("call reset() before third_person_camera()")
        cached = self._third_person
        # A reset makes a new SphereCamera: the framing is computed once per episode.
        if cached is not None and cached[0] is self._camera:
            return cached[1], cached[2]
        sc, cam = self._scene, self._camera

        def box(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
            return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                             for z in (lo[2], hi[2])])

        # The EE: its box, with room for the sphere and for the cloth pulling it past a face.
        pts = [box(sc.ee_low - 0.15, sc.ee_high + 0.15)]
        nodes = sc.bag_nodes_world()
        rest = sc.mesh.vertices + np.array([0.0, 0.0, sc.params.bag_base_z])
        pts.append(box(np.minimum(nodes.min(0), rest.min(0)) - 0.15,
                       np.maximum(nodes.max(0), rest.max(0)) + 0.15))
        if sc.params.obstacle:
            rim_z = sc.params.bag_base_z + float(sc.mesh.vertices[sc.mesh.rim, 2].mean())
            c = np.asarray(sc.params.obstacle_offset, dtype=float) + [0.0, 0.0, rim_z]
            pts.append(box(c - sc.params.obstacle_radius, c + sc.params.obstacle_radius))
        grid = np.meshgrid(np.linspace(*cam.pitch_limits_rad, 25),
                           np.linspace(*cam.yaw_limits_rad, 25))
        poses = np.array([sphere.camera_position(cam.focus_world, cam.radius, p, y)
                          for p, y in zip(grid[0].ravel(), grid[1].ravel(), strict=True)])
        # 0.25: the perceiver's drawn view cone reaches that far beside its position.
        pts += [poses + d for d in box(np.full(3, -0.25), np.full(3, 0.25))]
        corners = np.vstack(pts)
        view = fit_view(corners, -np.asarray(_THIRD_PERSON_FROM), np.array([0.0, 0.0, 1.0]),
                        _THIRD_PERSON_FOV_DEG, fill=0.95)
        depth = -(np.c_[corners, np.ones(len(corners))] @ view.T)[:, 2]
        near, far = 0.5 * float(depth.min()), 2.0 * float(depth.max())
        proj = perception.perspective(_THIRD_PERSON_FOV_DEG, 1.0, near, far)
        self._third_person = (cam, view, proj, near, far)
        return view, proj

    def third_person_rgb(self, size: int = 160) -> np.ndarray:
        """``(size, size, 3)`` uint8 view of the whole scene (:meth:`third_person_camera`)."""
        return self.third_person_render(size)[2]

    def third_person_render(self, size: int = 160
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(depth, seg, rgb)`` of the third-person view (:meth:`third_person_camera`), as
        :meth:`~davs.sim.scene.BagScene.render` returns them."""
        view, proj = self.third_person_camera()
        _, _, _, near, far = self._third_person
        depth, seg, rgb = self._scene.render(view, proj, size, size, near, far, rgb=True)
        return depth, seg, rgb

    def timing(self) -> dict[str, float]:
        """Cumulative wall time (s) by part: physics, render, perception, reward."""
        return {
            **self._timing,
            "physics": self._scene.time_physics,
            "render": self._scene.time_render,
        }

    @property
    def scene(self) -> BagScene:
        return self._scene

    @property
    def camera(self) -> SphereCamera:
        return self._camera

    def close(self) -> None:
        self._scene.close()
        super().close()


class CubeBagCleanEnv(CubeBagEnv):
    """CubeBagClean-v5: fold a tote's lid back and pull its mouth open with one arm, find the
    cube inside with a camera on the other.

    **Scene.** A mass-spring tote (2 x 1 x 1 units at the bottom; its mouth a slit, the rim
    0.6 x 0.2 of the bottom, running along world y) hangs in the air. A strip raises its far
    (-x) wall 0.5 units above the rim, and from the strip's top a cloth **lid** runs over the
    mouth, down to 0.05 above the near (+x) lip and 0.12 beyond it, 30 % wider than the rim
    so that it covers the slit's ends (``tote="lid"``, :class:`~davs.sim.bag_mesh.BagShape`).
    The near lip is clamped to the world over its middle 0.67 units; the end-effector (EE)
    holds a handle on the lid's free edge, in front of the near wall. At rest the lid lies
    over both lips: a side view must look through it to see either, so the fixed camera
    birth sees at most 5 of the 36 rim vertices (11-14 %, probe property L1), and no pose
    sees the cube. Driving the lid's handle back
    over the far wall and up folds the lid back about its hinge and pulls the far wall open:
    each step uncovers more of the rim, then of the cube (the oracle succeeds after some 25
    actions). A cube (0.28 units) lies on the bag's bottom: at reset it is laid there on the
    settled bag and the scene settles by kinetic damping, so that the episode starts at rest.
    The camera lives on the sphere of radius ``sphere_radius`` (3) around V0, looking at V0;
    V0 is the centre of the settled bag's bottom moved ``focus_offset`` (0.6 units towards
    -x and 0.3 below it), so that the views into the mouth, opened towards -x, come close
    to the cube.

    **Actions** ``Box(-1, 1, (5,), float32)``; out-of-range values are clipped, NaN/inf
    raise ``ValueError``. EE and camera move simultaneously.

    ====  ==========  ================================================================
    idx   name        meaning (unit)
    ====  ==========  ================================================================
    0-2   ee_v        EE velocity, x ``ee_max_speed`` (2 units/s) per axis, world frame;
                      held for one action (8 physics steps of 2 ms), force-limited
                      (20 N), stopped at the EE box faces (offsets ``ee_box_low`` ..
                      ``ee_box_high`` = (-1.8, -0.4, -0.6) .. (0.3, 0.4, 0.9) from rest).
                      A zero action holds the EE where it is, under load too
                      (``ee_hold_position``), as a real arm does
    3     cam_up      camera tangent move toward higher elevation
    4     cam_side    camera tangent move toward increasing yaw
    ====  ==========  ================================================================

    The camera vector ``(cam_up, cam_side)`` is capped at norm 1, scaled by
    ``camera_max_step_deg`` (2 deg of arc), followed along the geodesic (exp map) and
    clipped to pitch in ``pitch_limits_deg`` ([-89, -30]) and yaw in ``yaw_limits_deg``
    ([45, 135]).

    **Observations** ``Dict``:

    * ``image`` uint8 ``(2, H, W)``: channel 0 linear depth quantised over ``depth_range``
      ([0.5, 6.5] units -> 0..255), channel 1 the SOI heatmap (Gaussian blobs, sigma 1.5 px,
      at the pixels of the visible rim vertices); ``H = W = image_size`` (64).
    * ``ee`` float32 ``(3,)``: EE position (x, y, z) normalised to its box, [-1, 1].
    * ``camera`` float32 ``(2,)``: pitch and yaw normalised to their limits, [-1, 1].

    ``info`` holds the privileged state the DAVS wrapper and the oracle read (``soi_world``,
    ``camera_world``, ``ee_world``, ``ee_rest_world``, ``cube_world``, ...), the visibility
    (``cube_pixels``, ``ring_fraction``, ...), ``reward_terms``, ``potential`` (Eq. 6's
    potential Phi, whose differences the shaping terms are), ``mouth_area`` (how far the bag
    is opened: the area the rim encloses, units^2, for any policy's episode) and
    ``sim_failure``.
    :meth:`view_from` measures any other camera pose without stepping.

    **Birth modes.** ``camera_birth="fixed"``: pitch -35 deg, yaw 60 deg, a side view that
    sees at most 14 % of the rim, 17 camera actions from the nearest pose that succeeds on the
    opened bag; ``"random"``: uniform within the limits, redrawn while it would already
    succeed. ``ee_birth="fixed"``: the lid handle's rest pose (bag covered); ``"random"``:
    uniform in the offsets ``ee_random_low..ee_random_high`` ((-0.2, -0.2, -0.2) .. (0.1,
    0.2, 0.2)) around it, where the lid still covers the mouth. ``dynamics="seen"|"new"``,
    ``shape="train"|"unseen"`` (the 36 held-out totes, each with the lid),
    ``bag_mesh=PATH``. Every draw (shape, dynamics, cube place, births) comes from the
    ``reset`` seed.

    **Reward** (paper Eq. 6), terms in ``info["reward_terms"]``, summing to the reward:
    ``rigid`` (potential-based change of the distance-compensated cube pixel fraction),
    ``ring`` (``5 / N`` per newly visible rim vertex) and ``final``
    (``100 (T_max - t)`` on success). Shaping adds up to about 10 per episode.

    **Success / termination.** Success when the cube covers at least
    ``success_cube_fraction`` (2 %, 82 of 64 x 64 pixels) of the image and at least
    ``success_ring_fraction`` (50 %) of the rim vertices are visible: ``terminated=True``.
    ``T_max = max_steps`` (200) steps: ``truncated=True``. The env counts them itself, longer
    or shorter than 200 (``gym.make(id, max_steps=300)``), with no ``TimeLimit`` wrapper,
    and ``env.spec.max_episode_steps`` is ``T_max`` (:attr:`CubeBagEnv.spec`). A simulation
    failure (edge stretch above ``max_stretch``, cube out of the bag, runaway step time)
    ends the episode with ``truncated=True``, reward 0 and ``info["sim_failure"]`` naming
    the cause.

    **Version history.**

    * v5: no change to this env: CubeBagClean-v5 is CubeBagClean-v4 (and v3), the same
      scenes, observations and rewards for the same seed and actions (a test pins them to
      one fingerprint). The version moved because CubeBagObst's disc changed
      (:class:`CubeBagObstEnv`).
    * v4: no change to this env: CubeBagClean-v4 is CubeBagClean-v3, the same scenes,
      observations and rewards for the same seed and actions (a test pins both to one
      fingerprint). The version moved because CubeBagObst's disc moved
      (:class:`CubeBagObstEnv`), and the two ids share one task version.
    * v3: the lid tote (``tote="lid"``) instead of the flap tote; V0 moved from (-0.35, 0,
      0) to (-0.6, 0, -0.3) units from the bottom's centre; the EE box turned towards the
      far wall ((-1.8, -0.4, -0.6) .. (0.3, 0.4, 0.9)) and the random EE birth box shrunk to
      where the lid covers the mouth. The camera birth, limits and step, the success
      thresholds, Eq. 6's scales, the reset and the physics are v2's. Why: on v2, Eq. 6 paid
      nothing for the 40 actions that open the bag - the rim was 97-100 % visible from the
      birth, lifting the flap towards the camera hid it (Phi fell to about -4.5) and Phi
      regained its start only at action 41-42 - so no learner saw the cube in 2 996
      training episodes (``results/v1``). On v3 the birth sees at most 14 % of the rim and
      every step of the oracle's opening uncovers more of it, then of the cube (properties L1-L4 of
      ``davs probe-task``; ``docs/task-calibration.md``, "Task v3").
    * v2: the reset lays the cube on the bottom of the settled bag (its empty shape cached
      per process) and settles cube, cloth and EE by kinetic damping, so that the episode
      starts at rest (``cube_placement="laid"``); v1 dropped the cube in from above the
      rim and started the episode after at most 320 physics steps with the bag still
      swinging (the cube moved 0.008-0.024 units over the first three zero actions). Reset
      335 -> ~180 ms. Why a new version: the committed v1 checkpoints' evaluations moved
      outside their 95 % intervals on the new scenes (``README.md``, Benchmarks). Everything
      else, and every draw from the seed, is v1's.
    * v1: the tote gets the flap, and the EE holds the flap's handle instead of the near
      wall's; camera step 5 -> 2 deg; EE box and random EE birth box widened for the flap;
      the obstacle disc moves 0.35 units off the bag's axis (CubeBagObst). Measured by
      ``davs probe-task`` (``docs/task-calibration.md``). The EE holds its position under a
      zero action (v0's drifted under load); the camera's focus V0 moves 0.35 units
      towards the pinned handle; the success threshold rises from 1.6 % to 2 % of the
      image. Why: on v0 a plain PPO policy solved every scene in 10 actions with one
      open-loop move, because the pinched mouth already showed most of the cube (56-61 of
      the 66 pixels needed) with the EE at rest; the last three changes remove the
      open-loop solution under random births (the blind replay of the oracle's actions,
      property T6), which ended at the top of the sphere where a mouth that faces up is
      always seen.
    * v0: initial release (deprecated; ``gym.make`` warns, as for v1-v3).
    """

    ENV_ID = "CubeBagClean-v5"


class CubeBagObstEnv(CubeBagEnv):
    """CubeBagObst-v5: CubeBagClean-v5 plus a circular obstacle above the bag.

    A static grey disc of radius ``obstacle_radius`` (0.33 units) and thickness 0.04, level
    (``obstacle_tilt_deg`` (0, 0)), centred ``obstacle_offset`` = (-0.3, 0.03, 1.2) units
    from the rim's centre at rest (0.3 towards V0's side of the mouth and 1.2 above the
    rim, above the lid's sweep), hides the cube and the rim from the top-down views (the
    grid's pitch rows -89 and -83.6 deg, most of -78 deg), where the opened bag's DAVS
    centroid lies, so that the camera must find an oblique view in front of or beside it
    (the oracle's: pitch -70 deg, yaw 90 deg). Everything else (actions, observations,
    births, reward, success) is as in :class:`CubeBagCleanEnv`, whose task sheet applies.

    **Version history.** v5: the disc is smaller (radius 0.45 -> 0.33), higher (0.9 -> 1.2
    above the rim) and nearer the mouth's axis ((-0.5, 0) -> (-0.3, 0.03)), and the
    oracle looks in from (-70, 90) instead of (-72, 122): on v4, Eq. 6 was no ladder on
    this env - with the camera at the look pose the opening paid nothing for its first
    14-24 actions, and on the oracle's way Phi fell by up to 2.16 while the lid folded
    against the disc (``docs/task-calibration.md``, "Task v5").
    v4: the disc moves 0.1 units further towards the far wall, from
    (-0.4, 0, 0.9) to (-0.5, 0, 0.9): with v3's disc the fixed camera birth reached a
    succeeding pose in 14 camera actions in one scene (scene 4; property T4 asks >= 15).
    v3: as CubeBagClean-v3 (the lid tote); the disc moves over V0
    and up, to (-0.4, 0, 0.9): where v2 had it, the oracle's actions replayed blind under
    random births succeeded in 80 % of scenes (T6), all ending in the top-down views.
    v2: as CubeBagClean-v2 (the cube laid in at reset). v1: as CubeBagClean-v1, and the
    disc moves off the axis (on the flap tote a centred disc hid every grid pose from the
    cube). v0: initial release, disc centred. v4, v3, v2, v1 and v0 are deprecated.
    """

    ENV_ID = "CubeBagObst-v5"


class CubeBagCleanV4Env(CubeBagCleanEnv):
    """CubeBagClean-v4 (deprecated): the same task as CubeBagClean-v5; see
    :class:`CubeBagCleanEnv`'s version history."""

    ENV_ID = "CubeBagClean-v4"


class CubeBagObstV4Env(CubeBagObstEnv):
    """CubeBagObst-v4 (deprecated): the disc at (-0.5, 0, 0.9), radius 0.45, in the lid's
    way; its reward is no ladder. See :class:`CubeBagObstEnv`."""

    ENV_ID = "CubeBagObst-v4"


class CubeBagCleanV3Env(CubeBagCleanEnv):
    """CubeBagClean-v3 (deprecated): the same task as CubeBagClean-v4; see
    :class:`CubeBagCleanEnv`'s version history."""

    ENV_ID = "CubeBagClean-v3"


class CubeBagObstV3Env(CubeBagObstEnv):
    """CubeBagObst-v3 (deprecated): the disc over V0, 14 camera actions from the birth to a
    succeeding view in one scene; see :class:`CubeBagObstEnv`."""

    ENV_ID = "CubeBagObst-v3"


class CubeBagCleanV2Env(CubeBagCleanEnv):
    """CubeBagClean-v2 (deprecated): the flap tote, whose reward pays nothing for opening;
    see :class:`CubeBagCleanEnv`'s version history."""

    ENV_ID = "CubeBagClean-v2"


class CubeBagObstV2Env(CubeBagObstEnv):
    """CubeBagObst-v2 (deprecated): the flap tote; see :class:`CubeBagObstEnv`."""

    ENV_ID = "CubeBagObst-v2"


class CubeBagCleanV1Env(CubeBagCleanEnv):
    """CubeBagClean-v1 (deprecated): the cube dropped in at reset; see
    :class:`CubeBagCleanEnv`."""

    ENV_ID = "CubeBagClean-v1"


class CubeBagObstV1Env(CubeBagObstEnv):
    """CubeBagObst-v1 (deprecated): the cube dropped in at reset; see
    :class:`CubeBagObstEnv`."""

    ENV_ID = "CubeBagObst-v1"


class CubeBagCleanV0Env(CubeBagCleanEnv):
    """CubeBagClean-v0 (deprecated): the tote without flap; see :class:`CubeBagCleanEnv`."""

    ENV_ID = "CubeBagClean-v0"


class CubeBagObstV0Env(CubeBagObstEnv):
    """CubeBagObst-v0 (deprecated): the tote without flap; see :class:`CubeBagObstEnv`."""

    ENV_ID = "CubeBagObst-v0"
