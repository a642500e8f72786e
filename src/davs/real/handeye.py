"""Hand-eye calibration of the perceiver: ``T_flange_camera`` from a ChArUco board.

The camera hangs from the perceiver's flange (eye in hand). The perceiver is flown through
``N`` poses on the camera sphere (through :class:`~davs.real.safety.SafetyLayer`, inside its
limits); at each one the flange pose ``T_base_flange_i`` is read (never a TCP pose: the
TCP offset *is* the thing being calibrated) and the board pose ``T_camera_board_i`` is
estimated from the colour frame (ChArUco corners, ``cv2.solvePnP`` with the camera
intrinsics, no distortion: the D435's colour stream is rectified). Then
``cv2.calibrateHandEye`` solves ``X = T_flange_camera`` with each of its five methods.

**Residual** (:func:`handeye_residual`). The board is fixed in the base frame, so
``T_base_flange_i X T_camera_board_i`` is the same for every ``i``. For every pair
``i < j``: ``A = inv(T_base_flange_j) T_base_flange_i`` (flange motion), ``B =
T_camera_board_j inv(T_camera_board_i)`` (camera motion) and ``AX = XB``. The pair's error
is ``E = inv(A X) X B``; its rotation angle (deg) and the norm of its translation (mm) are
averaged as root mean squares over all pairs. The best method is the one with the smallest
``translation_rms_mm + distance_mm * rotation_rms_rad`` (``distance_mm``: the median
camera-board distance), i.e. the error both parts cause at the board.

**Noise.** ``corner_noise_px`` adds Gaussian noise of that sigma (pixels, each axis) to the
detected corner positions before PnP (the sim backend's "pixel noise").
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from davs.real.config import HANDEYE_METHODS
from davs.real.interfaces import Arm, Intrinsics, RGBDCamera
from davs.real.transforms import invert, rotation_angle_deg

__all__ = ["METHODS", "BoardObservation", "CalibrationRun", "CharucoSpec", "HandEyeError",
           "HandEyeResult", "HandEyeSettings", "MethodResult", "calibrate_handeye",
           "camera_intrinsics", "charuco_image", "detect_board", "format_config",
           "handeye_residual", "plan_poses", "record_of", "result_summary", "run_calibration",
           "sim_board_pose_world", "sim_lab", "solve_handeye"]

log = logging.getLogger(__name__)

#: ``cv2.calibrateHandEye`` methods, in the order they are tried
METHODS = HANDEYE_METHODS


class HandEyeError(ValueError):
    """Unusable input: too few poses, the board not found often enough, ..."""


@dataclass(frozen=True)
class CharucoSpec:
    """The ChArUco board (print it at this size; :func:`charuco_image` draws it).

    The board frame is OpenCV's: origin at the board's outer top-left corner, x along the
    ``squares_x`` side, y along the other, z into the board (away from a viewer).
    """

    squares_x: int = 9
    squares_y: int = 7
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def board(self) -> Any:
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m,
                                      self.marker_m, d)


@dataclass(frozen=True)
class HandEyeSettings:
    """How the calibration runs.

    Attributes:
        board: the board.
        pitch_deg, yaw_deg: the camera's pitch/yaw range for the poses (deg), intersected
            with the safety layer's limits (a flat board is hard to read below 35 deg).
        min_corners: fewest ChArUco corners for a frame to count.
        min_poses: fewest usable frames.
        max_rotation_deg, max_translation_mm: the best method's residual must stay below
            both, or the calibration is rejected.
        corner_noise_px: Gaussian noise added to detected corners (pixels; sim tests).
    """

    board: CharucoSpec = field(default_factory=CharucoSpec)
    pitch_deg: tuple[float, float] = (-85.0, -35.0)
    yaw_deg: tuple[float, float] = (45.0, 135.0)
    min_corners: int = 8
    min_poses: int = 3
    max_rotation_deg: float = 1.0
    max_translation_mm: float = 10.0
    corner_noise_px: float = 0.0


@dataclass(frozen=True)
class BoardObservation:
    """The board seen in one frame.

    Attributes:
        T_camera_board: ``(4, 4)`` board frame -> camera optical frame (metres).
        corners: ChArUco corners used.
        reprojection_rms_px: PnP reprojection error.
    """

    T_camera_board: np.ndarray
    corners: int
    reprojection_rms_px: float


@dataclass(frozen=True)
class MethodResult:
    """One ``cv2.calibrateHandEye`` method's solution and its AX = XB residual."""

    method: str
    T_flange_camera: np.ndarray
    rotation_rms_deg: float
    translation_rms_mm: float
    score_mm: float


