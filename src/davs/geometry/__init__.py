"""Pure geometry on the viewing sphere (numpy and scipy only).

* :mod:`davs.geometry.sphere` - the one pitch/yaw convention and sphere primitives;
* :mod:`davs.geometry.karcher` - Karcher mean by a Riemannian trust-region method (Eqs. 4-5);
* :mod:`davs.geometry.davs` - the Dynamic Active Vision Space, Algorithm 2 (Eqs. 2-5);
* :mod:`davs.geometry.examples` - synthetic SOI rings.
"""

from davs.geometry.davs import Davs, build_davs, step_camera
from davs.geometry.examples import ExampleScene, example_ring, make_ring
from davs.geometry.karcher import KarcherResult, frechet_gradient, karcher_mean
from davs.geometry.sphere import (
    angle_between,
    camera_position,
    clip_pitch_yaw,
    distance,
    exp,
    from_unit,
    geodesic,
    log,
    move_on_sphere,
    pitch_yaw_from_unit,
    project_tangent,
    tangent_frame,
    tangent_to_up_side,
    to_unit,
    unit_from_pitch_yaw,
)

__all__ = [
    "Davs",
    "ExampleScene",
    "KarcherResult",
    "angle_between",
    "build_davs",
    "camera_position",
    "clip_pitch_yaw",
    "distance",
    "example_ring",
    "exp",
    "frechet_gradient",
    "from_unit",
    "geodesic",
    "karcher_mean",
    "log",
    "make_ring",
    "move_on_sphere",
    "pitch_yaw_from_unit",
    "project_tangent",
    "step_camera",
    "tangent_frame",
    "tangent_to_up_side",
    "to_unit",
    "unit_from_pitch_yaw",
]
