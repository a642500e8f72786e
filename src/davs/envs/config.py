"""Configuration of the bag environments: one frozen, JSON-serialisable dataclass.

The same object is the ``gym.make`` keyword set, the CLI's options and the logged
hyperparameters: ``CubeBagConfig(**json.load(f))`` rebuilds what ``config.to_dict()`` wrote.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
from dataclasses import dataclass
from typing import Any

from davs.envs.camera import SphereCamera

__all__ = ["ALLOWED", "BIRTH_CELLS", "CubeBagConfig", "OPTION_DEFAULTS", "VERSION_DEFAULTS",
           "VERSION_SETTINGS", "finite_number"]

#: allowed values of the string options
ALLOWED: dict[str, tuple[str, ...]] = {
    "camera_birth": ("fixed", "random"),
    "ee_birth": ("fixed", "random"),
    "dynamics": ("seen", "new"),
    "shape": ("train", "unseen"),
    "cube_placement": ("laid", "drop"),
    "tote": ("flap", "lid"),
}

#: the paper's four birth cells (Table 1's columns) as ``(camera_birth, ee_birth)``, under
#: the names the probe's T6 and the paper plan's cells use (``clean_fixcam_fixee``)
BIRTH_CELLS: dict[str, tuple[str, str]] = {
    "fixcam_fixee": ("fixed", "fixed"), "randcam_fixee": ("random", "fixed"),
    "fixcam_randee": ("fixed", "random"), "randcam_randee": ("random", "random")}


#: smallest vertical field of view (deg). PyBullet's TinyRenderer does not return (over 90 s)
#: at 1e-6 deg with 64 px images and at 3e-6 deg with 512 px, while 3e-6 and 1e-5 still
#: render in 3 ms and 150 ms (measured; the threshold grows with the image size, as screen
#: coordinates growing as size / tan(fov / 2) until they overflow would). 1 deg keeps five
#: orders of magnitude from that, admits any real lens (the narrowest telephoto lenses see
#: 1-2 deg), and already shows only 0.05 units at r = 3, a fifth of the cube's side.
MIN_FOV_DEG = 1.0
#: the largest field of view (deg; the existing bound): at 180 the projection's
#: 1 / tan(fov / 2) is zero
MAX_FOV_DEG = 170.0


def finite_number(v: Any) -> bool:
    """Whether ``v`` is an int or a float, not a bool, with a finite float value.

    The one test of a numeric setting (these configs, :mod:`davs.experiments.config` and
    the plans): a bool is an int to Python but never a meant number (``max_steps=True``
    would be 1-step episodes), and an int beyond float64's range would make
    ``math.isfinite`` raise ``OverflowError``. numpy scalars other than ``np.float64`` are
    not ints or floats: they would not survive the JSON of ``to_dict``.
    """
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int too large for a float
        return False


def _numbers(name: str, v: Any, n: int, what: str) -> tuple[float, ...]:
    """``v`` as ``n`` finite floats, or a ``ValueError`` naming ``name`` and ``what`` it must be.

    A string iterates as its characters (``"12"`` would read as ``(1.0, 2.0)``) and a dict
    or a set has no order of its own, so neither is a sequence of numbers here; nor is a
    bool or a string element.
    """
    items = None
    if not isinstance(v, str | bytes | dict | set | frozenset):
        try:
            items = list(v)
        except TypeError:  # a scalar
            items = None
    out = []
    for x in items if items is not None and len(items) == n else ():
        if isinstance(x, bool) or not isinstance(x, numbers.Real):
            break
        try:
            f = float(x)
        except (OverflowError, TypeError, ValueError):
            break
        if not math.isfinite(f):
            break
        out.append(f)
    if len(out) != n:
        raise ValueError(f"{name} must be {what}, got {v!r}")
    return tuple(out)


def _pair(name: str, v: Any) -> tuple[float, float]:
    a, b = _numbers(name, v, 2, "a pair of finite numbers (low, high)")
    if not a < b:
        raise ValueError(f"{name} must be finite with low < high, got {v!r}")
    return a, b


def _number(name: str, v: Any, low: float, high: float = math.inf, *, open_low: bool = False,
            open_high: bool = False, unit: str = "", why: str = "") -> None:
    """Refuse ``v`` unless it is a finite number (:func:`finite_number`) within the range.

    Raises:
        ValueError: one line naming the key and the range, e.g. ``fov_deg must be a number
            in [1, 170) deg, got 1e-07``.
    """
    ok = finite_number(v) and (low < v if open_low else low <= v) and (
        v < high if open_high else v <= high)
    if not ok:
        if math.isinf(high):
            rng = f"{'>' if open_low else '>='} {low:g}"
        else:
            rng = f"in {'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
        rng += f" {unit}" if unit else ""
        rng += f" ({why})" if why else ""
        raise ValueError(f"{name} must be a number {rng}, got {v!r}")


@dataclass(frozen=True)
class CubeBagConfig:
    """Every knob of the bag envs (units: scene units, s, deg).

    The field defaults are the newest task version's (v5: ``CubeBagClean-v5`` /
    ``CubeBagObst-v5``). Build a config with :meth:`for_env` to get the defaults of an env
    id's task version: :data:`VERSION_SETTINGS` writes out every version's settings in full,
    physics and mesh included.

    Attributes:
        obstacle: add the circular obstacle (CubeBagObst); set by the env id.
        task_version: the task version (0 to 5); set by the env id.
        tote: the generated tote's design. ``"lid"`` (v3): a lid hinged on a strip that
            raises the far wall, lying over both lips of the mouth and beyond the near one,
            the EE holding its free edge, the near lip clamped (:class:`BagShape`'s lid
            geometry). ``"flap"`` (v0-v2): the flap tote below (``flap_length`` 0: none).
        flap_length: length of the tote's flap (units), hinged on the near wall's rim and
            lying over the mouth, its handle held by the EE; 0 is v0's tote without flap
            and the only value with ``tote="lid"``.
        obstacle_offset: ``(x, y, z)`` of the obstacle disc's centre (world frame, units):
            ``x, y`` from the bag's axis, ``z`` above the rim's mean height at rest
            (v0: ``(0, 0, 0.6)``, centred over the mouth; v1, v2: ``(0, -0.35, 0.6)``;
            v3: ``(-0.4, 0, 0.9)``, over V0, so that it hides the top-down views; v4:
            ``(-0.5, 0, 0.9)``, so that the fixed birth is at least 15 camera actions from
            every scene's nearest succeeding pose, property T4; v5: ``(-0.3, 0.03, 1.2)``,
            above the lid's sweep, hiding the top-down views but not the look pose
            (-70, 90) deg from which the opening pays at once, Eq. 6's ladder).
        obstacle_radius: the disc's radius (units; 0.45 in v0-v4, 0.33 in v5), in (0, 2].
        obstacle_tilt_deg: ``(tilt, azimuth)`` of the disc's normal (deg): ``tilt`` from
            the vertical, in [0, 90], leaning towards the world direction ``azimuth``
            (counter-clockwise from +x). ``(0, 0)`` (v0-v4) is a level disc.
        focus_offset: offset (world frame, units) of the camera's focus V0 from the centre
            of the settled bag's bottom. v1: 0.35 towards the pinned handle (-x), so that
            the top-down views look past the mouth's far edge and the views that succeed
            form a band whose place depends on how the bag was opened
            (``docs/task-calibration.md``); v0: zero, V0 is that centre. v3: 0.6 units
            towards -x and 0.3 below the bottom, which brings the views into the opened
            mouth closer to the cube.
        ee_hold_position: the EE holds its position under a zero action, as a real arm's
            position controller does (v1); v0's EE is a pure velocity controller, under which
            a loaded handle drifts.
        cube_placement: how a reset puts the cube in the bag. ``"laid"`` (v2): on the
            bottom of the settled bag (cached per process), then cube, cloth and EE settle
            by kinetic damping until the cube is at rest, typically 100-150 physics steps.
            ``"drop"`` (v0, v1): dropped from 0.1-0.4 units above the rim with its contacts
            off until it is low in the bag, settling for at most 320 physics steps; the
            episode then starts with the bag still swinging.
        camera_birth: ``"fixed"`` (the side pose ``camera_fixed_deg``, cube hidden) or
            ``"random"`` (uniform pitch/yaw within the limits, redrawn if already solved).
        ee_birth: ``"fixed"`` (the handle's rest pose plus ``ee_fixed_offset``, by default
            zero: the bag pinched) or ``"random"`` (uniform in the offsets
            ``ee_random_low..ee_random_high``).
        dynamics: ``"seen"`` (default stiffness) or ``"new"`` (stiffness and damping drawn
            from ``new_elastic_range`` and ``new_damping_range``).
        shape: ``"train"`` or ``"unseen"`` (one of 36 held-out shapes, drawn from the seed).
        bag_mesh: path to an OBJ tote used instead of the generated one.
        image_size: side of the square depth/heatmap images (>= 36 for the Nature CNN).
        max_steps: ``T_max``; reaching it truncates the episode.
        sphere_radius: camera sphere radius r, between the camera's clip planes: in
            (0.1, 12) units.
        fov_deg: vertical field of view, in [1, 170) deg (:data:`MIN_FOV_DEG`).
        pitch_limits_deg, yaw_limits_deg: camera limits (the paper's robot: [-89, -30] and
            [45, 135]).
        camera_fixed_deg: fixed birth ``(pitch, yaw)``.
        camera_max_step_deg: the largest geodesic camera step per action.
        depth_range: ``(near, far)`` of the uint8 depth quantisation (units).
        ee_max_speed: end-effector speed for an action component of 1 (units/s).
        ee_box_low, ee_box_high: end-effector box, offsets from the right handle's rest pose.
        ee_fixed_offset: fixed birth, offset from the rest pose.
        ee_random_low, ee_random_high: random birth box (offsets; a sub-box of the EE box
            that the reset can reach quickly).
        success_cube_fraction: cube pixels over image pixels needed for success.
        success_ring_fraction: visible fraction of the rim vertices needed for success.
        shaping_rigid, shaping_ring: size of the two potential-based terms at the success
            thresholds (their sums over an episode telescope to about these values).
        final_scale: ``lambda_f = final_scale * (T_max - t)``.
        max_stretch: cloth edge stretch (length over rest length) above which the step
            counts as a blow-up; above 1. Below the cloth's stretch at rest (1.16-1.59 in
            the released tasks) every reset fails.
        max_step_seconds: CPU time (of this process) of one action's physics above which it
            counts as runaway; CPU rather than wall time, so that the verdict does not depend
            on what else the machine runs.
        new_elastic_range, new_damping_range: ranges for ``dynamics="new"``.
        physics_time_step: PyBullet's time step (s); one action runs ``physics_substeps`` of
            them, so the EE moves ``ee_max_speed * physics_time_step * physics_substeps``
            units per action (0.032 in v0-v2).
        physics_substeps: physics steps per action.
        cloth_spacing: target edge length of the generated tote's cloth grid (units); it sets
            the node count (387 nodes for v1/v2's flap tote at 1/6).
    """

    obstacle: bool = False
    task_version: int = 5
    tote: str = "lid"
    flap_length: float = 0.0
    obstacle_offset: tuple[float, float, float] = (-0.3, 0.03, 1.2)
    obstacle_radius: float = 0.33
    obstacle_tilt_deg: tuple[float, float] = (0.0, 0.0)
    focus_offset: tuple[float, float, float] = (-0.6, 0.0, -0.3)
    ee_hold_position: bool = True
    cube_placement: str = "laid"
    camera_birth: str = "fixed"
    ee_birth: str = "fixed"
    dynamics: str = "seen"
    shape: str = "train"
    bag_mesh: str | None = None
    image_size: int = 64
    max_steps: int = 200
    sphere_radius: float = 3.0
    fov_deg: float = 45.0
    pitch_limits_deg: tuple[float, float] = (-89.0, -30.0)
    yaw_limits_deg: tuple[float, float] = (45.0, 135.0)
    camera_fixed_deg: tuple[float, float] = (-35.0, 60.0)
    camera_max_step_deg: float = 2.0
    depth_range: tuple[float, float] = (0.5, 6.5)
    ee_max_speed: float = 2.0
    ee_box_low: tuple[float, float, float] = (-1.8, -0.4, -0.6)
    ee_box_high: tuple[float, float, float] = (0.3, 0.4, 0.9)
    ee_fixed_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ee_random_low: tuple[float, float, float] = (-0.2, -0.2, -0.2)
    ee_random_high: tuple[float, float, float] = (0.1, 0.2, 0.2)
    success_cube_fraction: float = 0.02
    success_ring_fraction: float = 0.5
    shaping_rigid: float = 5.0
    shaping_ring: float = 5.0
    final_scale: float = 100.0
    max_stretch: float = 3.0
    max_step_seconds: float = 2.0
    new_elastic_range: tuple[float, float] = (60.0, 160.0)
    new_damping_range: tuple[float, float] = (0.05, 0.4)
    physics_time_step: float = 1.0 / 500.0
    physics_substeps: int = 8
    cloth_spacing: float = 1.0 / 6.0

    def __post_init__(self) -> None:
        for key, allowed in ALLOWED.items():
            v = getattr(self, key)
            if v not in allowed:
                raise ValueError(f"{key}={v!r} is not allowed; choose one of {list(allowed)}")
        _number("physics_time_step", self.physics_time_step, 1e-4, 0.01, unit="s")
        sub = self.physics_substeps
        if isinstance(sub, bool) or not isinstance(sub, int) or not 1 <= sub <= 64:
            raise ValueError(f"physics_substeps must be an int in [1, 64], got {sub!r}")
        _number("cloth_spacing", self.cloth_spacing, 0.08, 0.25, unit="units")
        if self.task_version not in VERSION_DEFAULTS or isinstance(self.task_version, bool):
            raise ValueError(
                f"task_version={self.task_version!r}; choose one of {sorted(VERSION_DEFAULTS)}"
            )
        if not isinstance(self.ee_hold_position, bool):
            raise ValueError(f"ee_hold_position must be True or False, got "
                             f"{self.ee_hold_position!r}")
        fl = self.flap_length
        _number("flap_length", fl, 0.0, 2.0, unit="units")
        if self.tote == "lid" and fl != 0:
            raise ValueError(f"flap_length must be 0 with tote='lid' (a tote has a flap or a "
                             f"lid), got {fl!r}")
        if self.bag_mesh is not None:
            # Not an int: open(2) would read, then close, file descriptor 2 (stderr).
            if isinstance(self.bag_mesh, bool | int) or not isinstance(self.bag_mesh,
                                                                        str | os.PathLike):
                raise ValueError(f"bag_mesh must be a path (str or os.PathLike), got "
                                 f"{self.bag_mesh!r}")
            object.__setattr__(self, "bag_mesh", os.fspath(self.bag_mesh))
        # Not a bool: max_steps=True would be 1-step episodes. max_steps at most 2**53: the
        # reward's lambda_f = final_scale * (T_max - t) is a float, exact up to 2**53 (and an
        # int beyond 1.8e308 would raise OverflowError at the first success).
        for name, low, high, shown in (("image_size", 36, 512, "512"),
                                       ("max_steps", 1, 2**53, "2**53")):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ValueError(f"{name} must be an int in [{low}, {shown}], got {v!r}")
        pairs = ("pitch_limits_deg", "yaw_limits_deg", "depth_range", "new_elastic_range",
                 "new_damping_range")
        for name in pairs:
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        if self.new_elastic_range[0] <= 0 or self.new_damping_range[0] < 0:
            raise ValueError(
                f"new_elastic_range must be positive and new_damping_range non-negative, got "
                f"{self.new_elastic_range} and {self.new_damping_range}"
            )
        if self.depth_range[0] <= 0:
            raise ValueError(f"depth_range must be positive, got {self.depth_range}")
        lo, hi = self.pitch_limits_deg
        if lo < -89.999 or hi > -1.0:
            raise ValueError(
                f"pitch_limits_deg must lie in [-89.999, -1] (above the focus), got {(lo, hi)}"
            )
        cam = _numbers("camera_fixed_deg", self.camera_fixed_deg, 2,
                       "a pair of finite numbers (pitch, yaw) in deg")
        if not (lo <= cam[0] <= hi) or not (
            self.yaw_limits_deg[0] <= cam[1] <= self.yaw_limits_deg[1]
        ):
            raise ValueError(
                f"camera_fixed_deg {cam} must lie within the camera limits: pitch "
                f"{self.pitch_limits_deg}, yaw {self.yaw_limits_deg}"
            )
        object.__setattr__(self, "camera_fixed_deg", cam)
        for name in ("ee_box_low", "ee_box_high", "ee_fixed_offset", "ee_random_low",
                     "ee_random_high", "focus_offset", "obstacle_offset"):
            object.__setattr__(self, name, _numbers(name, getattr(self, name), 3,
                                                    "3 finite numbers"))
        _number("obstacle_radius", self.obstacle_radius, 0.0, 2.0, open_low=True, unit="units")
        tilt = _numbers("obstacle_tilt_deg", self.obstacle_tilt_deg, 2,
                        "a pair of finite numbers (tilt, azimuth) in deg")
        if not 0.0 <= tilt[0] <= 90.0:
            raise ValueError(f"obstacle_tilt_deg's tilt must lie in [0, 90] deg, got {tilt[0]!r}")
        object.__setattr__(self, "obstacle_tilt_deg", tilt)
        ox, oy, oz = self.obstacle_offset
        if not (max(abs(ox), abs(oy)) <= 2.0 and 0.0 < oz <= 3.0):
            raise ValueError("obstacle_offset must be (x, y, z) with |x|, |y| <= 2 and "
                             f"0 < z <= 3 units, got {self.obstacle_offset!r}")
        for a, b, what in (
            (self.ee_box_low, self.ee_box_high, "EE box"),
            (self.ee_random_low, self.ee_random_high, "EE random birth box"),
        ):
            if any(x >= y for x, y in zip(a, b, strict=True)):
                raise ValueError(f"{what}: every low must be below its high")
        for v, name in ((self.ee_fixed_offset, "ee_fixed_offset"),
                        (self.ee_random_low, "ee_random_low"),
                        (self.ee_random_high, "ee_random_high")):
            if any(x < lo_ or x > hi_ for x, lo_, hi_ in zip(v, self.ee_box_low,
                                                             self.ee_box_high, strict=True)):
                raise ValueError(
                    f"{name} {v} must lie inside the EE box {self.ee_box_low} .. "
                    f"{self.ee_box_high}"
                )
        positive = ("camera_max_step_deg", "ee_max_speed", "success_cube_fraction",
                    "success_ring_fraction", "final_scale", "max_step_seconds")
        for name in positive:
            v = getattr(self, name)
            if not (finite_number(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if self.success_cube_fraction >= 1 or self.success_ring_fraction > 1:
            raise ValueError("success fractions must be below 1")
        _number("fov_deg", self.fov_deg, MIN_FOV_DEG, MAX_FOV_DEG, open_high=True, unit="deg")
        # The camera looks at V0 from this distance; outside the clip planes it renders none
        # of what it looks at (and at 1e300 or 1e-300 the view matrix breaks down).
        _number("sphere_radius", self.sphere_radius, SphereCamera.near, SphereCamera.far,
                open_low=True, open_high=True, unit="units",
                why="the camera's distance from the focus V0, which must lie between its "
                    "near and far clip planes")
        # An edge's length over its rest length: a hanging cloth stretches its edges under
        # its own weight, so a bound <= 1 fails every reset. No bound above 1 would do: the
        # stretch at rest depends on the cloth (1.16 in v3 to 1.59 in v1 with new dynamics;
        # 1.06 at stiffness 400, 1.015 at 1000 with a 0.5 ms time step).
        _number("max_stretch", self.max_stretch, 1.0, open_low=True,
                why="edge length over rest length; a hanging cloth is stretched beyond 1 "
                    "already at rest")
        for name in ("shaping_rigid", "shaping_ring"):
            v = getattr(self, name)
            if not (finite_number(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {v!r}")

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) }
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CubeBagConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them.

        Missing keys take the defaults of the dict's ``task_version``; a dict without
        ``task_version`` was written before v1 existed and is read as v0.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown options: {unknown}; known: {sorted(names)}")
        version = d.get("task_version", 0)
        defaults = VERSION_DEFAULTS.get(version, {}) if isinstance(version, int) else {}
        return cls(**{**defaults, "task_version": version, **d})

    @classmethod
    def for_env(cls, env_id: str, **kwargs: Any) -> CubeBagConfig:
        """The config of ``gym.make(env_id, **kwargs)``: that id's obstacle and task version,
        its version's defaults, then ``kwargs``.

        Raises:
            ValueError: unknown env id or option, ``obstacle`` or ``task_version`` given (the
                id sets them), or an invalid value.
        """
        from davs.env_specs import env_spec

        spec = env_spec(env_id)
        for key in ("obstacle", "task_version"):
            if key in kwargs:
                raise ValueError(f"{key!r} is set by the env id ({env_id}), not a keyword")
        return cls.from_dict(
            {**kwargs, "obstacle": spec.obstacle, "task_version": spec.version}
        )

    def task_hash(self) -> str:
        """Short SHA-256 of the config's JSON (sorted keys): two runs with the same hash ran
        the same task."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def gym_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gym.make(env_id, ...)``: :meth:`to_dict` without the keys
        the env id sets (``obstacle``, ``task_version``)."""
        d = self.to_dict()
        d.pop("obstacle")
        d.pop("task_version")
        return d

    def replace(self, **changes: Any) -> CubeBagConfig:
        return dataclasses.replace(self, **changes)


#: The episode options: the user's choices (births, dynamics, shape, mesh, image size), not
#: part of a task version's definition; the same defaults for every version.
OPTION_DEFAULTS: dict[str, Any] = {
    "camera_birth": "fixed",
    "ee_birth": "fixed",
    "dynamics": "seen",
    "shape": "train",
    "bag_mesh": None,
    "image_size": 64,
}

#: Every task version's full settings, physics and mesh included: each dict names every
#: field that is not an episode option (:data:`OPTION_DEFAULTS`) or set by the env id
#: (``obstacle``, ``task_version``). Written out in full, not as changes from the field
#: defaults or from another version, so that no later edit of one version can change
#: another (a test checks that each is complete and that the field defaults are the
#: newest version's).
VERSION_SETTINGS: dict[int, dict[str, Any]] = {
    # v5: v4 with CubeBagObst's disc smaller, higher and nearer V0's vertical (its ladder).
    5: {
        "tote": "lid",
        "flap_length": 0.0,
        "obstacle_offset": (-0.3, 0.03, 1.2),
        "obstacle_radius": 0.33,
        "obstacle_tilt_deg": (0.0, 0.0),
        "focus_offset": (-0.6, 0.0, -0.3),
        "ee_hold_position": True,
        "cube_placement": "laid",
        "max_steps": 200,
        "sphere_radius": 3.0,
        "fov_deg": 45.0,
        "pitch_limits_deg": (-89.0, -30.0),
        "yaw_limits_deg": (45.0, 135.0),
        "camera_fixed_deg": (-35.0, 60.0),
        "camera_max_step_deg": 2.0,
        "depth_range": (0.5, 6.5),
        "ee_max_speed": 2.0,
        "ee_box_low": (-1.8, -0.4, -0.6),
        "ee_box_high": (0.3, 0.4, 0.9),
        "ee_fixed_offset": (0.0, 0.0, 0.0),
        "ee_random_low": (-0.2, -0.2, -0.2),
        "ee_random_high": (0.1, 0.2, 0.2),
        "success_cube_fraction": 0.02,
        "success_ring_fraction": 0.5,
        "shaping_rigid": 5.0,
        "shaping_ring": 5.0,
        "final_scale": 100.0,
        "max_stretch": 3.0,
        "max_step_seconds": 2.0,
        "new_elastic_range": (60.0, 160.0),
        "new_damping_range": (0.05, 0.4),
        "physics_time_step": 1.0 / 500.0,
        "physics_substeps": 8,
        "cloth_spacing": 1.0 / 6.0,
    },
    # v4: v3 with the obstacle disc 0.1 units further towards the far wall (CubeBagObst's T4).
    4: {
        "tote": "lid",
        "flap_length": 0.0,
        "obstacle_offset": (-0.5, 0.0, 0.9),
        "obstacle_radius": 0.45,
        "obstacle_tilt_deg": (0.0, 0.0),
        "focus_offset": (-0.6, 0.0, -0.3),
        "ee_hold_position": True,
        "cube_placement": "laid",
        "max_steps": 200,
        "sphere_radius": 3.0,
        "fov_deg": 45.0,
        "pitch_limits_deg": (-89.0, -30.0),
        "yaw_limits_deg": (45.0, 135.0),
        "camera_fixed_deg": (-35.0, 60.0),
        "camera_max_step_deg": 2.0,
        "depth_range": (0.5, 6.5),
        "ee_max_speed": 2.0,
        "ee_box_low": (-1.8, -0.4, -0.6),
        "ee_box_high": (0.3, 0.4, 0.9),
        "ee_fixed_offset": (0.0, 0.0, 0.0),
        "ee_random_low": (-0.2, -0.2, -0.2),
        "ee_random_high": (0.1, 0.2, 0.2),
        "success_cube_fraction": 0.02,
        "success_ring_fraction": 0.5,
        "shaping_rigid": 5.0,
        "shaping_ring": 5.0,
        "final_scale": 100.0,
        "max_stretch": 3.0,
        "max_step_seconds": 2.0,
        "new_elastic_range": (60.0, 160.0),
        "new_damping_range": (0.05, 0.4),
        "physics_time_step": 1.0 / 500.0,
        "physics_substeps": 8,
        "cloth_spacing": 1.0 / 6.0,
    },
    # v3: the lid tote, V0 moved out and down, the EE box turned towards the far wall.
    3: {
        "tote": "lid",
        "flap_length": 0.0,
        "obstacle_offset": (-0.4, 0.0, 0.9),
        "obstacle_radius": 0.45,
        "obstacle_tilt_deg": (0.0, 0.0),
        "focus_offset": (-0.6, 0.0, -0.3),
        "ee_hold_position": True,
        "cube_placement": "laid",
        "max_steps": 200,
        "sphere_radius": 3.0,
        "fov_deg": 45.0,
        "pitch_limits_deg": (-89.0, -30.0),
        "yaw_limits_deg": (45.0, 135.0),
        "camera_fixed_deg": (-35.0, 60.0),
        "camera_max_step_deg": 2.0,
        "depth_range": (0.5, 6.5),
        "ee_max_speed": 2.0,
        "ee_box_low": (-1.8, -0.4, -0.6),
        "ee_box_high": (0.3, 0.4, 0.9),
        "ee_fixed_offset": (0.0, 0.0, 0.0),
        "ee_random_low": (-0.2, -0.2, -0.2),
        "ee_random_high": (0.1, 0.2, 0.2),
        "success_cube_fraction": 0.02,
        "success_ring_fraction": 0.5,
        "shaping_rigid": 5.0,
        "shaping_ring": 5.0,
        "final_scale": 100.0,
        "max_stretch": 3.0,
        "max_step_seconds": 2.0,
        "new_elastic_range": (60.0, 160.0),
        "new_damping_range": (0.05, 0.4),
        "physics_time_step": 1.0 / 500.0,
        "physics_substeps": 8,
        "cloth_spacing": 1.0 / 6.0,
    },
    # v2: v1's task with the cube laid on the settled bag's bottom at reset.
    2: {
        "tote": "flap",
        "flap_length": 0.7,
        "obstacle_offset": (0.0, -0.35, 0.6),
        "obstacle_radius": 0.45,
        "obstacle_tilt_deg": (0.0, 0.0),
        "focus_offset": (-0.35, 0.0, 0.0),
        "ee_hold_position": True,
        "cube_placement": "laid",
        "max_steps": 200,
        "sphere_radius": 3.0,
        "fov_deg": 45.0,
        "pitch_limits_deg": (-89.0, -30.0),
        "yaw_limits_deg": (45.0, 135.0),
        "camera_fixed_deg": (-35.0, 60.0),
        "camera_max_step_deg": 2.0,
        "depth_range": (0.5, 6.5),
        "ee_max_speed": 2.0,
        "ee_box_low": (-0.3, -0.4, -0.6),
        "ee_box_high": (1.8, 0.4, 0.6),
        "ee_fixed_offset": (0.0, 0.0, 0.0),
        "ee_random_low": (-0.2, -0.25, -0.3),
        "ee_random_high": (0.6, 0.25, 0.3),
        "success_cube_fraction": 0.02,
        "success_ring_fraction": 0.5,
        "shaping_rigid": 5.0,
        "shaping_ring": 5.0,
        "final_scale": 100.0,
        "max_stretch": 3.0,
        "max_step_seconds": 2.0,
        "new_elastic_range": (60.0, 160.0),
        "new_damping_range": (0.05, 0.4),
        "physics_time_step": 1.0 / 500.0,
        "physics_substeps": 8,
        "cloth_spacing": 1.0 / 6.0,
    },
    # v1: the flap tote; the cube dropped in from above the rim at reset.
    1: {
        "tote": "flap",
        "flap_length": 0.7,
        "obstacle_offset": (0.0, -0.35, 0.6),
        "obstacle_radius": 0.45,
        "obstacle_tilt_deg": (0.0, 0.0),
        "focus_offset": (-0.35, 0.0, 0.0),
        "ee_hold_position": True,
        "cube_placement": "drop",
        "max_steps": 200,
        "sphere_radius": 3.0,
        "fov_deg": 45.0,
        "pitch_limits_deg": (-89.0, -30.0),
        "yaw_limits_deg": (45.0, 135.0),
        "camera_fixed_deg": (-35.0, 60.0),
        "camera_max_step_deg": 2.0,
        "depth_range": (0.5, 6.5),
        "ee_max_speed": 2.0,
        "ee_box_low": (-0.3, -0.4, -0.6),
        "ee_box_high": (1.8, 0.4, 0.6),
        "ee_fixed_offset": (0.0, 0.0, 0.0),
        "ee_random_low": (-0.2, -0.25, -0.3),
        "ee_random_high": (0.6, 0.25, 0.3),
        "success_cube_fraction": 0.02,
        "success_ring_fraction": 0.5,
        "shaping_rigid": 5.0,
        "shaping_ring": 5.0,
        "final_scale": 100.0,
        "max_stretch": 3.0,
        "max_step_seconds": 2.0,
        "new_elastic_range": (60.0, 160.0),
        "new_damping_range": (0.05, 0.4),
        "physics_time_step": 1.0 / 500.0,
        "physics_substeps": 8,
        "cloth_spacing": 1.0 / 6.0,
    },
    # v0: the tote without flap, a 5-degree camera step, the smaller EE boxes.
    0: {
        "tote": "flap",
        "flap_length": 0.0,
        "obstacle_offset": (0.0, 0.0, 0.6),
        "obstacle_radius": 0.45,
        "obstacle_tilt_deg": (0.0, 0.0),
        "focus_offset": (0.0, 0.0, 0.0),
        "ee_hold_position": False,
        "cube_placement": "drop",
        "max_steps": 200,
        "sphere_radius": 3.0,
        "fov_deg": 45.0,
        "pitch_limits_deg": (-89.0, -30.0),
        "yaw_limits_deg": (45.0, 135.0),
        "camera_fixed_deg": (-35.0, 60.0),
        "camera_max_step_deg": 5.0,
        "depth_range": (0.5, 6.5),
        "ee_max_speed": 2.0,
        "ee_box_low": (-0.1, -0.4, -0.8),
        "ee_box_high": (1.4, 0.4, 0.4),
        "ee_fixed_offset": (0.0, 0.0, 0.0),
        "ee_random_low": (-0.1, -0.25, -0.5),
        "ee_random_high": (0.5, 0.25, 0.1),
        "success_cube_fraction": 0.016,
        "success_ring_fraction": 0.5,
        "shaping_rigid": 5.0,
        "shaping_ring": 5.0,
        "final_scale": 100.0,
        "max_stretch": 3.0,
        "max_step_seconds": 2.0,
        "new_elastic_range": (60.0, 160.0),
        "new_damping_range": (0.05, 0.4),
        "physics_time_step": 1.0 / 500.0,
        "physics_substeps": 8,
        "cloth_spacing": 1.0 / 6.0,
    },
}

#: per task version, the defaults of every field but ``obstacle`` and ``task_version``:
#: the episode options and that version's full settings
VERSION_DEFAULTS: dict[int, dict[str, Any]] = {
    v: {**OPTION_DEFAULTS, **settings} for v, settings in VERSION_SETTINGS.items()
}