@dataclass(frozen=True)
class HandEyeResult:
    """A calibration.

    Attributes:
        best: the method with the lowest score.
        methods: every method, in :data:`METHODS` order.
        poses_planned, poses_used: poses visited / with the board found.
        board_distance_m: median camera-board distance.
        accepted: the best residual is within the settings' limits.
        skipped: ``(pose index, reason)`` of frames not used.
        T_base_flange, T_camera_board: the used samples ``(K, 4, 4)``.
    """

    best: MethodResult
    methods: tuple[MethodResult, ...]
    poses_planned: int
    poses_used: int
    board_distance_m: float
    accepted: bool
    skipped: tuple[tuple[int, str], ...] = ()
    T_base_flange: np.ndarray | None = None
    T_camera_board: np.ndarray | None = None


# ---------------------------------------------------------------------- board
def charuco_image(spec: CharucoSpec, px_per_square: int = 100, margin_px: int = 50
                  ) -> np.ndarray:
    """``(H, W)`` uint8 board image with a white margin of ``margin_px`` on every side
    (board edge at pixel edge ``margin_px``; ``px_per_square`` pixels per square)."""
    w = spec.squares_x * px_per_square + 2 * margin_px
    h = spec.squares_y * px_per_square + 2 * margin_px
    return spec.board().generateImage((w, h), marginSize=margin_px)


def detect_board(image_rgb: np.ndarray, intrinsics: Intrinsics, spec: CharucoSpec,
                 min_corners: int = 8, corner_noise_px: float = 0.0,
                 rng: np.random.Generator | None = None) -> BoardObservation | None:
    """Find the board in a colour image and estimate its pose.

    Args:
        image_rgb: ``(H, W, 3)`` uint8 RGB (or ``(H, W)`` grey).
        intrinsics: of the image (no distortion).
        spec: the board.
        min_corners: fewer ChArUco corners found = None.
        corner_noise_px: sigma of Gaussian noise added to each corner coordinate (px).
        rng: the noise's generator (required when ``corner_noise_px > 0``).

    Returns:
        The observation, or None when the board is not found well enough.
    """
    import cv2

    img = np.asarray(image_rgb)
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    board = spec.board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if corners is None or ids is None or len(ids) < max(min_corners, 6):
        return None
    corners = corners.astype(np.float64)
    if corner_noise_px > 0:
        if rng is None:
            raise ValueError("corner_noise_px > 0 needs an rng")
        corners = corners + rng.normal(0.0, corner_noise_px, corners.shape)
    obj, imgp = board.matchImagePoints(corners.astype(np.float32), ids)
    k = intrinsics.matrix()
    ok, rvec, tvec = cv2.solvePnP(obj, imgp, k, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - imgp.reshape(-1, 2)) ** 2,
                                        axis=1))))
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return BoardObservation(t, int(len(ids)), rms)


# ---------------------------------------------------------------------- solver
def handeye_residual(t_flange_camera: np.ndarray, t_base_flange: np.ndarray,
                     t_camera_board: np.ndarray) -> tuple[float, float]:
    """``(rotation_rms_deg, translation_rms_mm)`` of AX = XB over all pose pairs (module
    docstring).

    Args:
        t_flange_camera: ``(4, 4)`` X.
        t_base_flange: ``(K, 4, 4)`` flange poses, base frame (metres).
        t_camera_board: ``(K, 4, 4)`` board poses, camera frame (metres).
    """
    x = np.asarray(t_flange_camera, dtype=float)
    rot, tra = [], []
    k = len(t_base_flange)
    for i in range(k):
        for j in range(i + 1, k):
            a = invert(t_base_flange[j]) @ t_base_flange[i]
            b = t_camera_board[j] @ invert(t_camera_board[i])
            e = invert(a @ x) @ (x @ b)
            rot.append(rotation_angle_deg(np.eye(4), e))
            tra.append(1e3 * float(np.linalg.norm(e[:3, 3])))
    if not rot:
        raise HandEyeError("the residual needs at least two poses")
    return (float(np.sqrt(np.mean(np.square(rot)))), float(np.sqrt(np.mean(np.square(tra)))))


