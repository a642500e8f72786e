"""Task v1: the properties T1-T3 on one scene, view_from, version handling, the probe."""

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import davs  # noqa: F401
from davs.cli import main
from davs.env_specs import ALL_ENV_IDS, ENV_IDS, env_id_for, env_spec
from davs.envs.config import CubeBagConfig
from davs.experiments.config import TrainConfig
from davs.methods.scripted import make_scripted
from davs.probe import T2_DISTANCE, _drive_ee, _open_with_oracle, camera_grid, probe_directions


@pytest.fixture(scope="module")
def clean():
    env = gym.make("CubeBagClean-v2")
    yield env
    env.close()


def _grid_pixels(env, grid):
    return [env.unwrapped.view_from(p, y) for p, y in grid]


def _threshold(cfg):
    return cfg.success_cube_fraction * cfg.image_size ** 2


def test_env_specs_one_table():
    assert ENV_IDS == ("CubeBagClean-v5", "CubeBagObst-v5")
    assert set(ALL_ENV_IDS) == {"CubeBagClean-v5", "CubeBagObst-v5",
                                "CubeBagClean-v4", "CubeBagObst-v4",
                                "CubeBagClean-v3", "CubeBagObst-v3",
                                "CubeBagClean-v2", "CubeBagObst-v2", "CubeBagClean-v1",
                                "CubeBagObst-v1", "CubeBagClean-v0", "CubeBagObst-v0"}
    assert env_spec("CubeBagObst-v1").obstacle and not env_spec("CubeBagClean-v1").obstacle
    assert env_spec("CubeBagObst-v0").version == 0 and env_spec("CubeBagObst-v0").deprecated
    assert env_spec("CubeBagClean-v1").deprecated and env_spec("CubeBagClean-v2").deprecated
    assert env_spec("CubeBagClean-v3").deprecated and env_spec("CubeBagObst-v3").deprecated
    assert env_spec("CubeBagClean-v4").deprecated and env_spec("CubeBagObst-v4").deprecated
    assert not env_spec("CubeBagClean-v5").deprecated
    assert env_id_for(True, 0) == "CubeBagObst-v0" and env_id_for(False) == "CubeBagClean-v5"
    assert env_id_for(True) == "CubeBagObst-v5" and env_id_for(False, 3) == "CubeBagClean-v3"
    assert env_id_for(True, 1) == "CubeBagObst-v1"
    with pytest.raises(ValueError, match="unknown env id"):
        env_spec("CubeBagClean-v7")


def test_v0_is_deprecated_and_keeps_its_task():
    with pytest.warns(DeprecationWarning, match="without opening the bag; use CubeBagClean-v5"):
        env = gym.make("CubeBagClean-v0")
    try:
        cfg = env.unwrapped.config
        assert (cfg.task_version, cfg.flap_length, cfg.camera_max_step_deg) == (0, 0.0, 5.0)
        assert cfg.ee_box_high == (1.4, 0.4, 0.4)
        assert cfg.cube_placement == "drop"
    finally:
        env.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        gym.make("CubeBagObst-v5").close()


def test_v4_is_deprecated_and_says_clean_v5_is_the_same_task():
    with pytest.warns(DeprecationWarning, match="no ladder.* use CubeBagObst-v5"):
        gym.make("CubeBagObst-v4").close()
    with pytest.warns(DeprecationWarning, match="CubeBagClean-v5 is CubeBagClean-v4 unchanged"):
        env = gym.make("CubeBagClean-v4")
    try:
        cfg = env.unwrapped.config
        assert (cfg.task_version, cfg.obstacle_offset, cfg.obstacle_radius) == (
            4, (-0.5, 0.0, 0.9), 0.45)
    finally:
        env.close()


