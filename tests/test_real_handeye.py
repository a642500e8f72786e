"""Hand-eye calibration (davs.real.handeye, ``davs calibrate-handeye``): the solver on
synthetic poses, ChArUco detection + PnP on warped board images, the sim backend end to end
against its known mount, the ur backend against the fake, and the CLI's errors."""

from __future__ import annotations

import math
import tomllib

import cv2
import numpy as np
import pytest

from davs.cli import main
from davs.real.config import ConfigError, load_config, parse_config
from davs.real.fake_ur import FakeController, fake_modules
from davs.real.handeye import (
    METHODS,
    CharucoSpec,
    HandEyeError,
    HandEyeSettings,
    calibrate_handeye,
    charuco_image,
    detect_board,
    format_config,
    handeye_residual,
    plan_poses,
    record_of,
    run_calibration,
    sim_board_pose_world,
    solve_handeye,
)
from davs.real.interfaces import Intrinsics, RGBDCamera, RGBDFrame
from davs.real.transforms import (
    camera_pose_world,
    invert,
    make_transform,
    matrix_from_ur_pose,
    perceiver_tcp_pose,
    rotation_angle_deg,
    ur_pose_from_matrix,
)

CFG = load_config()
SPEC = CharucoSpec()
INTR = CFG.camera.intrinsics()
#: a true mount, a few mm and degrees off the config's
X_TRUE = CFG.perceiver.tcp_offset.matrix() @ make_transform([0.003, -0.004, 0.006],
                                                            [1.0, -0.7, 2.0])
T_WORLD_BOARD = sim_board_pose_world(SPEC)