def solve_handeye(t_base_flange: Sequence[np.ndarray], t_camera_board: Sequence[np.ndarray],
                  board_distance_m: float | None = None) -> tuple[MethodResult, ...]:
    """Solve X = T_flange_camera with all five methods.

    Args:
        t_base_flange: ``K`` ``(4, 4)`` flange poses (base frame, metres), ``K >= 3``.
        t_camera_board: ``K`` ``(4, 4)`` board poses in the camera frame (metres).
        board_distance_m: the lever arm of the score (default: median camera-board
            distance).

    Returns:
        One :class:`MethodResult` per method, in :data:`METHODS` order (a method that
        fails or returns non-finite numbers gets infinite residuals).
    """
    import cv2

    fb = np.asarray(t_base_flange, dtype=float)
    cb = np.asarray(t_camera_board, dtype=float)
    if fb.shape != cb.shape or fb.ndim != 3 or fb.shape[1:] != (4, 4):
        raise HandEyeError(f"need matching (K, 4, 4) pose stacks, got {fb.shape} and "
                           f"{cb.shape}")
    if len(fb) < 3:
        raise HandEyeError(f"hand-eye calibration needs at least 3 usable poses, got "
                           f"{len(fb)}")
    d = (float(np.median(np.linalg.norm(cb[:, :3, 3], axis=1))) if board_distance_m is None
         else float(board_distance_m))
    out = []
    for name in METHODS:
        try:
            r, t = cv2.calibrateHandEye(list(fb[:, :3, :3]), list(fb[:, :3, 3]),
                                        list(cb[:, :3, :3]), list(cb[:, :3, 3]),
                                        method=getattr(cv2, f"CALIB_HAND_EYE_{name}"))
            x = np.eye(4)
            x[:3, :3], x[:3, 3] = r, np.ravel(t)
            if not np.all(np.isfinite(x)) or abs(np.linalg.det(x[:3, :3]) - 1.0) > 1e-6:
                raise ValueError("no rotation matrix")
            rot, tra = handeye_residual(x, fb, cb)
        except (cv2.error, ValueError, np.linalg.LinAlgError) as exc:
            log.info("hand-eye method %s failed: %s", name, exc)  # shown in the table
            x, rot, tra = np.full((4, 4), np.nan), math.inf, math.inf
        out.append(MethodResult(name, x, rot, tra, tra + 1e3 * d * math.radians(rot)))
    return tuple(out)


# ---------------------------------------------------------------------- procedure
def plan_poses(n: int, pitch_limits_rad: tuple[float, float],
               yaw_limits_rad: tuple[float, float]) -> list[tuple[float, float]]:
    """``n`` camera ``(pitch, yaw)`` (rad) spread over the given ranges.

    A 2-D Halton sequence (bases 2, 3, unscrambled: deterministic) over the rectangle,
    visited in that order, so that every prefix spreads too and consecutive poses differ
    in both angles (hand-eye needs rotations about non-parallel axes).
    """
    def halton(i: int, base: int) -> float:
        f, r = 1.0, 0.0
        while i > 0:
            f /= base
            r += f * (i % base)
            i //= base
        return r

    (p0, p1), (y0, y1) = pitch_limits_rad, yaw_limits_rad
    return [(p0 + (p1 - p0) * halton(i + 1, 2), y0 + (y1 - y0) * halton(i + 1, 3))
            for i in range(n)]