def test_v3_is_deprecated_and_says_clean_v4_is_the_same_task():
    with pytest.warns(DeprecationWarning, match="14 camera actions .* use CubeBagObst-v5"):
        gym.make("CubeBagObst-v3").close()
    with pytest.warns(DeprecationWarning, match="CubeBagClean-v4 is CubeBagClean-v3 unchanged"):
        env = gym.make("CubeBagClean-v3")
    try:
        cfg = env.unwrapped.config
        assert (cfg.task_version, cfg.tote, cfg.obstacle_offset) == (3, "lid", (-0.4, 0.0, 0.9))
    finally:
        env.close()


def test_v1_is_deprecated_and_keeps_its_drop():
    with pytest.warns(DeprecationWarning, match="swinging; .* use CubeBagObst-v5"):
        env = gym.make("CubeBagObst-v1")
    try:
        cfg = env.unwrapped.config
        assert (cfg.task_version, cfg.cube_placement, cfg.flap_length) == (1, "drop", 0.7)
        # v2 differs from v1 by the reset alone
        v2 = CubeBagConfig.for_env("CubeBagObst-v2")
        assert cfg.replace(task_version=2, cube_placement="laid") == v2
        # v1's reset as released: the drop runs into its 320-step cap on seed 0, v2's is
        # shorter and ends at rest
        _, info = env.reset(seed=0)
        assert info["settle_steps"] == 320
    finally:
        env.close()
    # a v1 run's config written before cube_placement existed reads as the drop
    old = CubeBagConfig.for_env("CubeBagClean-v1").to_dict()
    del old["cube_placement"]
    assert CubeBagConfig.from_dict(old).cube_placement == "drop"


def test_config_versions_and_hash():
    v1 = CubeBagConfig.for_env("CubeBagClean-v1")
    assert (v1.task_version, v1.flap_length, v1.camera_max_step_deg) == (1, 0.7, 2.0)
    assert CubeBagConfig.for_env("CubeBagObst-v1").obstacle
    # A dict written before v1 existed has no task_version: it is read as v0.
    old = {k: v for k, v in CubeBagConfig.for_env("CubeBagClean-v0").to_dict().items()
           if k not in ("task_version", "flap_length", "obstacle_offset", "ee_hold_position")}
    assert CubeBagConfig.from_dict(old) == CubeBagConfig.for_env("CubeBagClean-v0")
    assert CubeBagConfig.from_dict(v1.to_dict()) == v1
    assert v1.task_hash() == CubeBagConfig.for_env("CubeBagClean-v1").task_hash()
    assert v1.task_hash() != v1.replace(camera_max_step_deg=5.0).task_hash()
    assert v1.task_hash() != CubeBagConfig.for_env("CubeBagObst-v1").task_hash()
    with pytest.raises(ValueError, match="set by the env id"):
        CubeBagConfig.for_env("CubeBagClean-v1", task_version=0)
    with pytest.raises(ValueError, match="flap_length"):
        CubeBagConfig.for_env("CubeBagClean-v1", flap_length=-1)
    with pytest.raises(ValueError, match="task_version"):
        CubeBagConfig(task_version=6)


def test_train_config_records_version_and_hash():
    tc = TrainConfig(env_id="CubeBagObst-v1", env=CubeBagConfig.for_env("CubeBagObst-v1"))
    d = tc.to_dict()
    assert d["env_version"] == 1 and d["task_hash"] == tc.env.task_hash()
    assert TrainConfig.from_dict(json.loads(json.dumps(d))) == tc
    with pytest.raises(ValueError, match="task v5 but CubeBagClean-v0 is task v0"):
        TrainConfig(env_id="CubeBagClean-v0", env=CubeBagConfig())


