"""Backend ``sim``: the PyBullet bag world as the rig's hardware.

:class:`SimLab` runs the sim env the checkpoint was trained on (its env id, so its task
version, and its config) for the scene only: shape, dynamics and cube drop come from its
``reset(seed)``, so scene ``seed`` here is scene ``seed`` of ``davs evaluate``. The lab is
placed in the config's world frame with the sim's focus V0 on the config's sphere centre
(``pybullet = world_m / scale + offset``). What it offers goes through the hardware
interfaces only:

* :class:`SimArm` ``perceiver``: a kinematic arm whose TCP is the camera (instant moves);
* :class:`SimArm` ``actor``: the sim's end-effector. A move to a target ``d`` away runs
  ``max(action time, d / speed)`` of physics (the action time is the sim's 16 ms) at
  constant velocity under the sim's force limit, so a full-speed action displaces as in
  training when the speed cap allows it;
* :class:`SimCamera` ``camera`` and ``overhead``: colour + depth at the config's size with
  its intrinsics (the D435's), rendered by PyBullet; the tote is cloth-coloured with a green
  rim (:class:`davs.sim.markers.RimPaint`) and the cube blue.

Reachability is a reach sphere about each base (no IK model). No rim vertex, cube pose or
success flag crosses these interfaces; :meth:`SimLab.ground_truth` gives them to the
deploy's scorer only. So the prior SOI (the DAVS's rim before any is perceived) is not the
lab's settled rim either: :class:`~davs.real.env.RealCubeBagEnv` takes the same default as on
hardware, the tote's rim at rest rebuilt from the env config (:mod:`davs.real.prior`), or
the config's ``prior_soi_world_m``.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Any

import numpy as np

from davs.envs.config import CubeBagConfig
from davs.real.config import CameraConfig, RealConfig
from davs.real.interfaces import Arm, RGBDCamera, RGBDFrame, Rig, SafetyStatus
from davs.real.transforms import (
    gl_view_from_camera_pose,
    invert,
    make_transform,
    pitch_yaw_of_camera,
    projection_from_intrinsics,
)

__all__ = ["SimArm", "SimCamera", "SimLab", "SimSceneReset"]

log = logging.getLogger(__name__)

#: render clip planes of the sim cameras (units)
NEAR, FAR = 0.05, 20.0


class SimLab:
    """The simulated lab (module docstring).

    Args:
        cfg: the rig.
        env_id: the checkpoint's env id (task version).
        env_config: the checkpoint's env config.
    """

    def __init__(self, cfg: RealConfig, env_id: str, env_config: CubeBagConfig) -> None:
        import gymnasium as gym

        import davs  # noqa: F401 - registers the envs
        from davs.sim.markers import RimPaint

        self.cfg, self.env_id = cfg, env_id
        # The lab's own births are fixed: RealCubeBagEnv draws and drives the births.
        kw = env_config.replace(camera_birth="fixed", ee_birth="fixed").gym_kwargs()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            self.env = gym.make(env_id, **kw).unwrapped
        self.env_config = self.env.config
        self.paint = RimPaint(self.env.scene)
        self.offset_units: np.ndarray | None = None
        self.scale = cfg.scale_m_per_unit
        self.perceiver = SimArm(self, "perceiver")
        self.actor = SimArm(self, "actor")
        self.camera = SimCamera(self, cfg.camera, "camera", self.perceiver)
        self.overhead = SimCamera(self, cfg.overhead, "overhead", None)
        self.reset_scene(0)  # a scene to stand in until the first reset
        # The perceiver starts at the camera's birth pose (as an operator would jog it).
        p, y = (math.radians(v) for v in self.env_config.camera_fixed_deg)
        from davs.real.transforms import perceiver_tcp_pose

        self.perceiver.pose = perceiver_tcp_pose(p, y, np.asarray(cfg.centre_world_m),
                                                 cfg.radius_m, self.perceiver.t_world_base)

    # ------------------------------------------------------------------ frames
    def world_m_to_pybullet(self, p_world_m: np.ndarray) -> np.ndarray:
        return np.asarray(p_world_m, dtype=float) / self.scale + self.offset_units

    def pybullet_to_world_m(self, p_pyb: np.ndarray) -> np.ndarray:
        return (np.asarray(p_pyb, dtype=float) - self.offset_units) * self.scale

    # ------------------------------------------------------------------ scene
    def reset_scene(self, seed: int | None) -> np.ndarray:
        """Build scene ``seed`` (the sim env's reset) and paint it; returns the handle's rest
        position in the world (metres), which an operator would measure."""
        self.env.reset(seed=seed)
        self.offset_units = self.env.camera.focus_world - self.cfg.centre_world_units
        self.paint.attach()
        rest = self.pybullet_to_world_m(self.env.scene.ee_world())
        log.debug("sim lab scene %s: handle rest %s m", seed, rest.round(4))
        return rest

    def rig(self, soi_source: str) -> Rig:
        """The lab's hardware (the overhead camera only for ``soi_source="overhead"``)."""
        return Rig(self.perceiver, self.actor, self.camera,
                   self.overhead if soi_source == "overhead" else None,
                   closers=[self.close])

    def ground_truth(self) -> dict[str, Any]:
        """For the scorer only: the true rim ``(N, 3)`` and cube ``(3,)`` (world frame,
        units) and the sim's own success test at the camera's pose now."""
        sc = self.env.scene
        rim = sc.bag_nodes_world()[sc.mesh.rim] - self.offset_units
        cam = self.perceiver.camera_world_m() / self.scale + self.offset_units
        pitch, yaw = pitch_yaw_of_camera(cam, self.env.camera.focus_world)
        with self.paint.hidden():
            v = self.env.view_from(math.degrees(pitch), math.degrees(yaw))
        return {"rim_world": rim, "cube_world": sc.cube_world() - self.offset_units,
                "success": bool(v["success"]), "cube_pixels": int(v["cube_pixels"]),
                "ring_fraction": float(v["ring_fraction"])}

    def check_physics(self) -> None:
        """Raise ``SimFailure`` if the cloth blew up or the cube left the bag."""
        sc = self.env.scene
        sc.check(sc.bag_nodes_world(), self.env_config.max_stretch, bag_box_margin=0.3)

    def close(self) -> None:
        self.env.close()


class SimSceneReset:
    """The scene-reset hook of :class:`~davs.real.env.RealCubeBagEnv` for the lab: rebuild
    scene ``seed`` before the arms go to their births."""

    def __init__(self, lab: SimLab) -> None:
        self.lab = lab

    def before_birth(self, seed: int | None) -> np.ndarray | None:
        return self.lab.reset_scene(seed)

    def after_birth(self, seed: int | None, poll: Any) -> None:
        return None


class SimArm(Arm):
    """An arm of the lab: ``perceiver`` (kinematic) or ``actor`` (the sim's EE)."""

    def __init__(self, lab: SimLab, name: str) -> None:
        self.lab, self.name = lab, name
        ac = lab.cfg.perceiver if name == "perceiver" else lab.cfg.actor
        self.arm_cfg = ac
        self.t_world_base = ac.T_world_base.matrix()
        self.pose = np.eye(4)
        self._target: tuple[np.ndarray, float] | None = None
        self.status = SafetyStatus(1)
        #: perceiver: the camera's true ``T_flange_camera`` (None: exactly the config's TCP
        #: offset). The arm moves its flange so that flange @ config offset = the commanded
        #: TCP; the camera renders at flange @ this (hand-eye calibration's known truth).
        self.true_flange_camera: np.ndarray | None = None
        if name == "actor":
            self._orientation = make_transform((0, 0, 0), ac.tcp_rpy_world_deg)[:3, :3]

    def camera_world_m(self) -> np.ndarray:
        return (self.t_world_base @ self.pose)[:3, 3]

    def tcp_pose(self) -> np.ndarray:
        if self.name == "perceiver":
            return self.pose.copy()
        t = np.eye(4)
        t[:3, :3] = self._orientation
        t[:3, 3] = self.lab.pybullet_to_world_m(self.lab.env.scene.ee_world())
        return invert(self.t_world_base) @ t

    def flange_pose(self) -> np.ndarray:
        return self.tcp_pose() @ invert(self.arm_cfg.tcp_offset.matrix())

    def camera_pose(self) -> np.ndarray:
        """The perceiver camera's true ``T_base_camera``."""
        if self.true_flange_camera is None:
            return self.pose.copy()
        return self.flange_pose() @ self.true_flange_camera

    def reachable(self, pose: np.ndarray) -> bool:
        d = float(np.linalg.norm(pose[:3, 3]))
        return self.arm_cfg.min_reach_m <= d <= self.arm_cfg.reach_m

    def move_to(self, pose: np.ndarray, speed_mps: float, acceleration_mps2: float) -> None:
        if self.status.halted:
            raise RuntimeError(f"{self.name}: the controller refused the move (stopped)")
        self._target = (np.asarray(pose, dtype=float).copy(), float(speed_mps))

    def wait(self, timeout_s: float) -> None:
        if self._target is None:
            return
        pose, speed = self._target
        self._target = None
        if self.name == "perceiver":
            self.pose = pose
            return
        lab = self.lab
        sc = lab.env.scene
        goal = lab.world_m_to_pybullet((self.t_world_base @ pose)[:3, 3])
        d = goal - sc.ee_world()
        dt = sc.params.time_step
        action_s = dt * sc.params.substeps
        t = max(action_s, float(np.linalg.norm(d)) / (speed / lab.scale))
        steps = math.ceil(t / dt - 1e-9)
        sc.step(d / (steps * dt), n_steps=steps)
        lab.check_physics()

    def stop(self) -> None:
        self._target = None

    def safety_status(self) -> SafetyStatus:
        return self.status


class SimCamera(RGBDCamera):
    """A camera of the lab: on the perceiver's TCP, or fixed (the overhead)."""

    def __init__(self, lab: SimLab, cam: CameraConfig, name: str, arm: SimArm | None) -> None:
        self.lab, self.cam, self.name, self.arm = lab, cam, name, arm
        self.intrinsics = cam.intrinsics()
        self.projection = projection_from_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy,
                                                     cam.width, cam.height, NEAR, FAR)

    def pose_world_m(self) -> np.ndarray:
        if self.arm is not None:
            return self.arm.t_world_base @ self.arm.camera_pose()
        return self.cam.T_world_camera.matrix()

    def frame(self) -> RGBDFrame:
        lab = self.lab
        t = self.pose_world_m().copy()
        t[:3, 3] = lab.world_m_to_pybullet(t[:3, 3])
        lab.paint.update()
        depth, _, rgb = lab.env.scene.render(gl_view_from_camera_pose(t), self.projection,
                                             self.cam.width, self.cam.height, NEAR, FAR,
                                             rgb=True)
        depth_m = depth * np.float32(lab.scale)
        depth_m[depth >= FAR * 0.999] = 0.0  # nothing there: unknown, as on the D435
        return RGBDFrame(rgb, depth_m, self.intrinsics)