def _err(x: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return 1e3 * float(np.linalg.norm(x[:3, 3] - truth[:3, 3])), rotation_angle_deg(x, truth)


def _general_poses(rng: np.random.Generator, k: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Flange poses with rotations about many axes; board poses seen by the camera X_TRUE."""
    fb, cb = [], []
    for _ in range(k):
        f = make_transform(rng.uniform(-0.4, 0.4, 3) + [0.6, 0, 0.4], rng.uniform(-40, 40, 3))
        fb.append(f)
        cb.append(invert(f @ X_TRUE) @ T_WORLD_BOARD)
    return np.asarray(fb), np.asarray(cb)


def _sphere_poses(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Flange poses of the calibration's own plan (camera on the sphere, looking at V0)."""
    fb, cb = [], []
    for p, y in plan_poses(k, (math.radians(-85), math.radians(-35)),
                           (math.radians(45), math.radians(135))):
        t_wc = camera_pose_world(np.zeros(3), CFG.radius_m, p, y)
        fb.append(t_wc @ invert(X_TRUE))
        cb.append(invert(t_wc) @ T_WORLD_BOARD)
    return np.asarray(fb), np.asarray(cb)


def _perturb(t: np.ndarray, rng: np.random.Generator, mm: float, deg: float) -> np.ndarray:
    return t @ make_transform(rng.normal(0, mm * 1e-3, 3), rng.normal(0, deg, 3))


# ---------------------------------------------------------------------- solver
def test_all_five_methods_recover_x_noise_free():
    fb, cb = _general_poses(np.random.default_rng(0))
    assert handeye_residual(X_TRUE, fb, cb) < (1e-8, 1e-6)
    methods = solve_handeye(fb, cb)
    assert [m.method for m in methods] == list(METHODS)
    for m in methods:
        mm, deg = _err(m.T_flange_camera, X_TRUE)
        assert mm < 2.0 and deg < 0.5, m.method
        assert m.translation_rms_mm < 1e-3 and m.rotation_rms_deg < 1e-4, m.method


def test_methods_recover_x_from_noisy_poses():
    rng = np.random.default_rng(1)
    fb, cb = _general_poses(rng, 20)
    fb = np.asarray([_perturb(t, rng, 0.2, 0.02) for t in fb])
    cb = np.asarray([_perturb(t, rng, 0.3, 0.05) for t in cb])
    methods = solve_handeye(fb, cb)
    for m in methods:
        mm, deg = _err(m.T_flange_camera, X_TRUE)
        assert mm < 2.0 and deg < 0.5, (m.method, mm, deg)
        assert 0.05 < m.translation_rms_mm < 5.0  # noise shows in the residual
    best = min(methods, key=lambda m: m.score_mm)
    assert best.score_mm == pytest.approx(best.translation_rms_mm + 1e3 * float(np.median(
        np.linalg.norm(cb[:, :3, 3], axis=1))) * math.radians(best.rotation_rms_deg))


def test_sphere_poses_recover_x_and_andreff_is_flagged_not_chosen():
    """On the plan's poses (every optical axis through V0) ANDREFF degenerates; the residual
    says so and the best is another method."""
    fb, cb = _sphere_poses(20)
    methods = {m.method: m for m in solve_handeye(fb, cb)}
    for name in ("TSAI", "PARK", "HORAUD", "DANIILIDIS"):
        mm, deg = _err(methods[name].T_flange_camera, X_TRUE)
        assert mm < 2.0 and deg < 0.5, name
    assert methods["ANDREFF"].score_mm > 10.0
    assert min(methods.values(), key=lambda m: m.score_mm).method != "ANDREFF"


def test_swapped_or_inverted_inputs_fail_the_residual_check():
    fb, cb = _general_poses(np.random.default_rng(2))
    s = HandEyeSettings()

    def ok(r: tuple[float, float]) -> bool:
        return r[0] <= s.max_rotation_deg and r[1] <= s.max_translation_mm

    assert ok(handeye_residual(X_TRUE, fb, cb))
    # the inverse of X, and X tested against swapped A/B: both fail
    assert not ok(handeye_residual(invert(X_TRUE), fb, cb))
    assert not ok(handeye_residual(X_TRUE, cb, fb))
    # solutions from swapped A/B (camera poses given as flange poses) and from inverted
    # board poses (T_board_camera for T_camera_board) fail on the true data
    for bad_fb, bad_cb in ((cb, fb), (fb, np.asarray([invert(t) for t in cb]))):
        for m in solve_handeye(bad_fb, bad_cb):
            if np.all(np.isfinite(m.T_flange_camera)):
                assert not ok(handeye_residual(m.T_flange_camera, fb, cb)), m.method


def test_solver_refuses_too_few_poses():
    fb, cb = _general_poses(np.random.default_rng(3), 2)
    with pytest.raises(HandEyeError, match="at least 3"):
        solve_handeye(fb, cb)


def test_plan_spreads_poses_inside_the_ranges():
    poses = np.asarray(plan_poses(30, (-1.4, -0.6), (0.8, 2.3)))
    assert poses.shape == (30, 2)
    assert np.all((poses[:, 0] > -1.4) & (poses[:, 0] < -0.6))
    assert np.all((poses[:, 1] > 0.8) & (poses[:, 1] < 2.3))
    assert len({tuple(p) for p in poses.round(6)}) == 30
    assert np.ptp(poses[:, 0]) > 0.6 and np.ptp(poses[:, 1]) > 1.2


# ---------------------------------------------------------------------- detection
PX, MARGIN = 100, 50


def warp_board(t_camera_board: np.ndarray, intr: Intrinsics = INTR) -> np.ndarray:
    """``(H, W, 3)`` image of the board at ``t_camera_board`` (a homography, bilinear)."""
    tex = charuco_image(SPEC, PX, MARGIN)
    s = PX / SPEC.square_m
    # texture pixel-centre coordinates of board-plane metres (x, y)
    a = np.array([[s, 0, MARGIN - 0.5], [0, s, MARGIN - 0.5], [0, 0, 1]])
    h = intr.matrix() @ t_camera_board[:3, [0, 1, 3]] @ np.linalg.inv(a)
    img = cv2.warpPerspective(tex, h, (intr.width, intr.height), flags=cv2.INTER_LINEAR,
                              borderValue=150)
    return np.repeat(img[..., None], 3, axis=2)


def test_detection_and_pnp_on_a_warped_board():
    t_wc = camera_pose_world(np.zeros(3), CFG.radius_m, math.radians(-55), math.radians(70))
    t_cb = invert(t_wc) @ T_WORLD_BOARD
    obs = detect_board(warp_board(t_cb), INTR, SPEC)
    assert obs is not None and obs.corners >= 40
    mm, deg = _err(obs.T_camera_board, t_cb)
    assert mm < 1.0 and deg < 0.2 and obs.reprojection_rms_px < 0.3
    # corner noise shows in the reprojection error; the generator is required
    noisy = detect_board(warp_board(t_cb), INTR, SPEC, corner_noise_px=0.5,
                         rng=np.random.default_rng(0))
    assert 0.3 < noisy.reprojection_rms_px < 0.8
    with pytest.raises(ValueError, match="rng"):
        detect_board(warp_board(t_cb), INTR, SPEC, corner_noise_px=0.5)


def test_detection_refuses_mirrored_and_empty_images():
    t_wc = camera_pose_world(np.zeros(3), CFG.radius_m, math.radians(-70), math.radians(90))
    img = warp_board(invert(t_wc) @ T_WORLD_BOARD)
    assert detect_board(img[:, ::-1].copy(), INTR, SPEC) is None
    assert detect_board(np.full_like(img, 150), INTR, SPEC) is None


# ---------------------------------------------------------------------- sim backend
@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
@pytest.mark.parametrize("noise_px", [0.0, 0.5])
def test_sim_backend_recovers_its_true_mount(noise_px):
    """The issue's requirement: 2 mm and 0.5 deg from noise-free and noisy images."""
    run = run_calibration(CFG, "sim", 60, HandEyeSettings(corner_noise_px=noise_px),
                          rng=np.random.default_rng(0))
    err = run.errors()
    assert run.result.poses_used == 60 and run.result.accepted
    assert err["translation_error_mm"] < 2.0 and err["rotation_error_deg"] < 0.5, err
    # the truth is not the config's nominal mount: a calibration that changed nothing fails
    mm, _ = _err(CFG.perceiver.tcp_offset.matrix(), run.truth)
    assert mm > 5.0


# ---------------------------------------------------------------------- ur backend (fake)
class WarpCamera(RGBDCamera):
    """A camera on the fake perceiver's flange at X_TRUE, seeing the warped board."""

    name = "camera"

    def __init__(self, ctrl: FakeController, blank: bool = False) -> None:
        self.ctrl, self.blank, self.intrinsics = ctrl, blank, INTR
        self.t_world_base = CFG.perceiver.T_world_base.matrix()

    def frame(self) -> RGBDFrame:
        flange = matrix_from_ur_pose(self.ctrl.tcp_pose) @ invert(
            matrix_from_ur_pose(self.ctrl.tcp_offset))
        t_cb = invert(self.t_world_base @ flange @ X_TRUE) @ T_WORLD_BOARD
        img = warp_board(t_cb)
        if self.blank:
            img[:] = 150
        return RGBDFrame(img, np.zeros(img.shape[:2], np.float32), INTR)


def _fake_rig() -> tuple[FakeController, FakeController, object]:
    start = perceiver_tcp_pose(math.radians(-60), math.radians(90), np.zeros(3),
                               CFG.radius_m, CFG.perceiver.T_world_base.matrix())
    p = FakeController(CFG.perceiver.host, tcp_pose=ur_pose_from_matrix(start), reach_m=2.0,
                       busy_polls=0)
    a = FakeController(CFG.actor.host, reach_m=2.0, busy_polls=0)
    return p, a, fake_modules(p, a)


def test_fake_reports_the_flange_under_the_tcp_offset():
    p, _, mods = _fake_rig()
    from davs.real.ur import URArm

    arm = URArm("perceiver", CFG.perceiver, CFG.rtde, mods)
    f = arm.flange_pose()
    np.testing.assert_allclose(f @ CFG.perceiver.tcp_offset.matrix(), arm.tcp_pose(),
                               atol=1e-9)
    assert "getActualToolFlangePose" in p.names()


def test_ur_backend_calibrates_from_flange_poses():
    p, a, mods = _fake_rig()
    run = run_calibration(CFG, "ur", 12, ur_modules=mods, camera=WarpCamera(p))
    mm, deg = _err(run.result.best.T_flange_camera, X_TRUE)
    assert mm < 2.0 and deg < 0.5 and run.result.accepted
    assert p.names().count("getActualToolFlangePose") == 12
    assert "getActualToolFlangePose" in run.pose_source
    np.testing.assert_allclose(run.active_tcp, CFG.perceiver.tcp_offset.matrix())
    # had the TCP (camera) poses been used as flange poses, X would be about the identity
    tcp = np.asarray([f @ CFG.perceiver.tcp_offset.matrix() for f in run.result.T_base_flange])
    wrong = solve_handeye(tcp, run.result.T_camera_board)
    assert min(_err(m.T_flange_camera, X_TRUE)[0] for m in wrong
               if np.all(np.isfinite(m.T_flange_camera))) > 20.0
    assert "stopScript" in p.names() and "stopScript" in a.names()  # released


def test_board_never_found_is_an_error():
    p, _, mods = _fake_rig()
    with pytest.raises(HandEyeError, match="found in 0 of 4 frames"):
        run_calibration(CFG, "ur", 4, ur_modules=mods, camera=WarpCamera(p, blank=True))


def test_too_few_poses_is_refused_before_anything_connects():
    p, _, mods = _fake_rig()
    with pytest.raises(HandEyeError, match="at least 3"):
        run_calibration(CFG, "ur", 2, ur_modules=mods, camera=WarpCamera(p))
    assert p.calls == []
    with pytest.raises(HandEyeError, match="at least 3"):
        calibrate_handeye(CFG, None, None, None, 2)


# ---------------------------------------------------------------------- config
def test_written_config_loads_back_and_replaces_an_earlier_table():
    from davs.real.config import example_text

    fb, cb = _general_poses(np.random.default_rng(4))
    m = min(solve_handeye(fb, cb), key=lambda m: m.score_mm)
    from davs.real.handeye import HandEyeResult

    res = HandEyeResult(m, (m,), 12, 12, 0.6, True)
    rec = record_of(res, "ur", CFG.perceiver.tcp_offset.matrix(), "getActualToolFlangePose")
    text = format_config(example_text(), m.T_flange_camera, rec)
    again = format_config(text, X_TRUE, rec)  # a second calibration
    assert again.count("[handeye]") == 1
    cfg = parse_config(tomllib.loads(again))
    np.testing.assert_allclose(cfg.perceiver.tcp_offset.matrix(), X_TRUE, atol=1e-5)
    assert cfg.handeye.method == m.method and cfg.handeye.backend == "ur"
    assert cfg.handeye.date_utc.endswith("Z") and cfg.handeye.poses_used == 12
    assert "# flange -> D435 colour optical frame" in again  # comments kept
    bad = again.replace(f'method = "{m.method}"', 'method = "GUESS"')
    with pytest.raises(ConfigError, match="method"):
        parse_config(tomllib.loads(bad))


# ---------------------------------------------------------------------- CLI
def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("extra, needle", [
    (["--poses", "2"], "at least 3"),
    (["--poses", "5", "--config", "/nonexistent/rig.toml"], "cannot read the config"),
    (["--poses", "5", "--backend", "ur", "--pixel-noise-px", "0.5"], "sim backend only"),
    (["--poses", "5", "--pixel-noise-px", "nan"], "finite"),
])
def test_cli_bad_input_exits_2_with_one_line(capsys, tmp_path, extra, needle):
    assert main(["calibrate-handeye", "--out", str(tmp_path / "o.toml"), *extra]) == 2
    assert needle in _one_error_line(capsys)
    assert not (tmp_path / "o.toml").exists()


def test_cli_refuses_unreplaceable_config_and_unwritable_output(capsys, tmp_path):
    from davs.real.config import example_text

    txt = example_text()
    line = next(ln for ln in txt.splitlines() if ln.startswith("T_flange_camera"))
    sub = txt.replace(line, "").replace("[actor]", "[perceiver.T_flange_camera]\nxyz_m = "
                                        "[0.0, 0.06, 0.035]\nrpy_deg = [0.0, 0.0, -90.0]\n\n"
                                        "[actor]")
    (tmp_path / "sub.toml").write_text(sub)
    load_config(tmp_path / "sub.toml")  # a valid config, but not one we can rewrite
    assert main(["calibrate-handeye", "--poses", "5", "--config", str(tmp_path / "sub.toml"),
                 "--out", str(tmp_path / "o.toml")]) == 2
    assert "inline table" in _one_error_line(capsys)
    with pytest.raises(SystemExit) as e:
        main(["calibrate-handeye", "--poses", "5", "--out", str(tmp_path)])
    assert e.value.code == 2
    assert "folder" in capsys.readouterr().err


def test_cli_sim_writes_the_config_and_ends_with_the_error_json(capsys, tmp_path):
    import json

    out = tmp_path / "cal.toml"
    assert main(["calibrate-handeye", "--poses", "12", "--out", str(out)]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(last) >= {"translation_error_mm", "rotation_error_deg", "method"}
    cfg = load_config(out)
    assert cfg.handeye.method == last["method"] and cfg.handeye.backend == "sim"
    assert cfg.handeye.poses_used == 12
    assert last["translation_error_mm"] < 5.0


def test_cli_out_in_a_missing_folder_is_made_before_the_first_move(capsys, tmp_path,
                                                                 monkeypatch):
    import davs.real.handeye as handeye

    out = tmp_path / "new" / "sub" / "cal.toml"
    inner, seen = handeye.run_calibration, {}

    def run_calibration(*a, **k):  # the first move is inside
        seen["folder"] = out.parent.is_dir()
        return inner(*a, **k)

    monkeypatch.setattr(handeye, "run_calibration", run_calibration)
    assert main(["calibrate-handeye", "--poses", "3", "--out", str(out)]) == 0
    assert seen == {"folder": True}
    assert load_config(out).handeye.poses_used == 3
    assert [p.name for p in out.parent.iterdir()] == ["cal.toml"]  # no temporary left


def test_cli_a_config_that_cannot_be_written_is_one_line_exit_4(capsys, tmp_path,
                                                                full_disk):
    out = tmp_path / "cal.toml"
    out.write_text("# old\n")
    full_disk("cal.toml.tmp", room=10)
    assert main(["calibrate-handeye", "--poses", "3", "--out", str(out)]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"davs calibrate-handeye: error: cannot write {out}: No space left on "
                   f"device"], err
    assert out.read_text() == "# old\n" and [p.name for p in tmp_path.iterdir()] == \
        ["cal.toml"]


def test_a_residual_above_the_limits_is_not_accepted():
    p, _, mods = _fake_rig()
    run = run_calibration(CFG, "ur", 6, HandEyeSettings(max_translation_mm=1e-9),
                          ur_modules=mods, camera=WarpCamera(p))
    assert not run.result.accepted
    assert run.errors() is None  # no truth on hardware
