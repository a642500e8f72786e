"""The hardware interfaces of the rig: :class:`Arm` and :class:`RGBDCamera`.

Backends: ``ur`` (:mod:`davs.real.ur`, ur-rtde), ``realsense`` (:mod:`davs.real.realsense`,
pyrealsense2), ``sim`` (:mod:`davs.real.sim`, the PyBullet bag world as hardware) and the
in-process fake of ur-rtde (:mod:`davs.real.fake_ur`). Nothing privileged crosses these
interfaces: an arm reports its TCP pose and safety state, a camera colour, depth and
intrinsics.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Arm", "DeviceUnavailable", "Intrinsics", "RGBDCamera", "RGBDFrame", "Rig",
           "SafetyStatus"]


class DeviceUnavailable(ConnectionError):
    """A configured robot or camera cannot be reached (the message names it)."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels; pixel centres at integers, OpenCV convention)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        """``(3, 3)`` camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_deg(self) -> tuple[float, float]:
        """``(horizontal, vertical)`` field of view in degrees."""
        return (float(np.degrees(2 * np.arctan(self.width / (2 * self.fx)))),
                float(np.degrees(2 * np.arctan(self.height / (2 * self.fy)))))


@dataclass(frozen=True)
class RGBDFrame:
    """One aligned colour + depth frame.

    Attributes:
        color_rgb: ``(H, W, 3)`` uint8, RGB order.
        depth_m: ``(H, W)`` float32 depth along the optical axis in metres, aligned to the
            colour image; 0 where unknown.
        intrinsics: of the colour image (depth is aligned to it).
        timestamp_s: capture time (s, backend's clock).
    """

    color_rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: Intrinsics
    timestamp_s: float = 0.0


#: UR safety status bits (RTDE ``safety_status_bits``, bits 0-10)
SAFETY_BITS = ("normal", "reduced", "protective_stopped", "recovery", "safeguard_stopped",
               "system_emergency_stopped", "robot_emergency_stopped", "emergency_stopped",
               "violation", "fault", "stopped_due_to_safety")
#: the bits that halt the rig (everything but "normal" and "reduced")
HALT_BITS = SAFETY_BITS[2:]


@dataclass(frozen=True)
class SafetyStatus:
    """An arm's safety state, from the controller's safety status bits."""

    bits: int = 1  # bit 0: normal mode

    @property
    def flags(self) -> list[str]:
        return [name for i, name in enumerate(SAFETY_BITS) if self.bits >> i & 1]

    @property
    def halted(self) -> bool:
        """Any protective, safeguard or emergency stop, violation, fault or recovery mode."""
        return any(name in HALT_BITS for name in self.flags)


class Arm(abc.ABC):
    """A Cartesian arm. Poses are ``(4, 4)`` ``T_base_tcp`` in metres, base frame."""

    #: what to call it in messages ("perceiver", "actor")
    name: str = "arm"

    @abc.abstractmethod
    def tcp_pose(self) -> np.ndarray:
        """The actual TCP pose ``(4, 4)``."""

    def flange_pose(self) -> np.ndarray:
        """The actual flange pose ``(4, 4)`` ``T_base_flange`` (whatever TCP offset is set).

        Raises:
            NotImplementedError: the backend cannot report it.
        """
        raise NotImplementedError(f"{self.name}: this backend does not report its flange "
                                  f"pose")

    @abc.abstractmethod
    def reachable(self, pose: np.ndarray) -> bool:
        """Whether ``pose`` has an IK solution within the arm's safety limits."""

    @abc.abstractmethod
    def move_to(self, pose: np.ndarray, speed_mps: float, acceleration_mps2: float) -> None:
        """Start a linear move to ``pose``; returns at once (see :meth:`wait`)."""

    @abc.abstractmethod
    def wait(self, timeout_s: float) -> None:
        """Block until the last move has finished (``TimeoutError`` after ``timeout_s``)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate to rest now. Must be safe to call at any time, more than once."""

    @abc.abstractmethod
    def safety_status(self) -> SafetyStatus:
        """The controller's safety state."""

    def kick(self) -> None:  # noqa: B027 - optional hook
        """Keep a communication watchdog alive (no-op where there is none)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Stop and release the connection."""


class RGBDCamera(abc.ABC):
    """A colour + depth camera."""

    name: str = "camera"

    @abc.abstractmethod
    def frame(self) -> RGBDFrame:
        """The next aligned frame."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device."""


@dataclass
class Rig:
    """The hardware of one deployment.

    Attributes:
        perceiver: the arm carrying the camera (TCP = camera optical frame).
        actor: the arm holding the bag's handle.
        camera: the perceiver's RGB-D camera.
        overhead: the fixed overhead RGB-D camera (None when the SOI comes from ``camera``).
        closers: extra clean-up callables, run last by :meth:`close`.
    """

    perceiver: Arm
    actor: Arm
    camera: RGBDCamera
    overhead: RGBDCamera | None = None
    closers: list = field(default_factory=list)

    def stop(self) -> None:
        """Stop both arms (each attempted even if the other raises)."""
        errors = []
        for arm in (self.perceiver, self.actor):
            try:
                arm.stop()
            except Exception as exc:  # noqa: BLE001 - stop the other arm regardless
                errors.append(exc)
        if errors:
            raise errors[0]

    def close(self) -> None:
        """Stop, then release arms and cameras; every step is attempted."""
        for fn in (self.stop, self.perceiver.close, self.actor.close, self.camera.close,
                   *( [self.overhead.close] if self.overhead is not None else []),
                   *self.closers):
            try:
                fn()
            except Exception:  # noqa: BLE001 - release everything we can
                import logging

                logging.getLogger(__name__).exception("error while closing the rig")
