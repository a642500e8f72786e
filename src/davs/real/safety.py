"""The one safety layer between the policy and the arms.

Every command passes :class:`SafetyLayer` before it reaches an arm:

* **camera**: pitch/yaw clamped to the config's limits intersected with the checkpoint's
  (:meth:`SafetyLayer.clamp_pitch_yaw`); a target whose TCP would move more than
  ``perceiver.max_step_m`` / ``max_step_deg`` is pulled back along the pitch/yaw step
  until it does not; a straight TCP path that enters the keep-out zone, or a pose without
  an IK solution (:meth:`~davs.real.interfaces.Arm.reachable`), is refused (the camera
  stays);
* **actor**: the target is clamped to the actor's box (the config's, intersected with the
  sim's EE box; a warning says where the config's box cuts the sim's, and each clamp says
  which box did it) and its step to ``actor.max_step_m``, cut where its path would enter the
  keep-out zone, and refused without an IK solution;
* **speed**: moves run at most at the arm's ``speed_mps`` / ``acceleration_mps2``;
* **stops**: before and during every move both arms' safety status bits are read; any
  protective, safeguard or emergency stop, violation, fault or recovery mode stops both
  arms and *latches*: every later command raises :class:`SafetyStop`. The layer never
  unlocks a protective stop (it has no code that could: clearing one is the operator's job
  on the pendant, and a new run). Any exception during a move, and SIGINT/SIGTERM inside
  :meth:`SafetyLayer.guard`, stop both arms too.

Each clamp is reported as a short text in :attr:`Command.events` (and the env's
``info["safety"]``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from davs.geometry import sphere
from davs.real.config import RealConfig
from davs.real.interfaces import Arm
from davs.real.transforms import (
    invert,
    perceiver_tcp_pose,
    pitch_yaw_of_camera,
    rotation_angle_deg,
    ur_pose_from_matrix,
)

__all__ = ["CAMERA_ARRIVAL_TOL_DEG", "Command", "Interrupted", "SafetyLayer", "SafetyStop",
           "segment_box_entry"]

log = logging.getLogger(__name__)

#: how close (degrees of arc on the sphere) :meth:`SafetyLayer.fly_camera` must bring the
#: camera to its target: a quarter of the sim's 2-degree camera step, and some 3 mm at the
#: shipped 0.6 m radius, well above a UR arm's repeatability
CAMERA_ARRIVAL_TOL_DEG = 0.25
#: a cut of the sim's EE box by the config's actor box smaller than this (m) is not reported
_BOX_CUT_TOL_M = 1e-3


class SafetyStop(RuntimeError):
    """The rig stopped for safety (protective/emergency stop, refused reset, ...)."""


class Interrupted(SafetyStop):
    """SIGINT or SIGTERM arrived; both arms were stopped."""


@dataclass
class Command:
    """One arm's command after the safety layer.

    Attributes:
        pose: ``(4, 4)`` ``T_base_tcp`` target (None: the arm does not move).
        events: what the layer changed or refused.
        pitch_yaw_rad: the camera target (perceiver only).
    """

    pose: np.ndarray | None
    events: list[str] = field(default_factory=list)
    pitch_yaw_rad: tuple[float, float] | None = None

    def ur_pose(self) -> list[float] | None:
        return None if self.pose is None else ur_pose_from_matrix(self.pose)


def segment_box_entry(a: np.ndarray, b: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray) -> float | None:
    """The first parameter ``t`` in [0, 1] where segment ``a -> b`` (``(3,)`` each) enters
    the closed box ``[lo, hi]``; None if it never does (slab method)."""
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-15:
            if a[k] < lo[k] or a[k] > hi[k]:
                return None
            continue
        u, v = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        if u > v:
            u, v = v, u
        t0, t1 = max(t0, u), min(t1, v)
        if t0 > t1:
            return None
    return t0


def _inside(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(np.all(p >= lo) and np.all(p <= hi))


class SafetyLayer:
    """Clamps, checks and executes commands for the two arms (module docstring).

    Args:
        cfg: the rig.
        perceiver, actor: the arms.
        sim_pitch_limits_rad, sim_yaw_limits_rad: the checkpoint's camera limits.
        sim_box_world_m: ``(low, high)`` the sim's EE box in the world frame (metres), or
            None to use the config's box alone.
    """

    def __init__(self, cfg: RealConfig, perceiver: Arm, actor: Arm,
                 sim_pitch_limits_rad: tuple[float, float] | None = None,
                 sim_yaw_limits_rad: tuple[float, float] | None = None,
                 sim_box_world_m: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.cfg, self.perceiver, self.actor = cfg, perceiver, actor
        plim = tuple(math.radians(v) for v in cfg.pitch_limits_deg)
        ylim = tuple(math.radians(v) for v in cfg.yaw_limits_deg)
        if sim_pitch_limits_rad is not None:
            plim = (max(plim[0], sim_pitch_limits_rad[0]), min(plim[1], sim_pitch_limits_rad[1]))
        if sim_yaw_limits_rad is not None:
            ylim = (max(ylim[0], sim_yaw_limits_rad[0]), min(ylim[1], sim_yaw_limits_rad[1]))
        if plim[0] >= plim[1] or ylim[0] >= ylim[1]:
            raise ValueError("the config's camera limits do not overlap the checkpoint's")
        self.pitch_limits_rad, self.yaw_limits_rad = plim, ylim
        self._warned_cut: set[str] = set()
        self.set_sim_box(sim_box_world_m)
        self.keep_out = (np.asarray(cfg.keep_out_low_world_m),
                         np.asarray(cfg.keep_out_high_world_m))
        self.t_world_pbase = cfg.perceiver.T_world_base.matrix()
        self.t_world_abase = cfg.actor.T_world_base.matrix()
        #: the reason of a latched stop (None: running)
        self.halted: str | None = None

    def set_sim_box(self, sim_box_world_m: tuple[np.ndarray, np.ndarray] | None) -> None:
        """The actor's box: the config's, intersected with the sim's EE box ``(low, high)``
        (world frame, metres; it moves with the episode's rest pose)."""
        a = self.cfg.actor
        rig_lo, rig_hi = np.asarray(a.box_low_world_m), np.asarray(a.box_high_world_m)
        lo, hi = rig_lo, rig_hi
        #: where the config's box cuts the sim's EE box: ``{"z high": metres, ...}``
        self.box_cut_m: dict[str, float] = {}
        self._sim_box = None
        if sim_box_world_m is not None:
            s_lo, s_hi = (np.asarray(b, dtype=float) for b in sim_box_world_m)
            self._sim_box = (s_lo, s_hi)
            lo, hi = np.maximum(rig_lo, s_lo), np.minimum(rig_hi, s_hi)
            for i, axis in enumerate("xyz"):
                for side, cut in (("low", rig_lo[i] - s_lo[i]), ("high", s_hi[i] - rig_hi[i])):
                    if cut > _BOX_CUT_TOL_M:
                        self.box_cut_m[f"{axis} {side}"] = float(cut)
        if np.any(lo >= hi):
            raise SafetyStop(f"the actor's box and the sim's EE box do not overlap "
                             f"({lo.round(3).tolist()} .. {hi.round(3).tolist()})")
        self.box_low_world_m, self.box_high_world_m = lo, hi
        # Once per set of cut sides: on the sim backend the rest pose, and so the amounts,
        # change a little with every scene.
        if self.box_cut_m and set(self.box_cut_m) != self._warned_cut:
            # The policy was trained to use the whole sim box: a rig box that cuts it clamps
            # the policy's targets (an event every step) and may hide the solution.
            log.warning("the config's actor box cuts the sim's EE box (%s); the policy's "
                        "targets beyond it are clamped. Widen actor.box_*_world_m if the rig "
                        "allows it", ", ".join(f"{k} by {v * 1e3:.0f} mm"
                                               for k, v in self.box_cut_m.items()))
            self._warned_cut = set(self.box_cut_m)

    # ------------------------------------------------------------------ camera
    def clamp_pitch_yaw(self, pitch_rad: float, yaw_rad: float) -> tuple[float, float,
                                                                          list[str]]:
        """Clamp to the camera limits; returns ``(pitch, yaw, events)``."""
        if not (math.isfinite(pitch_rad) and math.isfinite(yaw_rad)):
            raise ValueError(f"camera target must be finite, got {pitch_rad}, {yaw_rad}")
        p, y = sphere.clip_pitch_yaw(pitch_rad, yaw_rad, self.pitch_limits_rad,
                                     self.yaw_limits_rad)
        events = []
        if abs(p - pitch_rad) > 1e-9:
            events.append(f"perceiver: pitch {math.degrees(pitch_rad):.1f} clamped to "
                          f"{math.degrees(p):.1f} deg")
        mid = 0.5 * sum(self.yaw_limits_rad)
        wrapped = (yaw_rad - mid + math.pi) % (2.0 * math.pi) - math.pi + mid
        if abs(y - wrapped) > 1e-9:
            events.append(f"perceiver: yaw {math.degrees(yaw_rad):.1f} clamped to "
                          f"{math.degrees(y):.1f} deg")
        return p, y, events

    def camera_pose(self, pitch_rad: float, yaw_rad: float) -> np.ndarray:
        """``T_base_tcp`` of the perceiver for a camera at ``(pitch, yaw)``."""
        c = self.cfg
        return perceiver_tcp_pose(pitch_rad, yaw_rad, np.asarray(c.centre_world_m),
                                  c.radius_m, self.t_world_pbase)

    def perceiver_command(self, current_pose: np.ndarray, current_pitch_yaw: tuple[float,
                          float], target_pitch_yaw: tuple[float, float],
                          limit_step: bool = True) -> Command:
        """The perceiver's command for a camera target (module docstring).

        Args:
            current_pose: ``(4, 4)`` the perceiver's actual ``T_base_tcp``.
            current_pitch_yaw: the camera's pitch/yaw now (rad).
            target_pitch_yaw: the wanted pitch/yaw (rad).
            limit_step: apply the per-action step limits (False for reset paths, which
                :meth:`camera_path` splits into steps itself).
        """
        p, y, events = self.clamp_pitch_yaw(*target_pitch_yaw)
        pc = self.cfg.perceiver
        p0, y0 = current_pitch_yaw
        pose = self.camera_pose(p, y)
        if limit_step:
            frac = 1.0
            for _ in range(30):  # pull back along the pitch/yaw step until within limits
                dist = float(np.linalg.norm(pose[:3, 3] - current_pose[:3, 3]))
                rot = rotation_angle_deg(current_pose, pose)
                if dist <= pc.max_step_m + 1e-9 and rot <= pc.max_step_deg + 1e-9:
                    break
                frac *= 0.8 * min(pc.max_step_m / max(dist, 1e-12),
                                  pc.max_step_deg / max(rot, 1e-12), 1.0)
                p, y = p0 + frac * (p - p0), y0 + frac * (y - y0)
                pose = self.camera_pose(p, y)
            else:
                return Command(None, events + ["perceiver: step limit not met; camera stays"],
                               current_pitch_yaw)
            if frac < 1.0:
                events.append(f"perceiver: step scaled to {frac:.2f} (max_step_m "
                              f"{pc.max_step_m:g}, max_step_deg {pc.max_step_deg:g})")
        a_w = (self.t_world_pbase @ current_pose)[:3, 3]
        b_w = (self.t_world_pbase @ pose)[:3, 3]
        lo, hi = self.keep_out
        if not _inside(a_w, lo, hi) and segment_box_entry(a_w, b_w, lo, hi) is not None:
            return Command(None, events + ["perceiver: path enters the keep-out zone; "
                                           "camera stays"], current_pitch_yaw)
        if not self.perceiver.reachable(pose):
            return Command(None, events + ["perceiver: target not reachable (IK); camera "
                                           "stays"], current_pitch_yaw)
        return Command(pose, events, (p, y))

    # ------------------------------------------------------------------ actor
    def actor_command(self, current_pose: np.ndarray, target_world_m: np.ndarray,
                      limit_step: bool = True) -> Command:
        """The actor's command for a TCP position target (orientation kept).

        Args:
            current_pose: ``(4, 4)`` the actor's actual ``T_base_tcp``.
            target_world_m: ``(3,)`` wanted TCP position, world frame, metres.
            limit_step: apply ``max_step_m`` (False for reset paths).
        """
        tgt = np.asarray(target_world_m, dtype=float)
        if tgt.shape != (3,) or not np.all(np.isfinite(tgt)):
            raise ValueError(f"actor target must be 3 finite numbers, got {target_world_m!r}")
        events = []
        cur_w = (self.t_world_abase @ current_pose)[:3, 3]
        clipped = np.clip(tgt, self.box_low_world_m, self.box_high_world_m)
        if np.any(np.abs(clipped - tgt) > 1e-12):
            # Two kinds: the sim clamps its EE to its own box too (as in training); a clamp
            # by the rig's box alone means the config takes space the policy was given.
            by_sim = self._sim_box is not None and np.allclose(
                np.clip(tgt, *self._sim_box), clipped, rtol=0.0, atol=_BOX_CUT_TOL_M)
            events.append("actor: target clamped to the sim's EE box" if by_sim
                          else "actor: target clamped to the rig's box")
        step = clipped - cur_w
        n = float(np.linalg.norm(step))
        m = self.cfg.actor.max_step_m
        if limit_step and n > m:
            step *= m / n
            events.append(f"actor: step {n * 1e3:.1f} mm cut to {m * 1e3:.1f} mm")
        new_w = cur_w + step
        lo, hi = self.keep_out
        if _inside(cur_w, lo, hi):
            if _inside(new_w, lo, hi):
                return Command(None, events + ["actor: inside the keep-out zone; only moves "
                                               "out of it are allowed"])
        else:
            t = segment_box_entry(cur_w, new_w, lo, hi)
            if t is not None:
                # Stop 1 mm short of the zone.
                t = max(0.0, t - 1e-3 / max(float(np.linalg.norm(step)), 1e-12))
                new_w = cur_w + t * step
                events.append("actor: path cut at the keep-out zone")
        pose = current_pose.copy()
        pose[:3, 3] = (invert(self.t_world_abase) @ np.r_[new_w, 1.0])[:3]
        if not self.actor.reachable(pose):
            return Command(None, events + ["actor: target not reachable (IK); actor stays"])
        return Command(pose, events)

    # ------------------------------------------------------------------ execution
    def check_status(self) -> None:
        """Raise :class:`SafetyStop` (after stopping both arms) if any arm is halted, or if a
        stop was latched before."""
        if self.halted is None:
            for arm in (self.perceiver, self.actor):
                st = arm.safety_status()
                if st.halted:
                    self.halted = f"{arm.name}: safety status {', '.join(st.flags)}"
                    log.error("safety stop: %s", self.halted)
                    break
        if self.halted is not None:
            self.stop_all()
            raise SafetyStop(f"{self.halted}; clear it on the pendant and start a new run "
                             f"(the rig never unlocks a protective stop itself)")

    def stop_all(self) -> None:
        """Stop both arms, each attempted whatever the other does."""
        for arm in (self.perceiver, self.actor):
            try:
                arm.stop()
            except Exception:  # noqa: BLE001 - the other arm must still stop
                log.exception("could not stop the %s", arm.name)

    def camera_pitch_yaw(self) -> tuple[float, float]:
        """The perceiver camera's ``(pitch, yaw)`` (rad) on the sphere, from its TCP pose."""
        cam = (self.t_world_pbase @ self.perceiver.tcp_pose())[:3, 3]
        return pitch_yaw_of_camera(cam, np.asarray(self.cfg.centre_world_m))

    def fly_camera(self, target: tuple[float, float], what: str) -> None:
        """Fly the camera along the sphere's geodesic to ``target`` ``(pitch, yaw)`` (rad),
        in steps of 90 % of the largest step this layer accepts, each one clamped, checked
        and executed like a policy's command, until it is within
        :data:`CAMERA_ARRIVAL_TOL_DEG` of the target.

        Near the pole a small arc turns the TCP a lot, so the layer may scale a step down
        (the rotation limit); the path then falls short of its waypoints, and further steps
        from where the camera is make up the rest (a reset that ended short left the next
        episode's camera 15 degrees from its fixed birth).

        Raises:
            SafetyStop: a step was refused, or the camera did not arrive within a bounded
                number of steps (``what`` names the caller in the message).
        """
        cfg = self.cfg
        x = sphere.unit_from_pitch_yaw(*self.camera_pitch_yaw())
        y = sphere.unit_from_pitch_yaw(*target)
        angle = float(sphere.distance(x, y))
        step = 0.9 * min(math.radians(cfg.perceiver.max_step_deg),
                         cfg.perceiver.max_step_m / cfg.radius_m)
        n = max(1, math.ceil(angle / step))

        def go(wp: np.ndarray) -> None:
            cmd = self.perceiver_command(self.perceiver.tcp_pose(), self.camera_pitch_yaw(),
                                         (float(wp[0]), float(wp[1])))
            if cmd.pose is None:
                raise SafetyStop(f"{what}: the camera's path was refused: "
                                 + "; ".join(cmd.events))
            self.execute(cmd, None)

        for t in np.linspace(0, 1, n + 1)[1:]:
            go(sphere.pitch_yaw_from_unit(sphere.geodesic(x, y, float(t))))
        tol = math.radians(CAMERA_ARRIVAL_TOL_DEG)
        for _ in range(10 * n + 10):
            here = sphere.unit_from_pitch_yaw(*self.camera_pitch_yaw())
            left = float(sphere.distance(here, y))
            if left <= tol:
                return
            go(sphere.pitch_yaw_from_unit(sphere.geodesic(here, y, min(1.0, step / left))))
        here = sphere.unit_from_pitch_yaw(*self.camera_pitch_yaw())
        left = float(sphere.distance(here, y))
        if left > tol:
            raise SafetyStop(f"{what}: the camera stopped {math.degrees(left):.2f} deg from "
                             f"its target after {11 * n + 10} steps")

    def execute(self, perceiver_cmd: Command | None, actor_cmd: Command | None) -> None:
        """Move both arms at once and wait for both; stop both on any error."""
        self.check_status()
        timeout = self.cfg.rtde.move_timeout_s
        try:
            moving = []
            for arm, cmd, ac in ((self.perceiver, perceiver_cmd, self.cfg.perceiver),
                                 (self.actor, actor_cmd, self.cfg.actor)):
                if cmd is not None and cmd.pose is not None:
                    arm.move_to(cmd.pose, ac.speed_mps, ac.acceleration_mps2)
                    moving.append(arm)
            t0 = time.monotonic()
            for arm in moving:
                arm.wait(max(0.0, timeout - (time.monotonic() - t0)))
            self.check_status()
        except BaseException:
            self.stop_all()
            raise

    def kick(self) -> None:
        """Kick both arms' watchdogs."""
        self.perceiver.kick()
        self.actor.kick()

    @contextlib.contextmanager
    def guard(self, signals: bool = True) -> Iterator[None]:
        """SIGINT/SIGTERM raise :class:`Interrupted` inside; any exception stops both arms.

        Signal handlers are installed only in the main thread (elsewhere Python forbids it)
        and restored on exit.

        Args:
            signals: install the signal handlers; False for a caller whose own stop flag
                handles the signals (``davs finetune``'s, installed before the rig opens).
        """
        import threading

        previous = {}

        def handler(signum, _frame):
            raise Interrupted(f"{signal.Signals(signum).name} received: both arms stopped")

        if signals and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                previous[s] = signal.signal(s, handler)
        try:
            yield
        except BaseException:
            self.stop_all()
            raise
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
