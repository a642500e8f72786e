"""The DAVS geometry on its own (numpy only): your own key-points, its numbers, its picture.

Builds the Dynamic Active Vision Space (the paper's Algorithm 2) for a hand-made bag
opening, prints its centroid O0, the sector angles and the allowed directions, walks the
camera along the sector's middle direction in 2-degree steps, and saves the picture::

    python examples/davs_geometry.py                    # writes runs/examples/davs.png
    python examples/davs_geometry.py --out /tmp/x --steps 5

``davs.geometry`` needs numpy and scipy only; the picture (``davs.viz.save_davs_png``)
needs matplotlib. No simulator is involved.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from davs.geometry import build_davs, camera_position, pitch_yaw_from_unit, step_camera
from davs.viz import save_davs_png

#: the focus V0 and the viewing sphere's radius, as in the envs (world units)
CENTER = np.array([0.0, 0.0, 0.0])
RADIUS = 3.0


def opening(n: int = 24) -> np.ndarray:
    """``(n, 3)`` key-points of a bag opening: an ellipse 0.6 by 0.25 units, tilted 20 degrees
    about the y axis, with a dent in one side, centred 0.9 above V0 and a little towards
    the camera (any ring well above V0 will do)."""
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    x = 0.6 * np.cos(a)
    y = 0.25 * np.sin(a) * (1.0 - 0.3 * np.exp(-((a - math.pi / 2) ** 2) / 0.2))
    z = np.zeros_like(a)
    t = math.radians(20.0)
    pts = np.stack([x * math.cos(t) - z * math.sin(t), y, x * math.sin(t) + z * math.cos(t)], 1)
    return pts + CENTER + np.array([0.3, -0.15, 0.9])


def deg(pitch_yaw: tuple[float, float]) -> str:
    return "pitch {:6.1f}, yaw {:6.1f}".format(*(math.degrees(v) for v in pitch_yaw))


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/examples", help="output folder (default %(default)s)")
    ap.add_argument("--steps", type=int, default=20, help="camera steps to walk (default 20)")
    ap.add_argument("--omega", type=float, default=1.0, help="the sector's omega in [0, 1]")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    soi = opening()
    pitch, yaw = math.radians(-35.0), math.radians(60.0)  # the envs' fixed camera birth
    cam = camera_position(CENTER, RADIUS, pitch, yaw)
    d = build_davs(soi, cam, CENTER, RADIUS)
    first = d
    print(f"{len(soi)} key-points; the polygon keeps {len(d.hull_indices)}")
    print("camera P0 :", deg((pitch, yaw)), "| inside M':", d.inside)
    print("centroid O0:", deg(pitch_yaw_from_unit((d.centroid - CENTER) / RADIUS)),
          f"| Karcher mean in {d.karcher.iterations} iterations")
    print(f"theta1 {math.degrees(d.theta1):.1f} deg, theta2 {math.degrees(d.theta2):.1f} deg;"
          f" omega {args.omega} allows angles {np.degrees(d.sector(args.omega)).round(1)} deg"
          " (from v2 towards v1; v0, towards O0, is at theta2)")
    for u in (-1.0, 0.0, 1.0):
        print(f"  u = {u:+.0f}: unit tangent {d.direction(u, args.omega).round(3)}")

    # Walk the camera: each step rebuilds the DAVS at the new pose and moves 2 degrees
    # along u = 0 (towards O0), as the `davs` method's wrapper does with the policy's u.
    taken = 0
    while taken < args.steps and not d.at_centroid:
        pitch, yaw = step_camera(d.direction(0.0, args.omega), math.radians(2.0), pitch, yaw)
        d = build_davs(soi, camera_position(CENTER, RADIUS, pitch, yaw), CENTER, RADIUS)
        taken += 1
    gap = math.degrees(math.acos(np.clip(np.dot(d.camera - CENTER, d.centroid - CENTER)
                                         / RADIUS**2, -1.0, 1.0)))
    print(f"after {taken} steps: camera {deg((pitch, yaw))}, {gap:.1f} deg from O0,"
          f" inside M': {d.inside}")

    path = save_davs_png(out / "davs.png", first, soi, omega=args.omega)
    print("wrote", path)
    return path


if __name__ == "__main__":
    main()