def test_camera_grid_and_directions():
    cfg = CubeBagConfig()
    grid = camera_grid(cfg)
    assert len(grid) == 84
    assert grid[0] == (-89.0, 45.0) and grid[6] == (-89.0, 135.0) and grid[-1] == (-30.0, 135.0)
    d = probe_directions()
    assert d.shape == (14, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert len({tuple(np.round(v, 6)) for v in d}) == 14
    np.testing.assert_allclose(d.sum(axis=0), 0.0, atol=1e-12)  # symmetric set


def test_view_from_measures_without_side_effects():
    kw = dict(camera_birth="random", ee_birth="random")
    a, b = gym.make("CubeBagClean-v1", **kw), gym.make("CubeBagClean-v1", **kw)
    try:
        oa, ia = a.reset(seed=4)
        ob, ib = b.reset(seed=4)
        pose = np.degrees(ia["camera_pitch_yaw"])
        # At the env's own pose it reports what the env observed.
        v = a.unwrapped.view_from(*pose)
        assert v["cube_pixels"] == ia["cube_pixels"]
        assert v["ring_fraction"] == pytest.approx(ia["ring_fraction"])
        np.testing.assert_allclose(v["camera_world"], ia["camera_world"], atol=1e-9)
        other = a.unwrapped.view_from(-80.0, 100.0)
        np.testing.assert_allclose(np.degrees(np.radians([other["pitch_deg"],
                                                          other["yaw_deg"]])), [-80.0, 100.0])
        assert not np.allclose(other["camera_world"], ia["camera_world"])
        act = np.array([0.5, -0.2, 0.3, 0.7, -0.4], dtype=np.float32)
        ra = a.step(act)
        rb = b.step(act)
        for k in oa:
            np.testing.assert_array_equal(ra[0][k], rb[0][k])
        assert ra[1] == rb[1]
        np.testing.assert_array_equal(ra[4]["camera_pitch_yaw"], rb[4]["camera_pitch_yaw"])
        with pytest.raises(ValueError, match="finite"):
            a.unwrapped.view_from(float("nan"), 90.0)
    finally:
        a.close()
        b.close()


def test_t1_cube_hidden_from_every_grid_pose_at_rest(clean):
    cfg = clean.unwrapped.config
    clean.reset(seed=0)
    px = [v["cube_pixels"] for v in _grid_pixels(clean, camera_grid(cfg))]
    assert max(px) <= 0.25 * _threshold(cfg)


# +x (towards the camera), +z, +x+y+z; the last two are slow (the default run's time budget:
# see README.md, Set-up): the same check on task v2, a history version pinned bit for bit in
# test_task_versions.py
@pytest.mark.parametrize("direction", [0, pytest.param(4, marks=pytest.mark.slow),
                                       pytest.param(6, marks=pytest.mark.slow)])
def test_t2_small_moves_do_not_open(clean, direction):
    cfg = clean.unwrapped.config
    _, info = clean.reset(seed=1)
    d = probe_directions()[direction]
    sc = clean.unwrapped.scene
    target = np.clip(info["ee_rest_world"] + T2_DISTANCE * d, sc.ee_low, sc.ee_high)
    n, fail = _drive_ee(clean, target)
    assert fail is None and n >= 8
    assert np.linalg.norm(sc.ee_world() - target) < 0.05
    views = _grid_pixels(clean, camera_grid(cfg))
    assert not any(v["success"] for v in views)
    assert max(v["cube_pixels"] for v in views) < _threshold(cfg)


def test_t3_t4_oracle_opening_shows_the_cube_clearly_far_from_the_birth(clean):
    cfg = clean.unwrapped.config
    oracle = make_scripted("oracle", task_version=1)
    assert _open_with_oracle(clean, oracle, 2) is None
    views = _grid_pixels(clean, camera_grid(cfg))
    ok = [v for v in views if v["ring_fraction"] >= cfg.success_ring_fraction]
    assert max(v["cube_pixels"] for v in ok) >= 1.3 * _threshold(cfg)
    # The nearest successful pose is far from the fixed birth in camera actions.
    from davs.geometry import sphere

    birth = sphere.unit_from_pitch_yaw(*np.radians(cfg.camera_fixed_deg))
    dist = min(sphere.distance(birth, sphere.unit_from_pitch_yaw(
        math.radians(v["pitch_deg"]), math.radians(v["yaw_deg"]))) for v in views if v["success"])
    assert dist / math.radians(cfg.camera_max_step_deg) >= 15


#: actions the actor alone gets: over three times what the oracle needs (some 25), long
#: past its EE's arrival at the open pose, after which only the cloth settles (the camera
#: stays at its birth); the whole 200-action horizon is the probe's T5 (a slow test)
ACTOR_ALONE_ACTIONS = 80


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_oracle_solves_v1_and_actor_or_camera_alone_does_not(env_id):
    env = gym.make(env_id)
    try:
        cfg = env.unwrapped.config
        for move_ee, move_camera, want in ((True, True, True), (True, False, False)):
            pol = make_scripted("oracle", obstacle=cfg.obstacle, task_version=cfg.task_version)
            pol.move_ee, pol.move_camera = move_ee, move_camera
            obs, info = env.reset(seed=3)
            pol.reset(info)
            for _t in range(cfg.max_steps if want else ACTOR_ALONE_ACTIONS):
                obs, _, term, trunc, info = env.step(pol(obs, info))
                if term or trunc:
                    break
            assert info["sim_failure"] is None
            assert bool(term) is want, (move_ee, move_camera, info["cube_pixels"])
    finally:
        env.close()


def test_probe_task_cli_rejects_bad_input(capsys):
    for argv, needle in ((["--episodes", "0"], "--episodes"), (["--seed", "-1"], "--seed"),
                         (["--env", "CubeBagClean-v9"], "invalid choice")):
        with pytest.raises(SystemExit) as exc:
            main(["probe-task", *argv])
        assert exc.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.slow
def test_probe_task_meets_t1_to_t5_on_three_scenes(tmp_path, capsys):
    out = tmp_path / "probe.json"
    assert main(["probe-task", "--env", "CubeBagClean-v2", "--episodes", "3",
                 "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["t1_max_cube_over_threshold"] <= 0.25
    assert s["t2_max_cube_over_threshold"] < 1.0 and s["t2_min_actions"] >= 8
    assert s["t3_median_best_over_threshold"] >= 1.3
    assert s["t4_min_camera_actions"] >= 15
    assert s["t5_camera_only_success"] == 0.0 and s["t5_actor_only_success"] == 0.0
    assert s["t5_oracle_success"] >= 0.9 and s["t5_random_success"] <= 0.05
    assert json.loads(out.read_text())["summary"] == s


def test_camera_sweep_flies_a_serpentine_through_the_grid():
    from davs.geometry import sphere
    from davs.probe import _CameraSweep

    grid = camera_grid(CubeBagConfig())
    sweep = _CameraSweep(grid, 7)
    wp = sweep.waypoints
    assert len(wp) == 84 and set(wp) == set(grid)
    assert wp[:7] == grid[:7] and wp[7:14] == grid[7:14][::-1]  # row 2 runs backwards
    # Following its own actions on the sphere (no env) it reaches every waypoint in turn.
    step = math.radians(2.0)
    pitch, yaw = math.radians(-35.0), math.radians(60.0)
    reached = []
    for _ in range(2000):
        a = sweep({}, {"camera_pitch_yaw": (pitch, yaw), "camera_max_step": step})
        if sweep._k >= len(wp):
            break
        reached.append(sweep._k)
        pitch, yaw = sphere.move_on_sphere(pitch, yaw, a[3] * step, a[4] * step,
                                           (math.radians(-89.999), math.radians(-1)),
                                           (math.radians(0), math.radians(180)))
        assert abs(a[0]) + abs(a[1]) + abs(a[2]) == 0.0  # the EE never moves
    assert sweep._k == len(wp)
    assert reached == sorted(reached)


def test_replay_plays_the_recording_then_holds_still():
    from davs.probe import _Replay

    rec = [np.full(5, k, dtype=np.float32) for k in (1, 2, 3)]
    r = _Replay(rec)
    r.reset({})
    out = [r({}, {}) for _ in range(5)]
    np.testing.assert_array_equal(np.array(out)[:, 0], [1, 2, 3, 0, 0])
    r.reset({})
    np.testing.assert_array_equal(r({}, {}), rec[0])


def test_stability_check_counts_steps_failures_and_stretch(tmp_path, capsys):
    from davs.probe import stability_check

    out = tmp_path / "stability.json"
    assert main(["probe-task", "--env", "CubeBagClean-v5", "--stability", "--episodes", "1",
                 "--seed", "2", "--actions", "4", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    st = json.loads(out.read_text())
    assert st == printed
    assert set(st["sim_failures"]) == {"fixed_camera_fixed_ee", "fixed_camera_random_ee",
                                       "random_camera_fixed_ee", "random_camera_random_ee"}
    assert st["steps"] == 16 and st["actions"] == 4 and st["sim_failures_total"] == 0
    # then the oracle once per scene, from fixed births (it opens v5's lid in ~25 actions)
    assert st["oracle_successes"] == 1
    assert 1.0 < st["max_handle_stretch_oracle"] <= st["max_stretch_oracle"] < 3.0
    assert 0.5 < st["max_handle_stretch_random"] <= st["max_stretch_random"] < 3.0
    with pytest.raises(ValueError, match="episodes"):
        stability_check("CubeBagClean-v2", episodes=0)
    with pytest.raises(ValueError, match="unknown env id"):
        stability_check("CubeBagClean-v9")


def test_handle_stretch_reads_only_the_edges_at_the_held_handle():
    env = gym.make("CubeBagClean-v4")
    try:
        env.reset(seed=0)
        sc = env.unwrapped.scene
        nodes = sc.bag_nodes_world()
        base_any, base_handle = sc.max_stretch(nodes), sc.handle_stretch(nodes)
        assert 0.5 < base_handle <= base_any < 1.5
        at_handle = sc._edges[sc._handle_edges]
        assert len(at_handle) == 15  # v3's lid tote: the edges at its held nodes
        handle = int(np.bincount(at_handle.ravel()).argmax())  # a node on several of them
        other = int(np.setdiff1d(np.arange(len(nodes)), at_handle.ravel())[0])
        far = nodes.copy()
        far[other] += [0.0, 0.0, 5.0]
        assert sc.max_stretch(far) > 5 and sc.handle_stretch(far) == base_handle
        pulled = nodes.copy()
        pulled[handle] += [0.0, 0.0, 5.0]
        assert sc.handle_stretch(pulled) > 5
    finally:
        env.close()


def test_probe_summary_has_the_issue_keys():
    from davs.probe import ProbeResult

    keys = {"t1_max_cube_over_threshold", "t2_max_cube_over_threshold",
            "t3_median_best_over_threshold", "t4_min_camera_actions", "t5_camera_only_success",
            "t5_actor_only_success", "t5_oracle_success", "t5_random_success",
            "t6_blind_replay_success", "t6_best_pose_spread_deg"}
    fields = {f for f in ProbeResult.__dataclass_fields__}
    assert keys <= fields


def test_focus_offset_moves_v0_and_nothing_else():
    a = gym.make("CubeBagClean-v1")
    b = gym.make("CubeBagClean-v1", focus_offset=(-0.3, 0.1, 0.0))
    try:
        _, ia = a.reset(seed=5)
        _, ib = b.reset(seed=5)
        # v1's default V0 is 0.35 towards the pinned handle (-x) from the bottom's centre.
        assert a.unwrapped.config.focus_offset == (-0.35, 0.0, 0.0)
        np.testing.assert_allclose(ib["focus_world"] - ia["focus_world"], [0.05, 0.1, 0.0],
                                   atol=1e-12)
        np.testing.assert_array_equal(ia["cube_world"], ib["cube_world"])
        np.testing.assert_allclose(np.linalg.norm(ib["camera_world"] - ib["focus_world"]), 3.0)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("env_id, holds", [("CubeBagClean-v1", True), ("CubeBagClean-v0", False)])
def test_v1_ee_holds_a_loaded_handle_under_zero_action_and_v0_drifts(env_id, holds):
    """v1's EE tracks a set-point (a real arm's position hold); v0's is a pure velocity
    controller, under which the lifted flap's load makes it sink."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(env_id)
    try:
        cfg = env.unwrapped.config
        assert cfg.ee_hold_position is holds
        _, info = env.reset(seed=0)
        sc = env.unwrapped.scene
        # Lift the handle (loaded by the bag) 0.6 above rest and let go.
        target = np.clip(info["ee_rest_world"] + [0.6, 0.0, 0.6], sc.ee_low, sc.ee_high)
        _, fail = _drive_ee(env, target, hold=0)
        assert fail is None
        before = sc.ee_world().copy()
        for _ in range(30):
            env.step(np.zeros(5, np.float32))
        drift = float(np.linalg.norm(sc.ee_world() - before))
        if holds:
            assert drift < 0.01
        else:
            assert drift > 0.05
    finally:
        env.close()


def test_hold_setpoint_follows_the_commanded_motion():
    """A held EE ends where the commands put it (no wind-up, no lag build-up): 20 actions at
    +x full speed move it 20 * ee_max_speed * 16 ms, within the set-point leash."""
    env = gym.make("CubeBagClean-v1")
    try:
        cfg = env.unwrapped.config
        env.reset(seed=1)
        sc = env.unwrapped.scene
        start = sc.ee_world().copy()
        a = np.zeros(5, np.float32)
        a[0] = 1.0
        for _ in range(20):
            env.step(a)
        for _ in range(10):
            env.step(np.zeros(5, np.float32))
        moved = sc.ee_world() - start
        dt = sc.params.time_step * sc.params.substeps
        assert moved[0] == pytest.approx(20 * cfg.ee_max_speed * dt, abs=0.05)
        assert abs(moved[1]) < 0.02 and abs(moved[2]) < 0.02
    finally:
        env.close()


def test_obstacle_offset_places_the_disc_and_is_checked():
    import pybullet as p

    assert CubeBagConfig.for_env("CubeBagObst-v1").obstacle_offset == (0.0, -0.35, 0.6)
    assert CubeBagConfig.for_env("CubeBagObst-v0").obstacle_offset == (0.0, 0.0, 0.6)
    for bad in ((0.0, 0.0, 0.0), (2.5, 0.0, 0.6), (0.0, 0.0), "up", (0.0, float("nan"), 1.0)):
        with pytest.raises(ValueError, match="obstacle_offset"):
            CubeBagConfig(obstacle_offset=bad)
    env = gym.make("CubeBagObst-v1", obstacle_offset=(0.2, -0.5, 0.9))
    try:
        env.reset(seed=0)
        sc = env.unwrapped.scene
        centre, _ = p.getBasePositionAndOrientation(sc.obstacle_id, physicsClientId=sc.client)
        rim_z = sc.params.bag_base_z + float(sc.mesh.vertices[sc.mesh.rim, 2].mean())
        np.testing.assert_allclose(centre, [0.2, -0.5, rim_z + 0.9], atol=1e-9)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_t6_the_oracles_actions_replayed_blind_fail_under_random_births(env_id):
    """T6 on 20 scenes: the oracle's actions of scene 0, replayed without looking on scenes
    with random camera and EE births, succeed in at most 30 % of them."""
    from davs.probe import _Replay, _run

    obstacle = env_spec(env_id).obstacle
    env = gym.make(env_id)
    try:
        actions: list = []
        assert _run(env, make_scripted("oracle", obstacle=obstacle, task_version=1), 0,
                    record=actions)["success"]
    finally:
        env.close()
    rand = gym.make(env_id, camera_birth="random", ee_birth="random")
    try:
        runs = [_run(rand, _Replay(actions), s) for s in range(20)]
    finally:
        rand.close()
    assert all(r["sim_failure"] is None for r in runs)
    assert np.mean([r["success"] for r in runs]) <= 0.3
