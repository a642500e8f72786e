"""``RealCubeBagEnv``: the bag task on the rig, with the sim env's spaces.

Its observation and action spaces are built exactly as
:class:`davs.envs.cube_bag.CubeBagEnv` builds them from the checkpoint's
:class:`~davs.envs.config.CubeBagConfig`, so a sim checkpoint of any method runs
unchanged through the same wrappers (:func:`davs.methods.wrappers.make_env`, with the
env id :data:`ENV_ID`). Everything the policy sees comes from the sensors
(:mod:`davs.real.perception`) and the arms' own poses, in sim units.

**Actions** (as the sim's task sheet): ``a[0:3]`` the EE velocity in units of
``ee_max_speed``, held for the sim's action time (:data:`SIM_ACTION_SECONDS`): the actor's
TCP target is its position plus ``a[0:3] * ee_max_speed * SIM_ACTION_SECONDS`` units;
``a[3:5]`` the camera's tangent move (norm capped at 1, times ``camera_max_step_deg``,
along the geodesic, clipped to the limits: :func:`davs.geometry.sphere.move_on_sphere`),
turned into the perceiver's TCP pose by :func:`davs.real.transforms.perceiver_tcp_pose`.
Both pass :class:`~davs.real.safety.SafetyLayer` and move at once.

**Observations**: ``image`` (the D435 depth in the sim camera's square view, quantised
over ``depth_range``, and the SOI heat map), ``ee`` (the actor's TCP normalised to the sim's
EE box about the rest pose), ``camera`` (pitch/yaw of the measured camera pose, normalised
to the sim's limits).

**info** has the keys the method wrappers read (``soi_world``, ``camera_world``,
``focus_world``, ``sphere_radius``, ``camera_pitch_yaw``, ``pitch_limits``, ``yaw_limits``,
``camera_max_step``, ``ring_pixels``, ``ring_visible_mask``), all perceived, and
``soi_prior_world`` (``(N, 3)``, world frame, units: the closed bag's rim at rest, from the
config or the sim tote's, :mod:`davs.real.prior`), which the DAVS wrapper builds from before
any SOI is perceived (the lid hides the rim at birth); the perceived
visibility (``cube_pixels``, ``cube_fraction``, ``ring_fraction``, ``success``), the
commands sent (``commands``: each arm's UR pose ``[x, y, z, rx, ry, rz]`` in its base
frame, or None), the safety events (``safety``) and ``reward_terms``.

**Success** is perceived: blue pixels over the policy image's area at least
``success_cube_fraction`` and SOI points visible over ``soi_points`` at least
``success_ring_fraction``. The reward is the sim's Eq. 6 on those perceived quantities.

**Reset**: ``scene_reset.before_birth(seed)`` (the sim lab rebuilds scene ``seed``), both
arms to their births (the camera along the sphere in steps, the actor in a straight line,
both through the safety layer), then ``scene_reset.after_birth(seed, poll)`` (on hardware
the operator confirms the scene; ``poll`` keeps the watchdogs alive meanwhile).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from davs.envs import spaces as env_spaces
from davs.envs.action import check_action
from davs.envs.config import CubeBagConfig
from davs.envs.reward import Visibility, is_success, reward
from davs.geometry import sphere
from davs.real.config import RealConfig
from davs.real.interfaces import Rig
from davs.real.perception import Perceiver
from davs.real.prior import prior_soi_world
from davs.real.safety import Command, SafetyLayer, SafetyStop
from davs.real.transforms import pitch_yaw_of_camera

__all__ = ["ENV_ID", "SIM_ACTION_SECONDS", "OperatorSceneReset", "RealCubeBagEnv",
           "SceneReset", "register"]

log = logging.getLogger(__name__)

#: the Gymnasium id :func:`register` gives this env (for ``make_env``)
ENV_ID = "davs/RealCubeBag-v0"
#: one sim action's duration (``SceneParams.time_step * substeps``: 8 steps of 2 ms; tested)
SIM_ACTION_SECONDS = 0.016
#: how far the camera may be off the sphere before a reset refuses to plan a path (m)
_SPHERE_TOLERANCE_M = 0.02


class SceneReset(Protocol):
    """How a scene gets (re)made between episodes."""

    def before_birth(self, seed: int | None) -> np.ndarray | None:
        """Called first; may return the handle's rest position (world, metres) for this
        episode (None: the config's ``rest_world_m``)."""

    def after_birth(self, seed: int | None, poll: Callable[[], None]) -> None:
        """Called with both arms at their births; call ``poll`` at least every 0.1 s."""


class OperatorSceneReset:
    """The hardware's scene reset: wait until ``confirm(timeout_s)`` returns True.

    Args:
        confirm: called repeatedly with a timeout (s); returns True once the operator has
            set up the scene (the CLI reads Enter from the terminal).
    """

    def __init__(self, confirm: Callable[[float], bool]) -> None:
        self.confirm = confirm

    def before_birth(self, seed: int | None) -> None:
        return None

    def after_birth(self, seed: int | None, poll: Callable[[], None]) -> None:
        while not self.confirm(0.1):
            poll()
        poll()


class RealCubeBagEnv(gym.Env):
    """The bag task on a :class:`~davs.real.interfaces.Rig` (module docstring).

    Args:
        rig: the hardware.
        config: the rig's config.
        env_config: the checkpoint's env config (spaces, limits, steps, thresholds).
        scene_reset: the scene-reset hook.
        step_failures: exception types that, raised while a step moves or senses, end
            the episode as truncated (``info["sim_failure"]`` the message, the last
            observation again, reward 0) instead of propagating: the sim backend's
            ``SimFailure`` for training, as the sim env ends such an episode (the safety
            layer has stopped both arms by then). Empty (default): everything propagates.
    """

    metadata = {"render_modes": []}

    def __init__(self, rig: Rig, config: RealConfig, env_config: CubeBagConfig,
                 scene_reset: SceneReset,
                 step_failures: tuple[type[BaseException], ...] = ()) -> None:
        self.rig, self.cfg, self.env_config = rig, config, env_config
        self.step_failures = tuple(step_failures)
        self.scene_reset = scene_reset
        ec = env_config
        if abs(config.radius_units - ec.sphere_radius) > 0.01 * ec.sphere_radius:
            raise ValueError(
                f"the config's sphere radius {config.radius_m:g} m at "
                f"{config.scale_m_per_unit:g} m/unit is {config.radius_units:.3f} units; the "
                f"checkpoint's camera was trained at {ec.sphere_radius:g} units")
        if (config.soi_source == "overhead") != (rig.overhead is not None):
            raise ValueError(f"soi_source={config.soi_source!r} needs "
                             f"{'an' if config.soi_source == 'overhead' else 'no'} overhead "
                             f"camera in the rig")
        n = ec.image_size
        self.observation_space = env_spaces.observation_space(ec.image_size)
        self.action_space = env_spaces.action_space()
        self.sim_pitch_limits = tuple(math.radians(v) for v in ec.pitch_limits_deg)
        self.sim_yaw_limits = tuple(math.radians(v) for v in ec.yaw_limits_deg)
        self.safety = SafetyLayer(config, rig.perceiver, rig.actor, self.sim_pitch_limits,
                                  self.sim_yaw_limits, None)
        # The rim is binned about the bag's axis: V0 less the task's focus offset (the rig's
        # world frame is the sim's, V0 at the sphere centre).
        self.perception = Perceiver(config, n, ec.fov_deg, ec.depth_range,
                                    config.camera.intrinsics(),
                                    axis_world_units=(config.centre_world_units
                                                      - np.asarray(ec.focus_offset)))
        self.t_world_pbase = config.perceiver.T_world_base.matrix()
        self.t_world_abase = config.actor.T_world_base.matrix()
        self.t_world_overhead = config.overhead.T_world_camera.matrix()
        self._rest_world_m = np.asarray(config.actor.rest_world_m, dtype=float)
        #: ``(N, 3)`` the prior SOI (world frame, units; :mod:`davs.real.prior`)
        self.soi_prior_world = prior_soi_world(config, env_config)
        self._t = 0
        self._done = True
        self._last: dict[str, Any] | None = None

    # ------------------------------------------------------------------ state
    @property
    def scale(self) -> float:
        return self.cfg.scale_m_per_unit

    def _actor_world_m(self) -> np.ndarray:
        return (self.t_world_abase @ self.rig.actor.tcp_pose())[:3, 3]

    def _camera_pose_world_m(self) -> np.ndarray:
        return self.t_world_pbase @ self.rig.perceiver.tcp_pose()

    def _pitch_yaw(self) -> tuple[float, float]:
        return pitch_yaw_of_camera(self._camera_pose_world_m()[:3, 3],
                                   np.asarray(self.cfg.centre_world_m))

    def _ee_box_units(self) -> tuple[np.ndarray, np.ndarray]:
        rest = self._rest_world_m / self.scale
        return (rest + np.asarray(self.env_config.ee_box_low),
                rest + np.asarray(self.env_config.ee_box_high))

    # ------------------------------------------------------------------ observation
    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, Any], Visibility]:
        ec, cfg = self.env_config, self.cfg
        t_cam = self._camera_pose_world_m()
        frame = self.rig.camera.frame()
        soi_frame = self.rig.overhead.frame() if self.rig.overhead is not None else None
        per = self.perception.perceive(frame, t_cam, soi_frame,
                                       self.t_world_overhead if soi_frame is not None else None)
        s = self.scale
        cam_units = t_cam[:3, 3] / s
        centre_units = cfg.centre_world_units
        pitch, yaw = pitch_yaw_of_camera(cam_units, centre_units)
        ee_units = self._actor_world_m() / s
        lo, hi = self._ee_box_units()
        ee = np.clip(2.0 * (ee_units - lo) / (hi - lo) - 1.0, -1, 1).astype(np.float32)
        (plo, phi), (ylo, yhi) = self.sim_pitch_limits, self.sim_yaw_limits
        cam = np.clip([2 * (pitch - plo) / (phi - plo) - 1, 2 * (yaw - ylo) / (yhi - ylo) - 1],
                      -1, 1).astype(np.float32)
        n = ec.image_size
        dist = per.cube_depth if math.isfinite(per.cube_depth) else ec.sphere_radius
        vis = Visibility(cube_fraction=per.cube_pixels / float(n * n),
                         ring_visible=int(per.ring_visible_mask.sum()),
                         ring_total=per.ring_total, camera_cube_distance=float(dist))
        obs = {"image": per.image, "ee": ee, "camera": cam}
        info = {
            "success": is_success(vis, ec.success_cube_fraction, ec.success_ring_fraction),
            "cube_pixels": per.cube_pixels,
            "cube_fraction": vis.cube_fraction,
            "ring_visible": vis.ring_visible,
            "ring_fraction": vis.ring_fraction,
            "ring_visible_mask": per.ring_visible_mask.copy(),
            "ring_pixels": np.nan_to_num(per.ring_pixels, nan=-1.0),
            "soi_world": per.soi_world.copy(),
            "soi_prior_world": self.soi_prior_world.copy(),
            "rim_pixels": per.rim_pixels,
            "camera_world": cam_units,
            "focus_world": centre_units.copy(),
            "sphere_radius": float(cfg.radius_units),
            "camera_pitch_yaw": np.array([pitch, yaw]),
            "pitch_limits": np.array(self.safety.pitch_limits_rad),
            "yaw_limits": np.array(self.safety.yaw_limits_rad),
            "camera_max_step": math.radians(ec.camera_max_step_deg),
            "ee_world": ee_units,
            "ee_rest_world": self._rest_world_m / s,
            "t": self._t,
            "sim_failure": None,
        }
        return obs, info, vis

    # ------------------------------------------------------------------ reset
    def _poll(self) -> None:
        self.safety.kick()
        self.safety.check_status()

    def _camera_path(self, target: tuple[float, float]) -> None:
        """Fly the camera along the sphere to ``target`` in steps the layer accepts."""
        cfg = self.cfg
        dist = float(np.linalg.norm(self._camera_pose_world_m()[:3, 3]
                                    - np.asarray(cfg.centre_world_m)))
        if abs(dist - cfg.radius_m) > _SPHERE_TOLERANCE_M:
            raise SafetyStop(f"reset: the camera is {dist:.3f} m from the sphere centre, not "
                             f"{cfg.radius_m:g} m; jog the perceiver to its birth pose first")
        self.safety.fly_camera(target, "reset (the camera's path to its birth)")

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        ec = self.env_config
        # Draws in a fixed order, used or not: camera (pitch, yaw), EE offset.
        cam_rand = (float(rng.uniform(*self.safety.pitch_limits_rad)),
                    float(rng.uniform(*self.safety.yaw_limits_rad)))
        ee_rand = rng.uniform(ec.ee_random_low, ec.ee_random_high)
        if ec.camera_birth == "fixed":
            cam_birth = tuple(math.radians(v) for v in ec.camera_fixed_deg)
        else:
            cam_birth = cam_rand
        offset = np.asarray(ec.ee_fixed_offset) if ec.ee_birth == "fixed" else ee_rand
        rest = self.scene_reset.before_birth(seed)
        self._rest_world_m = (np.asarray(rest, dtype=float) if rest is not None
                              else np.asarray(self.cfg.actor.rest_world_m, dtype=float))
        lo, hi = self._ee_box_units()
        self.safety.set_sim_box((lo * self.scale, hi * self.scale))
        self._camera_path(cam_birth)
        ee_birth_m = self._rest_world_m + offset * self.scale
        cmd = self.safety.actor_command(self.rig.actor.tcp_pose(), ee_birth_m, limit_step=False)
        if cmd.pose is None:
            raise SafetyStop("reset: the actor's path to its birth was refused: "
                             + "; ".join(cmd.events))
        self.safety.execute(None, cmd)
        self.scene_reset.after_birth(seed, self._poll)
        self._t = 0
        obs, info, vis = self._observe()
        self._last = {"vis": vis, "obs": obs, "info": info}
        self._done = False
        info["commands"] = {"perceiver": None, "actor": None}
        info["safety"] = []
        return obs, info

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray):
        if self._last is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended; call reset()")
        a = check_action(action, 5)
        ec = self.env_config
        self._t += 1
        self.safety.kick()
        # Camera: the sim camera's move (SphereCamera.move), then the safety layer.
        pitch0, yaw0 = self._pitch_yaw()
        a_up, a_side = float(a[3]), float(a[4])
        norm = math.hypot(a_up, a_side)
        if norm > 1.0:
            a_up, a_side = a_up / norm, a_side / norm
        step = math.radians(ec.camera_max_step_deg)
        target = sphere.move_on_sphere(pitch0, yaw0, a_up * step, a_side * step,
                                       self.sim_pitch_limits, self.sim_yaw_limits)
        pcmd: Command = self.safety.perceiver_command(self.rig.perceiver.tcp_pose(),
                                                      (pitch0, yaw0), target)
        # Actor: the sim's velocity held for one action, as a relative move.
        d_units = a[:3] * ec.ee_max_speed * SIM_ACTION_SECONDS
        acmd = self.safety.actor_command(self.rig.actor.tcp_pose(),
                                         self._actor_world_m() + d_units * self.scale)
        try:
            self.safety.execute(pcmd, acmd)
            obs, info, vis = self._observe()
        except self.step_failures as exc:
            log.warning("step %d failed, the episode ends: %s", self._t, exc)
            self._done = True
            info = {**self._last["info"], "t": self._t, "sim_failure": str(exc),
                    "success": False, "reward_terms": {"rigid": 0.0, "ring": 0.0, "final": 0.0},
                    "commands": {"perceiver": pcmd.ur_pose(), "actor": acmd.ur_pose()},
                    "safety": pcmd.events + acmd.events}
            obs = {k: np.copy(v) for k, v in self._last["obs"].items()}
            return obs, 0.0, False, True, info
        r, terms = reward(
            self._last["vis"], vis, self._t, t_max=ec.max_steps, radius=ec.sphere_radius,
            cube_threshold=ec.success_cube_fraction, ring_threshold=ec.success_ring_fraction,
            shaping_rigid=ec.shaping_rigid, shaping_ring=ec.shaping_ring,
            final_scale=ec.final_scale)
        self._last = {"vis": vis, "obs": obs, "info": info}
        info["reward_terms"] = terms
        info["commands"] = {"perceiver": pcmd.ur_pose(), "actor": acmd.ur_pose()}
        info["safety"] = pcmd.events + acmd.events
        terminated = bool(info["success"])
        truncated = (not terminated) and self._t >= ec.max_steps
        self._done = terminated or truncated
        return obs, float(r), terminated, truncated, info

    def close(self) -> None:
        self.rig.close()
        super().close()


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="davs.real.env:RealCubeBagEnv",
                     disable_env_checker=True, order_enforce=False)


register()
