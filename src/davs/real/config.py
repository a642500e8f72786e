"""The rig's configuration: a TOML file, validated into frozen, JSON-serialisable dataclasses.

:data:`EXAMPLE_CONFIG` is the shipped UR10e + D435 example (``davs deploy --print-config``
prints it); its comments document every key. :func:`load_config` reads a file with
``tomllib`` and raises :class:`ConfigError` (a ``ValueError``) naming the file, the table,
the key and what is wrong: unknown or missing keys, wrong types, non-finite numbers, empty
ranges, and a rig whose geometry contradicts itself (birth poses inside the keep-out zone,
the rest pose outside the actor's box).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from davs.real.interfaces import Intrinsics

__all__ = ["BACKENDS", "EXAMPLE_CONFIG", "HANDEYE_METHODS", "SOI_SOURCES", "ArmConfig",
           "CameraConfig", "ColourConfig", "ConfigError", "HandEyeRecord", "PerceptionConfig",
           "RealConfig", "RtdeConfig", "Transform", "example_text", "load_config",
           "parse_config"]

#: the deploy backends
BACKENDS = ("sim", "ur")
#: ``cv2.calibrateHandEye`` methods (the ``[handeye]`` table's ``method``)
HANDEYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
#: where the SOI comes from
SOI_SOURCES = ("overhead", "perceiver")
#: the shipped example (UR10e pair + D435)
EXAMPLE_CONFIG = Path(__file__).with_name("ur10e_d435.toml")


class ConfigError(ValueError):
    """An invalid rig configuration (the message names file, table and key)."""


@dataclass(frozen=True)
class Transform:
    """A rigid transform: translation (m) and extrinsic x-y-z roll/pitch/yaw (deg)."""

    xyz_m: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]

    def matrix(self) -> np.ndarray:
        # Imported here: davs.real.transforms imports SciPy's Rotation (some 0.7 s), and every
        # davs command imports this module for the deploy parser's choices.
        from davs.real.transforms import make_transform

        return make_transform(self.xyz_m, self.rpy_deg)


@dataclass(frozen=True)
class ArmConfig:
    """One UR arm. ``T_world_base`` is ``T_world_perceiverbase`` or ``T_world_actorbase``;
    ``tcp_offset`` is ``T_flange_camera`` (perceiver) or ``T_flange_tcp`` (actor)."""

    host: str
    T_world_base: Transform
    tcp_offset: Transform
    speed_mps: float
    acceleration_mps2: float
    max_step_m: float
    reach_m: float
    min_reach_m: float
    max_step_deg: float | None = None  # perceiver only
    rest_world_m: tuple[float, float, float] | None = None  # actor only
    tcp_rpy_world_deg: tuple[float, float, float] | None = None  # actor only
    box_low_world_m: tuple[float, float, float] | None = None  # actor only
    box_high_world_m: tuple[float, float, float] | None = None  # actor only


@dataclass(frozen=True)
class CameraConfig:
    """An RGB-D camera (colour stream; depth aligned to it)."""

    serial: str
    width: int
    height: int
    fps: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_min_m: float
    depth_max_m: float
    T_world_camera: Transform | None = None  # the overhead camera only

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height)


@dataclass(frozen=True)
class ColourConfig:
    """HSV thresholds (OpenCV ranges: H 0-179, S, V 0-255), inclusive."""

    rim_hsv_low: tuple[int, int, int]
    rim_hsv_high: tuple[int, int, int]
    cube_hsv_low: tuple[int, int, int]
    cube_hsv_high: tuple[int, int, int]


@dataclass(frozen=True)
class PerceptionConfig:
    """The ``[perception]`` table.

    Attributes:
        prior_soi_world_m: the closed bag's rim at rest, ``(N, 3)`` points (world frame,
            metres, ``N >= 3``), that the DAVS wrapper builds its DAVS from before any SOI
            is perceived (:mod:`davs.real.prior`); from ``prior_soi_world_m`` or the file
            ``prior_soi_file``. None: the sim tote's rim (the default of
            :func:`davs.real.prior.prior_soi_world`).
    """

    soi_points: int
    min_rim_pixels: int
    max_rim_points: int
    visibility_tolerance_units: float
    prior_soi_world_m: tuple[tuple[float, float, float], ...] | None = None


@dataclass(frozen=True)
class RtdeConfig:
    frequency_hz: float
    watchdog_min_hz: float
    connect_timeout_s: float
    move_timeout_s: float


@dataclass(frozen=True)
class HandEyeRecord:
    """The optional ``[handeye]`` table: how ``T_flange_camera`` was calibrated
    (written by ``davs calibrate-handeye``)."""

    method: str
    residual_rotation_deg: float
    residual_translation_mm: float
    date_utc: str
    backend: str
    poses_used: int
    pose_source: str
    active_tcp: Transform


@dataclass(frozen=True)
class RealConfig:
    """The whole rig (see the example file for the meaning of each key)."""

    scale_m_per_unit: float
    soi_source: str
    centre_world_m: tuple[float, float, float]
    radius_m: float
    pitch_limits_deg: tuple[float, float]
    yaw_limits_deg: tuple[float, float]
    perceiver: ArmConfig
    actor: ArmConfig
    keep_out_low_world_m: tuple[float, float, float]
    keep_out_high_world_m: tuple[float, float, float]
    camera: CameraConfig
    overhead: CameraConfig
    colour: ColourConfig
    perception: PerceptionConfig
    rtde: RtdeConfig
    source: str = "<dict>"
    handeye: HandEyeRecord | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> RealConfig:
        return dataclasses.replace(self, **changes)

    @property
    def radius_units(self) -> float:
        return self.radius_m / self.scale_m_per_unit

    @property
    def centre_world_units(self) -> np.ndarray:
        return np.asarray(self.centre_world_m) / self.scale_m_per_unit


# ---------------------------------------------------------------------- parsing
class _Table:
    """One TOML table being read: typed getters, and unknown keys reported at the end."""

    def __init__(self, data: Any, where: str, source: str) -> None:
        self.where, self.source = where, source
        if not isinstance(data, dict):
            self.fail(f"must be a table, got {type(data).__name__}")
        self.data = data
        self.used: set[str] = set()

    def fail(self, msg: str, key: str | None = None) -> None:
        k = f"{key}: " if key else ""
        raise ConfigError(f"{self.source}: {self.where}: {k}{msg}")

    def raw(self, key: str) -> Any:
        self.used.add(key)
        if key not in self.data:
            self.fail("missing", key)
        return self.data[key]

    def number(self, key: str, low: float | None = None, high: float | None = None,
               positive: bool = False) -> float:
        v = self.raw(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            self.fail(f"must be a finite number, got {v!r}", key)
        v = float(v)
        if positive and v <= 0:
            self.fail(f"must be positive, got {v:g}", key)
        if (low is not None and v < low) or (high is not None and v > high):
            self.fail(f"must lie in [{low}, {high}], got {v:g}", key)
        return v

    def integer(self, key: str, low: int, high: int) -> int:
        v = self.raw(key)
        if isinstance(v, bool) or not isinstance(v, int) or not (low <= v <= high):
            self.fail(f"must be an integer in [{low}, {high}], got {v!r}", key)
        return int(v)

    def string(self, key: str, choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key)
        if not isinstance(v, str):
            self.fail(f"must be a string, got {v!r}", key)
        if choices is not None and v not in choices:
            self.fail(f"{v!r} is not allowed; choose one of {list(choices)}", key)
        return v

    def vector(self, key: str, n: int, data: Any = None) -> tuple[float, ...]:
        v = self.raw(key) if data is None else data
        ok = (isinstance(v, list) and len(v) == n
              and all(isinstance(x, int | float) and not isinstance(x, bool)
                      and math.isfinite(x) for x in v))
        if not ok:
            self.fail(f"must be a list of {n} finite numbers, got {v!r}", key)
        return tuple(float(x) for x in v)

    def pair(self, key: str) -> tuple[float, float]:
        a, b = self.vector(key, 2)
        if not a < b:
            self.fail(f"must be [low, high] with low < high, got {[a, b]}", key)
        return a, b

    def hsv(self, key: str) -> tuple[int, int, int]:
        v = self.raw(key)
        ok = (isinstance(v, list) and len(v) == 3
              and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
              and 0 <= v[0] <= 179 and 0 <= v[1] <= 255 and 0 <= v[2] <= 255)
        if not ok:
            self.fail(f"must be 3 integers [H 0-179, S 0-255, V 0-255], got {v!r}", key)
        return int(v[0]), int(v[1]), int(v[2])

    def transform(self, key: str) -> Transform:
        sub = _Table(self.raw(key), f"{self.where} {key}", self.source)
        t = Transform(sub.vector("xyz_m", 3), sub.vector("rpy_deg", 3))
        sub.done()
        return t

    def table(self, key: str) -> _Table:
        return _Table(self.raw(key), f"[{key}]", self.source)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(f"unknown keys {unknown}; known: {sorted(self.used)}")


def _arm(t: _Table, role: str) -> ArmConfig:
    base_key = "T_world_perceiverbase" if role == "perceiver" else "T_world_actorbase"
    tcp_key = "T_flange_camera" if role == "perceiver" else "T_flange_tcp"
    host = t.string("host")
    if not host.strip():
        t.fail("must name the robot's address", "host")
    kw: dict[str, Any] = dict(
        host=host,
        T_world_base=t.transform(base_key),
        tcp_offset=t.transform(tcp_key),
        speed_mps=t.number("speed_mps", high=1.0, positive=True),
        acceleration_mps2=t.number("acceleration_mps2", high=3.0, positive=True),
        max_step_m=t.number("max_step_m", high=0.2, positive=True),
        reach_m=t.number("reach_m", high=1.3, positive=True),
        min_reach_m=t.number("min_reach_m", low=0.0),
    )
    if kw["min_reach_m"] >= kw["reach_m"]:
        t.fail("must be below reach_m", "min_reach_m")
    if role == "perceiver":
        kw["max_step_deg"] = t.number("max_step_deg", high=30.0, positive=True)
    else:
        kw["rest_world_m"] = t.vector("rest_world_m", 3)
        kw["tcp_rpy_world_deg"] = t.vector("tcp_rpy_world_deg", 3)
        lo, hi = t.vector("box_low_world_m", 3), t.vector("box_high_world_m", 3)
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            t.fail(f"every low must be below its high, got {list(lo)} .. {list(hi)}",
                   "box_low_world_m")
        kw["box_low_world_m"], kw["box_high_world_m"] = lo, hi
    t.done()
    return ArmConfig(**kw)


def _camera(t: _Table, overhead: bool) -> CameraConfig:
    kw: dict[str, Any] = dict(
        serial=t.string("serial"),
        width=t.integer("width", 16, 4096),
        height=t.integer("height", 16, 4096),
        fps=t.integer("fps", 1, 300),
        fx=t.number("fx", positive=True),
        fy=t.number("fy", positive=True),
        cx=t.number("cx"),
        cy=t.number("cy"),
        depth_min_m=t.number("depth_min_m", low=0.0),
        depth_max_m=t.number("depth_max_m", positive=True),
    )
    if not (0 <= kw["cx"] < kw["width"]):
        t.fail(f"must lie in [0, width={kw['width']}), got {kw['cx']:g}", "cx")
    if not (0 <= kw["cy"] < kw["height"]):
        t.fail(f"must lie in [0, height={kw['height']}), got {kw['cy']:g}", "cy")
    if kw["depth_min_m"] >= kw["depth_max_m"]:
        t.fail("must be below depth_max_m", "depth_min_m")
    if overhead:
        kw["T_world_camera"] = t.transform("T_world_overhead")
    t.done()
    return CameraConfig(**kw)


def parse_config(data: dict[str, Any], source: str = "<dict>") -> RealConfig:
    """Validate a parsed TOML document into a :class:`RealConfig`.

    Raises:
        ConfigError: the first problem found, naming ``source``, the table and the key.
    """
    top = _Table(data, "top level", source)
    scale = top.number("scale_m_per_unit", high=10.0, positive=True)
    soi_source = top.string("soi_source", SOI_SOURCES)
    sph = top.table("sphere")
    centre = sph.vector("centre_world_m", 3)
    radius = sph.number("radius_m", high=1.5, positive=True)
    sph.done()
    lim = top.table("limits")
    pitch = lim.pair("pitch_deg")
    yaw = lim.pair("yaw_deg")
    if pitch[0] < -89.999 or pitch[1] > -1.0:
        lim.fail(f"must lie in [-89.999, -1] (above the centre), got {list(pitch)}",
                 "pitch_deg")
    if yaw[1] - yaw[0] > 360:
        lim.fail(f"spans more than 360 deg: {list(yaw)}", "yaw_deg")
    lim.done()
    perceiver = _arm(top.table("perceiver"), "perceiver")
    actor = _arm(top.table("actor"), "actor")
    ko = top.table("keep_out")
    ko_lo, ko_hi = ko.vector("low_world_m", 3), ko.vector("high_world_m", 3)
    if any(a >= b for a, b in zip(ko_lo, ko_hi, strict=True)):
        ko.fail(f"every low must be below its high, got {list(ko_lo)} .. {list(ko_hi)}",
                "low_world_m")
    ko.done()
    camera = _camera(top.table("camera"), overhead=False)
    overhead = _camera(top.table("overhead"), overhead=True)
    col = top.table("colour")
    colour = ColourConfig(col.hsv("rim_hsv_low"), col.hsv("rim_hsv_high"),
                          col.hsv("cube_hsv_low"), col.hsv("cube_hsv_high"))
    for what in ("rim", "cube"):
        lo, hi = getattr(colour, f"{what}_hsv_low"), getattr(colour, f"{what}_hsv_high")
        if any(a > b for a, b in zip(lo, hi, strict=True)):
            col.fail(f"{what}_hsv_low {list(lo)} must not exceed {what}_hsv_high {list(hi)}",
                     f"{what}_hsv_low")
    col.done()
    per = top.table("perception")
    perception = PerceptionConfig(
        soi_points=per.integer("soi_points", 3, 720),
        min_rim_pixels=per.integer("min_rim_pixels", 1, 10**7),
        max_rim_points=per.integer("max_rim_points", 3, 10**7),
        visibility_tolerance_units=per.number("visibility_tolerance_units", low=0.0,
                                              high=1.0),
    )
    # Each SOI point is the median of a bin of at least 3 rim points
    # (davs.real.perception.soi_from_points): fewer points than that can never fill the ring.
    if perception.max_rim_points < 3 * perception.soi_points:
        per.fail(f"must be at least 3 x soi_points = {3 * perception.soi_points} (each SOI "
                 f"point is the median of at least 3 rim points), got "
                 f"{perception.max_rim_points}", "max_rim_points")
    prior = _prior_soi(per, source)
    if prior is not None:
        perception = dataclasses.replace(perception, prior_soi_world_m=prior)
    per.done()
    rt = top.table("rtde")
    rtde = RtdeConfig(
        frequency_hz=rt.number("frequency_hz", low=1.0, high=500.0),
        watchdog_min_hz=rt.number("watchdog_min_hz", high=500.0, positive=True),
        connect_timeout_s=rt.number("connect_timeout_s", high=9.0, positive=True),
        move_timeout_s=rt.number("move_timeout_s", high=120.0, positive=True),
    )
    rt.done()
    handeye = None
    if "handeye" in data:
        he = top.table("handeye")
        handeye = HandEyeRecord(
            method=he.string("method", HANDEYE_METHODS),
            residual_rotation_deg=he.number("residual_rotation_deg", low=0.0),
            residual_translation_mm=he.number("residual_translation_mm", low=0.0),
            date_utc=he.string("date_utc"),
            backend=he.string("backend", BACKENDS),
            poses_used=he.integer("poses_used", 3, 10**6),
            pose_source=he.string("pose_source"),
            active_tcp=he.transform("active_tcp"),
        )
        he.done()
    top.done()
    cfg = RealConfig(scale, soi_source, centre, radius, pitch, yaw, perceiver, actor, ko_lo,
                     ko_hi, camera, overhead, colour, perception, rtde, source, handeye)
    _check_geometry(cfg)
    return cfg


_PRIOR_WHAT = "a list of at least 3 points [x, y, z] of finite numbers (world frame, m)"


def _prior_points(t: _Table, key: str, v: Any) -> tuple[tuple[float, float, float], ...]:
    """``v`` as at least 3 points of 3 finite numbers, or a :class:`ConfigError`."""
    if not isinstance(v, list) or len(v) < 3:
        n = len(v) if isinstance(v, list) else None
        t.fail(f"must be {_PRIOR_WHAT}, got " + (f"{n} point(s)" if n is not None
                                                   else repr(v)), key)
    out = []
    for i, p in enumerate(v):
        ok = (isinstance(p, list | tuple) and len(p) == 3
              and all(isinstance(x, int | float) and not isinstance(x, bool)
                      and math.isfinite(x) for x in p))
        if not ok:
            t.fail(f"must be {_PRIOR_WHAT}; point {i} is {p!r}", key)
        out.append((float(p[0]), float(p[1]), float(p[2])))
    return tuple(out)


def _read_points(t: _Table, key: str, path: Path) -> list[list[float]]:
    """The rows of a text file of points: ``x y z`` or ``x, y, z`` per line, ``#``
    comments."""
    try:
        text = path.read_text()
    except OSError as exc:
        t.fail(f"cannot read {path}: {exc.strerror or exc}", key)
    except UnicodeDecodeError:
        t.fail(f"{path} is not UTF-8 text", key)
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        try:
            rows.append([float(x) for x in line.split()])
        except ValueError:
            t.fail(f"{path} line {n}: not numbers: {line!r}", key)
    return rows


def _prior_soi(t: _Table, source: str) -> tuple[tuple[float, float, float], ...] | None:
    """The ``[perception]`` table's optional prior SOI (:class:`PerceptionConfig`)."""
    has_list, has_file = "prior_soi_world_m" in t.data, "prior_soi_file" in t.data
    if has_list and has_file:
        t.fail("give one of prior_soi_world_m and prior_soi_file, not both",
               "prior_soi_file")
    if has_list:
        return _prior_points(t, "prior_soi_world_m", t.raw("prior_soi_world_m"))
    if has_file:
        name = t.string("prior_soi_file")
        path = Path(name)
        if not path.is_absolute() and source != "<dict>":
            path = Path(source).parent / path  # relative to the config file
        return _prior_points(t, "prior_soi_file", _read_points(t, "prior_soi_file", path))
    return None