def calibrate_handeye(cfg: Any, perceiver: Arm, camera: RGBDCamera, safety: Any,
                      n_poses: int, settings: HandEyeSettings | None = None,
                      rng: np.random.Generator | None = None,
                      on_pose: Callable[[int, BoardObservation | None], None] | None = None
                      ) -> HandEyeResult:
    """Run the calibration (module docstring).

    Args:
        cfg: the rig (:class:`~davs.real.config.RealConfig`).
        perceiver: the arm carrying ``camera``; must report :meth:`Arm.flange_pose`.
        camera: the perceiver's camera.
        safety: the :class:`~davs.real.safety.SafetyLayer` every move goes through.
        n_poses: poses to visit (>= settings.min_poses).
        settings: see :class:`HandEyeSettings`.
        rng: for ``corner_noise_px`` (required when it is > 0).
        on_pose: called after each pose with its index and observation (None: not found).

    Raises:
        HandEyeError: too few poses asked for, or too few frames with the board.
        SafetyStop: a move was refused or the rig stopped.
    """
    s = settings or HandEyeSettings()
    if n_poses < s.min_poses:
        raise HandEyeError(f"--poses must be at least {s.min_poses}, got {n_poses}")
    plim = (max(math.radians(s.pitch_deg[0]), safety.pitch_limits_rad[0]),
            min(math.radians(s.pitch_deg[1]), safety.pitch_limits_rad[1]))
    ylim = (max(math.radians(s.yaw_deg[0]), safety.yaw_limits_rad[0]),
            min(math.radians(s.yaw_deg[1]), safety.yaw_limits_rad[1]))
    if plim[0] >= plim[1] or ylim[0] >= ylim[1]:
        raise HandEyeError("the calibration's pitch/yaw range does not overlap the config's "
                           "limits")
    flanges, boards, skipped = [], [], []
    poses = plan_poses(n_poses, plim, ylim)
    with safety.guard():
        for i, target in enumerate(poses):
            safety.fly_camera(target, "calibration")
            obs = detect_board(camera.frame().color_rgb, camera_intrinsics(camera), s.board,
                               s.min_corners, s.corner_noise_px, rng)
            if on_pose is not None:
                on_pose(i, obs)
            if obs is None:
                skipped.append((i, "board not found"))
                log.info("pose %d: board not found", i)
                continue
            flanges.append(perceiver.flange_pose())
            boards.append(obs.T_camera_board)
            log.info("pose %d: %d corners, reprojection %.3f px", i, obs.corners,
                     obs.reprojection_rms_px)
    if len(boards) < s.min_poses:
        raise HandEyeError(f"the board was found in {len(boards)} of {n_poses} frames; "
                           f"need at least {s.min_poses}")
    fb, cb = np.asarray(flanges), np.asarray(boards)
    d = float(np.median(np.linalg.norm(cb[:, :3, 3], axis=1)))
    methods = solve_handeye(fb, cb, d)
    best = min(methods, key=lambda m: m.score_mm)
    accepted = (best.rotation_rms_deg <= s.max_rotation_deg
                and best.translation_rms_mm <= s.max_translation_mm)
    return HandEyeResult(best, methods, n_poses, len(boards), d, accepted, tuple(skipped),
                         fb, cb)


def camera_intrinsics(camera: RGBDCamera) -> Intrinsics:
    """The camera's colour intrinsics (from its attribute, else from a frame)."""
    intr = getattr(camera, "intrinsics", None)
    return intr if isinstance(intr, Intrinsics) else camera.frame().intrinsics


# ---------------------------------------------------------------------- config
_TFC = re.compile(r"^(?P<indent>[ \t]*)T_flange_camera[ \t]*=[ \t]*\{[^}\n]*\}[^\n]*$",
                  re.MULTILINE)
#: the [handeye] table: its header and every line up to the next table header
_HANDEYE_TABLE = re.compile(r"^\[handeye\][^\n]*(?:\n(?![ \t]*\[)[^\n]*)*", re.MULTILINE)


def _transform_toml(t: np.ndarray) -> str:
    xyz = ", ".join(f"{v:.6f}" for v in t[:3, 3])
    rpy = ", ".join(f"{v:.5f}" for v in Rotation.from_matrix(t[:3, :3]).as_euler(
        "xyz", degrees=True))
    return f"{{ xyz_m = [{xyz}], rpy_deg = [{rpy}] }}"


