"""An in-process fake of ur-rtde's ``RTDEControlInterface`` / ``RTDEReceiveInterface``.

Same class and method names and parameters as ur-rtde 1.6 (checked against the real
classes by the tests where ur-rtde is installed), backed by one :class:`FakeController`
per host that records every call. It moves instantly, reports an asynchronous move as in
progress for ``busy_polls`` polls, has a reach-sphere IK, and its safety status bits can
be set to simulate a protective or emergency stop. It never opens a socket.

Use :func:`fake_modules` to get objects that stand in for the ``rtde_control`` and
``rtde_receive`` modules (``URArm(..., modules=fake_modules(...))``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["FakeController", "FakeRTDEControlInterface", "FakeRTDEReceiveInterface",
           "fake_modules"]

PROTECTIVE_STOP_BITS = 1 << 2 | 1 << 10
EMERGENCY_STOP_BITS = 1 << 6 | 1 << 7 | 1 << 10


@dataclass
class FakeController:
    """The state of one fake UR controller.

    Attributes:
        host: its address.
        tcp_pose: ``[x, y, z, rx, ry, rz]`` the actual TCP pose (base frame).
        safety_bits: RTDE safety status bits (1 = normal mode).
        reach_m, min_reach_m: the IK's reach sphere about the base origin.
        busy_polls: ``getAsyncOperationProgress`` polls an async move stays in progress.
        calls: ``(method, args)`` of every call, in order.
        fail: method name -> exception raised when it is called.
        on_poll: called at each progress poll (tests use it to trigger stops mid-move).
    """

    host: str
    tcp_pose: list[float] = field(default_factory=lambda: [0.5, 0.0, 0.5, 0.0, 3.14159, 0.0])
    safety_bits: int = 1
    reach_m: float = 1.3
    min_reach_m: float = 0.1
    busy_polls: int = 2
    calls: list[tuple[str, tuple]] = field(default_factory=list)
    fail: dict[str, BaseException] = field(default_factory=dict)
    on_poll: Any = None
    watchdog_hz: float | None = None
    tcp_offset: list[float] | None = None
    script_running: bool = True
    connected: bool = True
    _busy: int = 0

    def record(self, name: str, *args: Any) -> None:
        self.calls.append((name, args))
        if name in self.fail:
            raise self.fail[name]

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def reachable(self, pose: list[float]) -> bool:
        d = float(np.linalg.norm(np.asarray(pose[:3], dtype=float)))
        return self.min_reach_m <= d <= self.reach_m

    @property
    def stopped(self) -> bool:
        return bool(self.safety_bits & ~0b11)


class FakeRTDEControlInterface:
    """Fake ``rtde_control.RTDEControlInterface`` (the methods the ur backend uses)."""

    def __init__(self, hostname: str, frequency: float = -1.0, flags: int = 1,
                 ur_cap_port: int = 50002, rt_priority: int = 0,
                 *, _controllers: dict[str, FakeController]) -> None:
        if hostname not in _controllers:
            raise RuntimeError(f"Error: Could not connect to: {hostname} at 30004, verify the "
                               f"IPconnect: Connection refused")
        self._c = _controllers[hostname]
        self._c.record("RTDEControlInterface", hostname, frequency)

    def setTcp(self, tcp_offset: list[float]) -> bool:  # noqa: N802 - ur-rtde's names
        self._c.record("setTcp", list(tcp_offset))
        self._c.tcp_offset = list(tcp_offset)
        return True

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:  # noqa: N802
        self._c.record("setWatchdog", min_frequency)
        self._c.watchdog_hz = min_frequency
        return True

    def getActualToolFlangePose(self) -> list[float]:  # noqa: N802
        """The flange: the TCP pose times the inverse of the TCP offset."""
        from davs.real.transforms import invert, matrix_from_ur_pose, ur_pose_from_matrix

        self._c.record("getActualToolFlangePose")
        offset = matrix_from_ur_pose(self._c.tcp_offset or [0.0] * 6)
        return ur_pose_from_matrix(matrix_from_ur_pose(self._c.tcp_pose) @ invert(offset))

    def kickWatchdog(self) -> bool:  # noqa: N802
        self._c.record("kickWatchdog")
        return True

    def getInverseKinematicsHasSolution(self, x: list[float], qnear: list[float] = (),  # noqa: N802
                                        max_position_error: float = 1e-10,
                                        max_orientation_error: float = 1e-10) -> bool:
        self._c.record("getInverseKinematicsHasSolution", list(x))
        return self._c.reachable(x)

    def isPoseWithinSafetyLimits(self, pose: list[float]) -> bool:  # noqa: N802
        self._c.record("isPoseWithinSafetyLimits", list(pose))
        return self._c.reachable(pose)

    def moveL(self, pose: list[float], speed: float = 0.25, acceleration: float = 1.2,  # noqa: N802
              asynchronous: bool = False) -> bool:
        self._c.record("moveL", list(pose), speed, acceleration, asynchronous)
        if self._c.stopped or not self._c.script_running:
            return False  # the controller refuses to move while stopped
        self._c.tcp_pose = list(pose)
        self._c._busy = self._c.busy_polls if asynchronous else 0
        return True

    def getAsyncOperationProgress(self) -> int:  # noqa: N802
        self._c.record("getAsyncOperationProgress")
        if self._c.on_poll is not None:
            self._c.on_poll(self._c)
        if self._c._busy > 0:
            self._c._busy -= 1
            return 1
        return -1

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:  # noqa: N802
        self._c.record("stopL", a)
        self._c._busy = 0

    def stopScript(self) -> None:  # noqa: N802
        self._c.record("stopScript")
        self._c.script_running = False

    def isConnected(self) -> bool:  # noqa: N802
        return self._c.connected

    def disconnect(self) -> None:
        self._c.record("disconnect[control]")


class FakeRTDEReceiveInterface:
    """Fake ``rtde_receive.RTDEReceiveInterface``."""

    def __init__(self, hostname: str, frequency: float = -1.0, variables: list[str] = (),
                 verbose: bool = False, use_upper_range_registers: bool = False,
                 rt_priority: int = 0, *, _controllers: dict[str, FakeController]) -> None:
        if hostname not in _controllers:
            raise RuntimeError(f"Error: Could not connect to: {hostname} at 30004")
        self._c = _controllers[hostname]
        self._c.record("RTDEReceiveInterface", hostname, frequency)

    def getActualTCPPose(self) -> list[float]:  # noqa: N802
        return list(self._c.tcp_pose)

    def getSafetyStatusBits(self) -> int:  # noqa: N802
        self._c.record("getSafetyStatusBits")
        return self._c.safety_bits

    def isProtectiveStopped(self) -> bool:  # noqa: N802
        return bool(self._c.safety_bits & 1 << 2)

    def isEmergencyStopped(self) -> bool:  # noqa: N802
        return bool(self._c.safety_bits & 1 << 7)

    def isConnected(self) -> bool:  # noqa: N802
        return self._c.connected

    def disconnect(self) -> None:
        self._c.record("disconnect[receive]")


def fake_modules(*controllers: FakeController) -> SimpleNamespace:
    """Stand-ins for the ``rtde_control`` / ``rtde_receive`` modules serving ``controllers``
    (by host); any other host is refused as an unreachable robot."""
    table = {c.host: c for c in controllers}

    def control(*a: Any, **k: Any) -> FakeRTDEControlInterface:
        return FakeRTDEControlInterface(*a, **k, _controllers=table)

    def receive(*a: Any, **k: Any) -> FakeRTDEReceiveInterface:
        return FakeRTDEReceiveInterface(*a, **k, _controllers=table)

    return SimpleNamespace(control=SimpleNamespace(RTDEControlInterface=control),
                           receive=SimpleNamespace(RTDEReceiveInterface=receive),
                           controllers=table, fake=True)