def _inside(p: np.ndarray, lo: tuple, hi: tuple) -> bool:
    return bool(np.all(p >= np.asarray(lo)) and np.all(p <= np.asarray(hi)))


def _check_geometry(cfg: RealConfig) -> None:
    """Cross-key checks: a rig that contradicts itself is refused before anything moves."""
    from davs.real.transforms import camera_pose_world

    a = cfg.actor
    rest = np.asarray(a.rest_world_m)
    if not _inside(rest, a.box_low_world_m, a.box_high_world_m):
        raise ConfigError(f"{cfg.source}: [actor] rest_world_m {list(a.rest_world_m)} lies "
                          f"outside the actor's box {list(a.box_low_world_m)} .. "
                          f"{list(a.box_high_world_m)}")
    if _inside(rest, cfg.keep_out_low_world_m, cfg.keep_out_high_world_m):
        raise ConfigError(f"{cfg.source}: [actor] rest_world_m lies inside the keep-out zone")
    # The four corners of the camera's pitch/yaw range must lie outside the keep-out zone.
    for p in cfg.pitch_limits_deg:
        for y in cfg.yaw_limits_deg:
            t = camera_pose_world(np.asarray(cfg.centre_world_m), cfg.radius_m,
                                  math.radians(p), math.radians(y))
            if _inside(t[:3, 3], cfg.keep_out_low_world_m, cfg.keep_out_high_world_m):
                raise ConfigError(f"{cfg.source}: [keep_out] contains the camera pose at pitch "
                                  f"{p:g}, yaw {y:g} deg")
    prior = cfg.perception.prior_soi_world_m
    if prior is not None:
        # The prior must give a DAVS (a ring about V0's vertical, V0 below it): tried at the
        # middle of the camera's limits.
        from davs.geometry import sphere
        from davs.geometry.davs import build_davs

        pitch, yaw = (math.radians(sum(lim) / 2)
                      for lim in (cfg.pitch_limits_deg, cfg.yaw_limits_deg))
        centre = np.asarray(cfg.centre_world_m)
        low = int(np.argmin(np.asarray(prior)[:, 2]))
        if prior[low][2] <= centre[2]:
            # V0 lies inside the bag, below its rim; a ring below V0 would lead the camera
            # below the horizon, where it cannot go.
            raise ConfigError(f"{cfg.source}: [perception]: the prior SOI must lie above the "
                              f"sphere centre (z > {centre[2]:g} m); point {low} is "
                              f"{list(prior[low])}")
        try:
            build_davs(np.asarray(prior), sphere.camera_position(centre, cfg.radius_m, pitch,
                                                                 yaw), centre, cfg.radius_m)
        except ValueError as exc:
            raise ConfigError(f"{cfg.source}: [perception]: the prior SOI gives no DAVS (at "
                              f"the middle of the camera's limits): {exc}") from None


def load_config(path: str | Path | None = None) -> RealConfig:
    """Read and validate a rig TOML file (default: :data:`EXAMPLE_CONFIG`).

    Raises:
        ConfigError: unreadable file, not UTF-8, TOML syntax error or invalid content.
    """
    p = Path(path) if path is not None else EXAMPLE_CONFIG
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read the config {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the bytes as UTF-8 first
        raise ConfigError(f"cannot read the config {p}: not UTF-8 text (byte "
                          f"{exc.start}: {exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return parse_config(data, str(p))


def example_text() -> str:
    """The shipped example config, as text."""
    return EXAMPLE_CONFIG.read_text()