def format_config(text: str, t_flange_camera: np.ndarray | None, record: dict | None,
                  source: str = "<config>") -> str:
    """The config ``text`` with ``T_flange_camera`` replaced and a ``[handeye]`` table
    (an earlier one is dropped) holding ``record``; comments are kept.

    With ``t_flange_camera=None`` only checks that the text can be rewritten.

    Raises:
        HandEyeError: ``T_flange_camera`` is not one inline table on one line.
    """
    if len(_TFC.findall(text)) != 1:
        raise HandEyeError(f"{source}: [perceiver] T_flange_camera must be written once, as "
                           f"an inline table on one line (T_flange_camera = {{ xyz_m = [...], "
                           f"rpy_deg = [...] }}), to be replaced")
    if t_flange_camera is None:
        return text
    out = _TFC.sub(lambda m: f"{m['indent']}T_flange_camera = "
                             f"{_transform_toml(t_flange_camera)}", text)
    out = _HANDEYE_TABLE.sub("", out).rstrip("\n") + "\n\n"
    lines = ["[handeye]",
             "# written by `davs calibrate-handeye`: the solution above and how it was found"]
    for k, v in (record or {}).items():
        if isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, np.ndarray):
            lines.append(f"{k} = {_transform_toml(v)}")
        elif isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        else:
            lines.append(f"{k} = {v}")
    return out + "\n".join(lines) + "\n"


def record_of(result: HandEyeResult, backend: str, active_tcp: np.ndarray,
              pose_source: str, now: _dt.datetime | None = None) -> dict:
    """The ``[handeye]`` table of a result."""
    when = (now or _dt.datetime.now(_dt.UTC)).strftime("%Y-%m-%dT%H:%M:%SZ")
    b = result.best
    return {"method": b.method, "residual_rotation_deg": round(b.rotation_rms_deg, 5),
            "residual_translation_mm": round(b.translation_rms_mm, 4), "date_utc": when,
            "backend": backend, "poses_used": result.poses_used,
            "pose_source": pose_source, "active_tcp": active_tcp}


def result_summary(result: HandEyeResult) -> dict:
    """JSON-friendly summary (no pose stacks)."""
    d = {k: v for k, v in asdict(result).items()
         if k not in ("T_base_flange", "T_camera_board", "methods", "best")}
    d["best"] = result.best.method
    d["methods"] = [{"method": m.method, "rotation_rms_deg": m.rotation_rms_deg,
                     "translation_rms_mm": m.translation_rms_mm, "score_mm": m.score_mm}
                    for m in result.methods]
    return d


# ---------------------------------------------------------------------- sim backend
#: the sim's true camera mount: the config's ``T_flange_camera`` times this (a few mm and
#: degrees off, as a hand-measured mount would be)
SIM_MOUNT_ERROR = ((0.004, -0.003, 0.005), (0.8, -1.2, 1.5))
#: the board's centre in the sim (world, m): on the sphere centre, facing up (the bag and
#: the rest of the scene are moved away, as an operator clears the table)
SIM_BOARD_CENTRE_WORLD_M = (0.0, 0.0, 0.0)


class _NoPaint:
    def update(self) -> None:
        pass


