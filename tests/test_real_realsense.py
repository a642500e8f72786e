"""The realsense backend on a recording made here (rs.software_device + rs.recorder)."""

import math

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 cannot load (libusb-1.0-0?)")
pytest.importorskip("cv2")

from _real_synth import ring_frame  # noqa: E402

from davs.real import perception as P  # noqa: E402
from davs.real.config import load_config  # noqa: E402
from davs.real.interfaces import Intrinsics  # noqa: E402
from davs.real.realsense import RealSenseCamera, write_recording  # noqa: E402
from davs.real.transforms import camera_pose_world  # noqa: E402

INTR = Intrinsics(612.0, 616.0, 318.0, 243.0, 640, 480)
CENTRE = np.array([0.0, 0.0, 0.1])


def test_recording_plays_back_as_aligned_metric_frames(tmp_path):
    t = camera_pose_world(CENTRE, 0.6, math.radians(-70.0), math.radians(100.0))
    synth = ring_frame(INTR, t, CENTRE, 0.1, 0.01)
    frames = [(synth.color_rgb, synth.depth_m)] * 3
    path = write_recording(tmp_path / "ring.db3", frames, INTR)
    assert path.stat().st_size < 2_000_000
    cam = RealSenseCamera(load_config().camera, playback_file=path)
    try:
        f = cam.frame()
    finally:
        cam.close()
    assert f.intrinsics == INTR  # read from the recording's colour stream
    np.testing.assert_array_equal(f.color_rgb, synth.color_rgb)
    # Depth: millimetre units, aligned to colour (identity extrinsics), the align step's
    # holes (3.5 % of the pixels here) filled from their neighbours.
    err = np.abs(f.depth_m - synth.depth_m)[5:-5, 5:-5]
    assert np.mean(err <= 1.5e-3) > 0.999
    # The played-back frame gives the ring back through perception.
    mask = P.hsv_mask(f.color_rgb, (40, 80, 40), (85, 255, 255))
    pts = P.rim_points_world(mask, f, t, (0.05, 3.0), 100000)
    rr = np.hypot(pts[:, 0] - CENTRE[0], pts[:, 1] - CENTRE[1])
    assert len(pts) > 500 and np.all(np.abs(rr - 0.1) < 0.005 + 0.004)


def test_missing_recording_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no recording"):
        RealSenseCamera(load_config().camera, playback_file=tmp_path / "none.db3")
