"""Backend ``ur``: a Universal Robots arm over RTDE (ur-rtde).

One ``RTDEControlInterface`` / ``RTDEReceiveInterface`` pair per arm, used only from the
thread that made it (checked). Poses cross the wire as ``[x, y, z, rx, ry, rz]`` (metres,
axis-angle, base frame). On connecting, the TCP offset is set explicitly from the config
(``T_flange_camera`` or ``T_flange_tcp``; never the controller's current one) and the RTDE
watchdog is enabled; :meth:`URArm.wait` kicks it while a move runs, and reads the safety
status bits. :meth:`URArm.close` runs ``stopL``, ``stopScript`` and ``disconnect`` in
``finally`` blocks, so each runs whatever the previous one did.

Before ur-rtde is asked to connect, :func:`probe` opens a TCP connection to the RTDE port
(30004) with the config's ``connect_timeout_s``: a missing robot is reported as
:class:`RobotUnreachable`, naming its address, within that time.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from typing import Any

import numpy as np

from davs.real.config import ArmConfig, RealConfig, RtdeConfig
from davs.real.interfaces import Arm, DeviceUnavailable, SafetyStatus
from davs.real.transforms import matrix_from_ur_pose, ur_pose_from_matrix

__all__ = ["RTDE_PORT", "RobotUnreachable", "URArm", "connect_arms", "probe"]

log = logging.getLogger(__name__)

#: the RTDE port of every UR controller (ur-rtde cannot use another)
RTDE_PORT = 30004


class RobotUnreachable(DeviceUnavailable):
    """No UR controller answered at the configured address."""


def probe(host: str, port: int = RTDE_PORT, timeout_s: float = 3.0) -> None:
    """Raise :class:`RobotUnreachable` unless a TCP connection to ``host:port`` opens
    within ``timeout_s``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise RobotUnreachable(f"no UR robot at {host}:{port} ({reason} after at most "
                               f"{timeout_s:g} s)") from None


def _modules() -> Any:
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise RuntimeError("the ur backend needs ur-rtde: pip install -e '.[real]'") from exc
    from types import SimpleNamespace

    return SimpleNamespace(control=rtde_control, receive=rtde_receive, fake=False)


class URArm(Arm):
    """A UR arm (see the module docstring).

    Args:
        name: ``perceiver`` or ``actor`` (for messages).
        arm: the arm's config (host, TCP offset).
        rtde: RTDE settings (frequency, watchdog, timeouts).
        modules: stand-ins for ``rtde_control``/``rtde_receive`` (the fake); None: the real
            ones, after :func:`probe`.
    """

    def __init__(self, name: str, arm: ArmConfig, rtde: RtdeConfig,
                 modules: Any = None) -> None:
        self.name, self.host = name, arm.host
        self._rtde = rtde
        self._thread = threading.get_ident()
        self._closed = False
        if modules is None:
            probe(arm.host, RTDE_PORT, rtde.connect_timeout_s)
            modules = _modules()
        try:
            self._c = modules.control.RTDEControlInterface(arm.host, rtde.frequency_hz)
            self._r = modules.receive.RTDEReceiveInterface(arm.host, rtde.frequency_hz)
        except RuntimeError as exc:
            raise RobotUnreachable(f"no UR robot at {arm.host}:{RTDE_PORT} ({exc})") from None
        offset = ur_pose_from_matrix(arm.tcp_offset.matrix())
        if not self._c.setTcp(offset):
            raise RuntimeError(f"{name} at {arm.host}: setTcp({offset}) failed")
        if not self._c.setWatchdog(rtde.watchdog_min_hz):
            raise RuntimeError(f"{name} at {arm.host}: setWatchdog failed")
        log.info("%s connected at %s (TCP offset %s)", name, arm.host, offset)

    def _same_thread(self) -> None:
        if threading.get_ident() != self._thread:
            raise RuntimeError(f"{self.name}: its RTDE interfaces belong to another thread")
        if self._closed:
            raise RuntimeError(f"{self.name}: the connection is closed")

    def tcp_pose(self) -> np.ndarray:
        self._same_thread()
        return matrix_from_ur_pose(self._r.getActualTCPPose())

    def flange_pose(self) -> np.ndarray:
        """``getActualToolFlangePose`` (ur-rtde has it on the control interface): the flange,
        independent of the TCP offset."""
        self._same_thread()
        return matrix_from_ur_pose(self._c.getActualToolFlangePose())

    def reachable(self, pose: np.ndarray) -> bool:
        self._same_thread()
        p = ur_pose_from_matrix(pose)
        return bool(self._c.getInverseKinematicsHasSolution(p)
                    and self._c.isPoseWithinSafetyLimits(p))

    def move_to(self, pose: np.ndarray, speed_mps: float, acceleration_mps2: float) -> None:
        self._same_thread()
        p = ur_pose_from_matrix(pose)
        if not self._c.moveL(p, float(speed_mps), float(acceleration_mps2), True):
            raise RuntimeError(f"{self.name} at {self.host}: the controller refused moveL "
                               f"(status: {', '.join(self.safety_status().flags)})")

    def wait(self, timeout_s: float) -> None:
        self._same_thread()
        t0 = time.monotonic()
        period = 1.0 / self._rtde.frequency_hz
        while self._c.getAsyncOperationProgress() >= 0:
            self._c.kickWatchdog()
            st = self.safety_status()
            if st.halted:
                return  # the safety layer reads the same bits, latches and stops both arms
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"{self.name}: move not finished after {timeout_s:g} s")
            time.sleep(period)
        self._c.kickWatchdog()

    def stop(self) -> None:
        if not self._closed:
            self._c.stopL(2.0)

    def safety_status(self) -> SafetyStatus:
        self._same_thread()
        return SafetyStatus(int(self._r.getSafetyStatusBits()))

    def kick(self) -> None:
        self._same_thread()
        self._c.kickWatchdog()

    def close(self) -> None:
        if self._closed:
            return
        try:
            self._c.stopL(2.0)
        finally:
            try:
                self._c.stopScript()
            finally:
                try:
                    self._c.disconnect()
                finally:
                    self._r.disconnect()
                    self._closed = True


def connect_arms(cfg: RealConfig, modules: Any = None) -> tuple[URArm, URArm]:
    """Connect the perceiver, then the actor (a failure closes what was opened)."""
    perceiver = URArm("perceiver", cfg.perceiver, cfg.rtde, modules)
    try:
        actor = URArm("actor", cfg.actor, cfg.rtde, modules)
    except BaseException:
        perceiver.close()
        raise
    return perceiver, actor
