"""Backend ``realsense``: an Intel RealSense D435 through pyrealsense2.

Colour (RGB8) and depth (Z16) at the config's size and rate; depth aligned to colour
(``rs.align``) and then hole-filled (``rs.hole_filling_filter``, nearest from around);
depth in metres from the device's depth units; intrinsics read from the colour stream
(the config's are for the sim backend). ``playback_file`` plays a ``.db3`` recording
instead of a device (not in real time, so no frame is dropped); :func:`write_recording`
makes one from arrays with ``rs.software_device`` + ``rs.recorder`` (the tests use it).
pyrealsense2 needs the system library ``libusb-1.0-0``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from davs.real.config import CameraConfig
from davs.real.interfaces import DeviceUnavailable, Intrinsics, RGBDCamera, RGBDFrame

__all__ = ["RealSenseCamera", "write_recording"]

log = logging.getLogger(__name__)


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise RuntimeError(f"the realsense backend needs pyrealsense2 (pip install -e "
                           f"'.[real]') and the system library libusb-1.0-0: {exc}") from exc
    return rs


class RealSenseCamera(RGBDCamera):
    """A D435 (or a recording of one).

    Args:
        cam: size, rate and serial (``""``: the first device).
        name: for messages.
        playback_file: a ``.db3`` recording to play instead of a device.
        timeout_ms: longest wait for a frame.
    """

    def __init__(self, cam: CameraConfig, name: str = "camera",
                 playback_file: str | Path | None = None, timeout_ms: int = 5000) -> None:
        rs = _rs()
        self.name, self._timeout_ms = name, int(timeout_ms)
        self._pipe = rs.pipeline()
        conf = rs.config()
        if playback_file is not None:
            if not Path(playback_file).is_file():
                raise FileNotFoundError(f"no recording at {playback_file}")
            conf.enable_device_from_file(str(playback_file), repeat_playback=False)
        else:
            if cam.serial:
                conf.enable_device(cam.serial)
            conf.enable_stream(rs.stream.depth, cam.width, cam.height, rs.format.z16, cam.fps)
            conf.enable_stream(rs.stream.color, cam.width, cam.height, rs.format.rgb8, cam.fps)
        try:
            profile = self._pipe.start(conf)
        except RuntimeError as exc:
            what = f"recording {playback_file}" if playback_file else \
                f"D435 {cam.serial or '(first found)'}"
            raise DeviceUnavailable(f"{name}: cannot start the {what}: {exc}") from None
        dev = profile.get_device()
        if playback_file is not None:
            dev.as_playback().set_real_time(False)
        self._align = rs.align(rs.stream.color)
        # Mode 2, nearest from around: a hole takes its nearest neighbour's depth (never
        # pushes a surface away; mode 1, the default, filled the align step's holes on a
        # tilted plane with errors of up to 0.1 m in the recording test).
        self._holes = rs.hole_filling_filter(2)
        self._started = True

    def frame(self) -> RGBDFrame:
        fs = self._pipe.wait_for_frames(self._timeout_ms)
        fs = self._align.process(fs)
        depth, color = fs.get_depth_frame(), fs.get_color_frame()
        if not depth or not color:
            raise RuntimeError(f"{self.name}: frame without depth or colour")
        depth = self._holes.process(depth).as_depth_frame()
        z = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(depth.get_units())
        rgb = np.asanyarray(color.get_data()).copy()
        i = color.profile.as_video_stream_profile().get_intrinsics()
        intr = Intrinsics(float(i.fx), float(i.fy), float(i.ppx), float(i.ppy), int(i.width),
                          int(i.height))
        return RGBDFrame(rgb, z, intr, float(color.get_timestamp()) / 1e3)

    def close(self) -> None:
        if self._started:
            self._started = False
            self._pipe.stop()


def write_recording(path: str | Path, frames: list[tuple[np.ndarray, np.ndarray]],
                    intrinsics: Intrinsics, fps: int = 30, depth_units: float = 0.001) -> Path:
    """Write a D435-like ``.db3`` recording of ``(rgb (H, W, 3) uint8, depth_m (H, W))``
    frames: both streams with ``intrinsics``, depth-to-colour extrinsics identity."""
    rs = _rs()
    w, h = intrinsics.width, intrinsics.height
    dev = rs.software_device()
    ds, cs = dev.add_sensor("Depth"), dev.add_sensor("Color")
    ri = rs.intrinsics()
    ri.width, ri.height, ri.fx, ri.fy = w, h, intrinsics.fx, intrinsics.fy
    ri.ppx, ri.ppy, ri.model, ri.coeffs = intrinsics.cx, intrinsics.cy, rs.distortion.none, \
        [0.0] * 5

    def stream(kind, uid, bpp, fmt):
        s = rs.video_stream()
        s.type, s.index, s.uid, s.width, s.height = kind, 0, uid, w, h
        s.fps, s.bpp, s.fmt, s.intrinsics = fps, bpp, fmt, ri
        return s

    dp = ds.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16))
    cp = cs.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8))
    ds.add_read_only_option(rs.option.depth_units, depth_units)
    dev.create_matcher(rs.matchers.default)
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
    dp.register_extrinsics_to(cp, ext)
    rec = rs.recorder(str(path), dev)
    ds.open(dp)
    cs.open(cp)
    ds.start(lambda f: None)
    cs.start(lambda f: None)
    for k, (rgb, depth_m) in enumerate(frames):
        t = k * 1000.0 / fps
        z = np.clip(np.rint(np.asarray(depth_m) / depth_units), 0, 65535).astype(np.uint16)
        for sensor, prof, pix, bpp in ((ds, dp, z, 2), (cs, cp, np.ascontiguousarray(rgb), 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pix, bpp, bpp * w
            f.timestamp, f.domain, f.frame_number = t, rs.timestamp_domain.hardware_clock, k
            f.profile = prof.as_video_stream_profile()
            if sensor is ds:
                f.depth_units = depth_units
            sensor.on_video_frame(f)
        time.sleep(0.005)
    ds.stop()
    cs.stop()
    ds.close()
    cs.close()
    del rec  # the recorder writes the file when it is released
    return Path(path)