def sim_board_pose_world(spec: CharucoSpec) -> np.ndarray:
    """``T_world_board`` of the sim's board: flat, facing up (board z down), its x along
    world +y, centred on :data:`SIM_BOARD_CENTRE_WORLD_M`."""
    t = np.eye(4)
    t[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T
    w, h = spec.size_m
    t[:3, 3] = np.asarray(SIM_BOARD_CENTRE_WORLD_M) - t[:3, :3] @ np.array([w / 2, h / 2, 0])
    return t


def sim_lab(cfg: Any, spec: CharucoSpec, texture_path: str, seed: int = 0) -> tuple[Any,
                                                                                    np.ndarray]:
    """The sim backend set up for calibration: the bag world of ``CubeBagClean`` (latest
    version) scene ``seed``, the board (:func:`sim_board_pose_world`) rendered in it, and
    the camera mounted at the true ``T_flange_camera`` (config's times
    :data:`SIM_MOUNT_ERROR`).

    Returns:
        ``(lab, T_flange_camera_true)``.
    """
    from davs.env_specs import env_id_for
    from davs.envs.config import CubeBagConfig
    from davs.real.sim import SimLab
    from davs.real.transforms import make_transform
    from davs.sim.markers import TexturedPlane, clear_scene

    env_id = env_id_for(obstacle=False)
    lab = SimLab(cfg, env_id, CubeBagConfig.for_env(env_id))
    lab.reset_scene(seed)
    px, margin = 100, 50
    img = charuco_image(spec, px, margin)
    m = spec.square_m * margin / px
    t_wb = sim_board_pose_world(spec)
    plane = t_wb.copy()
    plane[:3, 3] = t_wb[:3, 3] - t_wb[:3, :3] @ np.array([m, m, 0.0])
    plane[:3, 3] = lab.world_m_to_pybullet(plane[:3, 3])
    w, h = spec.size_m
    board = TexturedPlane(lab.env.scene, img, (w + 2 * m) / lab.scale,
                          (h + 2 * m) / lab.scale, plane, texture_path)
    lab.paint.remove()
    clear_scene(lab.env.scene, keep=(board.body,))
    lab.paint = _NoPaint()  # the rim it paints is gone
    truth = cfg.perceiver.tcp_offset.matrix() @ make_transform(*SIM_MOUNT_ERROR)
    lab.perceiver.true_flange_camera = truth
    return lab, truth


# ---------------------------------------------------------------------- one run
@dataclass(frozen=True)
class CalibrationRun:
    """A calibration on a backend.

    Attributes:
        result: the solve.
        backend: ``sim`` or ``ur``.
        active_tcp: ``(4, 4)`` the TCP offset set on the perceiver while calibrating.
        pose_source: how the flange poses were read.
        truth: ``(4, 4)`` the sim's true ``T_flange_camera`` (None on hardware).
    """

    result: HandEyeResult
    backend: str
    active_tcp: np.ndarray
    pose_source: str
    truth: np.ndarray | None = None

    def errors(self) -> dict[str, float] | None:
        """``translation_error_mm`` / ``rotation_error_deg`` of the best against the truth."""
        if self.truth is None:
            return None
        x = self.result.best.T_flange_camera
        return {"translation_error_mm": 1e3 * float(np.linalg.norm(x[:3, 3]
                                                                    - self.truth[:3, 3])),
                "rotation_error_deg": rotation_angle_deg(x, self.truth)}


def run_calibration(cfg: Any, backend: str, n_poses: int,
                    settings: HandEyeSettings | None = None,
                    rng: np.random.Generator | None = None, texture_path: str | None = None,
                    ur_modules: Any = None, camera: RGBDCamera | None = None
                    ) -> CalibrationRun:
    """Connect ``backend``, calibrate, release everything (both arms stopped).

    Args:
        cfg: the rig.
        backend: ``sim`` (:func:`sim_lab`) or ``ur`` (two UR arms; the perceiver's
            RealSense unless ``camera`` is given).
        n_poses, settings, rng: see :func:`calibrate_handeye`.
        texture_path: the sim board's PNG (default: a temporary file).
        ur_modules: ur-rtde stand-ins (the fake), for ``ur``.
        camera: the perceiver's camera for ``ur`` (tests).
    """
    import os
    import tempfile

    from davs.real.safety import SafetyLayer

    s = settings or HandEyeSettings()
    if n_poses < s.min_poses:
        raise HandEyeError(f"--poses must be at least {s.min_poses}, got {n_poses}")
    active_tcp = cfg.perceiver.tcp_offset.matrix()
    if backend == "sim":
        with tempfile.TemporaryDirectory() as tmp:
            lab, truth = sim_lab(cfg, s.board, texture_path or os.path.join(tmp, "board.png"))
        try:
            safety = SafetyLayer(cfg, lab.perceiver, lab.actor)
            res = calibrate_handeye(cfg, lab.perceiver, lab.camera, safety, n_poses, s, rng)
        finally:
            lab.close()
        return CalibrationRun(res, backend, active_tcp, "sim flange (kinematic)", truth)
    if backend != "ur":
        raise ValueError(f"unknown backend {backend!r}")
    from davs.real.ur import connect_arms

    perceiver, actor = connect_arms(cfg, ur_modules)
    try:
        if camera is None:
            from davs.real.realsense import RealSenseCamera

            camera = RealSenseCamera(cfg.camera, "camera")
        safety = SafetyLayer(cfg, perceiver, actor)
        res = calibrate_handeye(cfg, perceiver, camera, safety, n_poses, s, rng)
    finally:
        for fn in (perceiver.close, actor.close, *([camera.close] if camera else [])):
            try:
                fn()
            except Exception:  # noqa: BLE001 - release everything we can
                log.exception("error while closing")
    return CalibrationRun(res, backend, active_tcp,
                          "getActualToolFlangePose (ur-rtde RTDEControlInterface)")
