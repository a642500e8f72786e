"""Behaviour of CubeBagClean-v5 / CubeBagObst-v5 (the newest task)."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import davs  # noqa: F401 - registers the envs
from davs import perception
from davs.geometry import sphere

_OPEN: list = []


def make(env_id="CubeBagClean-v5", **kw):
    env = gym.make(env_id, **kw).unwrapped
    _OPEN.append(env)
    return env


@pytest.fixture(autouse=True)
def _close_envs():
    """Close every world a test made (each holds a PyBullet client with a soft body)."""
    yield
    while _OPEN:
        _OPEN.pop().close()


# One fast case (the obstacle and random births); the others are slow (the default run's
# time budget: see README.md, Set-up).
@pytest.mark.parametrize("camera_birth,ee_birth,env_id", [
    pytest.param(*c.split("-", 2), id=c, marks=() if c == "random-random-CubeBagObst-v5"
                 else pytest.mark.slow)
    for c in ("fixed-fixed-CubeBagClean-v5", "random-random-CubeBagClean-v5",
              "fixed-fixed-CubeBagObst-v5", "random-random-CubeBagObst-v5")])
def test_check_env(env_id, camera_birth, ee_birth):
    env = gym.make(env_id, camera_birth=camera_birth, ee_birth=ee_birth)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_check_env_mixed_birth_modes():
    for cam, ee in (("fixed", "random"), ("random", "fixed")):
        env = make(camera_birth=cam, ee_birth=ee)
        check_env(env, skip_render_check=True)
        env.close()


def _wrappers(env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


@pytest.mark.parametrize("env_id", ["CubeBagClean-v5", "CubeBagObst-v5", "CubeBagClean-v3"])
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # v3
def test_the_spec_says_the_200_step_horizon_and_no_time_limit_wraps_the_env(env_id):
    env = gym.make(env_id, image_size=36)
    _OPEN.append(env.unwrapped)
    assert env.spec.max_episode_steps == 200 == env.unwrapped.spec.max_episode_steps
    assert env.spec.id == env_id
    # the env truncates itself: a TimeLimit would cut a longer max_steps at 200
    assert "TimeLimit" not in _wrappers(env)
    # gym.make(id, max_episode_steps=N) is still Gymnasium's TimeLimit, and its spec says N
    short = gym.make(env_id, image_size=36, max_episode_steps=20)
    _OPEN.append(short.unwrapped)
    assert short.spec.max_episode_steps == 20 and "TimeLimit" in _wrappers(short)
    # a class built directly has no spec, as Gymnasium has it
    direct = type(env.unwrapped)(image_size=36)
    _OPEN.append(direct)
    assert direct.spec is None


# One physics substep per action: the horizon is counted in actions, not in physics. The
# default (200) is slow (the default run's time budget: see README.md, Set-up): 50 and 300
# check the env's own truncation, and the spec test above that 200 is the default.
@pytest.mark.parametrize("max_steps", [50, pytest.param(200, marks=pytest.mark.slow), 300])
def test_max_steps_is_the_horizon_shorter_or_longer_than_200(max_steps):
    from davs.methods.wrappers import make_env

    kw = {"image_size": 36, "physics_substeps": 1}
    if max_steps != 200:
        kw["max_steps"] = max_steps
    # through the wrappers of a training run, the outermost spec says the horizon too
    env = make_env("CubeBagClean-v5", kw, method="davs")
    _OPEN.append(env.unwrapped)
    assert env.spec.max_episode_steps == max_steps
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    flags = [env.step(zero)[2:4] for _ in range(max_steps)]
    # the bag is never opened: no success, one truncation, at the last step only
    assert flags[:-1] == [(False, False)] * (max_steps - 1)
    assert flags[-1] == (False, True)
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(zero)


def rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards = []
    rest = [(False, False, info)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        rest.append((term, trunc, info))
        if term or trunc:
            break
    return out, rewards, rest


def _assert_same(a, b, path="info"):
    """Recursive equality of info values (arrays exactly, floats exactly)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), path
        for k in a:
            _assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, np.ndarray | list | tuple):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.mark.parametrize(
    "env_id,kw",
    [
        ("CubeBagClean-v5", {"ee_birth": "random"}),
        pytest.param("CubeBagClean-v5",
                     {"camera_birth": "random", "dynamics": "new", "shape": "unseen"},
                     id="CubeBagClean-v5-kw1", marks=pytest.mark.slow),
        ("CubeBagObst-v5", {}),
    ],
)
def test_seeded_determinism(env_id, kw):
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, size=(12, 5))
    env1, env2 = make(env_id, **kw), make(env_id, **kw)
    o1, r1, x1 = rollout(env1, 7, actions)
    o2, r2, x2 = rollout(env2, 7, actions)
    assert r1 == r2
    for a, b in zip(o1, o2, strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    for (t1, u1, i1), (t2, u2, i2) in zip(x1, x2, strict=True):
        assert (t1, u1) == (t2, u2)
        _assert_same(i1, i2)
    # a different seed gives a different scene
    o3, _, _ = rollout(env1, 8, actions[:1])
    assert not np.array_equal(o3[0]["image"], o1[0]["image"])


@pytest.mark.parametrize("kw", [{}, {"ee_birth": "random", "camera_birth": "random"}])
def test_same_seed_same_scene_with_a_cold_or_a_warm_settle_cache(kw):
    """The settled empty bag is cached per process; a cold and a warm cache, and any seed
    run before, give the same scene bit for bit."""
    from davs.envs import cube_bag

    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, size=(6, 5))
    cube_bag._SETTLED.clear()
    cold = rollout(make(**kw), 11, actions)  # fills the cache on its first reset
    assert len(cube_bag._SETTLED) == 1
    warm_env = make(**kw)
    warm_env.reset(seed=2)
    warm_env.step(rng.uniform(-1, 1, 5))
    warm = rollout(warm_env, 11, actions)
    for a, b in zip(cold[0], warm[0], strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    assert cold[1] == warm[1]
    for (t1, u1, i1), (t2, u2, i2) in zip(cold[2], warm[2], strict=True):
        assert (t1, u1) == (t2, u2)
        _assert_same(i1, i2)


@pytest.mark.parametrize("env_id,seed", [("CubeBagClean-v5", 0), ("CubeBagObst-v5", 3)])
def test_reset_leaves_the_cube_at_rest_in_the_bag(env_id, seed):
    env = make(env_id)
    _, info = env.reset(seed=seed)
    cube0 = info["cube_world"]
    nodes = info["soi_world"]
    # inside the bag: below the rim, within the rim's horizontal extent
    assert cube0[2] < nodes[:, 2].min()
    assert np.all(np.abs(cube0[:2]) < np.abs(nodes[:, :2]).max(axis=0) + 0.3)
    for _ in range(3):
        _, _, term, trunc, info = env.step(np.zeros(5))
        assert not (term or trunc)
    assert np.linalg.norm(info["cube_world"] - cube0) <= 0.005
    assert 0 < info["settle_steps"] <= 320


def test_a_scene_loaded_at_settled_nodes_stays_there():
    """``BagScene.load(cloth_nodes_world=...)``: the nodes start where given and at rest
    (without the step PyBullet needs before nodes are moved, the whole bag fell ~1 cm in
    three actions)."""
    from davs.envs import cube_bag

    env = make()
    env.reset(seed=0)
    sc = env._scene
    settled = next(iter(cube_bag._SETTLED.values()))
    sc.load(sc.mesh, sc.params, sc.ee_low, sc.ee_high, cloth_nodes_world=settled)
    np.testing.assert_array_equal(sc.bag_nodes_world(), settled)
    for _ in range(3):
        sc.step(np.zeros(3))
    moved = np.linalg.norm(sc.bag_nodes_world() - settled, axis=1)
    assert moved.mean() < 0.004


def test_reward_terms_sum_and_info_keys():
    env = make()
    obs, info = env.reset(seed=0)
    for key in ("soi_world", "camera_world", "focus_world", "sphere_radius",
                "camera_pitch_yaw", "pitch_limits", "yaw_limits", "camera_max_step",
                "ring_visible_mask", "ring_pixels", "cube_pixels", "ring_visible"):
        assert key in info
    n = len(info["soi_world"])
    assert info["ring_visible_mask"].shape == (n,) and info["ring_pixels"].shape == (n, 2)
    np.testing.assert_allclose(
        np.linalg.norm(info["camera_world"] - info["focus_world"]), info["sphere_radius"]
    )
    rng = np.random.default_rng(0)
    for _ in range(15):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 5))
        terms = info["reward_terms"]
        assert set(terms) == {"rigid", "ring", "final"}
        assert r == terms["rigid"] + terms["ring"] + terms["final"]
        assert obs["image"].dtype == np.uint8 and obs["image"].shape == (2, 64, 64)


def test_bad_actions_raise_and_lose_nothing():
    env = make()
    env.reset(seed=0)
    for bad in ([np.nan, 0, 0, 0, 0], [0, 0, np.inf, 0, 0]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    for bad in ({"a": 1}, {1, 2, 3, 4, 5}, [10**400, 0, 0, 0, 0], ["1", "0", "0", "0", "0"],
                np.array([0.5j, 0, 0, 1 + 1j, 0])):
        with pytest.raises(ValueError, match=r"action must be 5 real numbers \(ints or floats"):
            env.step(bad)
    # the episode goes on after a rejected action; out-of-range values are clipped
    obs, r, term, trunc, info = env.step(np.array([5.0, -5.0, 0, 0, 0]))
    assert info["t"] == 1 and np.all(np.isfinite(obs["ee"]))


@pytest.mark.parametrize("action,got", [
    ({"a": 1}, "got dict"),  # was TypeError
    ({1, 2, 3, 4, 5}, "got set"),  # was TypeError
    ([10**400, 0, 0, 0, 0], "got Python objects (e.g. ints too large for a float64)"),
    (np.array([0.5j, 0, 0, 1 + 1j, 0]), "got complex numbers"),  # the imaginary part dropped
    (["1", "0", "0", "0", "0"], "got strings"),  # parsed as numbers
    (np.zeros(5, dtype=object), "got Python objects"),
    ([True, False, True, False, True], "got booleans"),
    ([[1, 2], [3]], "got list: setting an array element with a sequence"),
    (None, "got NoneType"),
])
def test_check_action_refuses_what_is_not_real_numbers(action, got):
    from davs.envs.action import check_action

    with pytest.raises(ValueError) as info:
        check_action(action, 5)
    msg = str(info.value)
    assert msg.startswith("action must be 5 real numbers (ints or floats), ") and got in msg
    assert "\n" not in msg


def test_check_action_keeps_its_checks_and_its_numbers():
    from davs.envs.action import check_action

    with pytest.raises(ValueError, match=r"action must have shape \(5,\), got \(4,\)"):
        check_action(np.zeros(4), 5)
    with pytest.raises(ValueError, match="action must be finite"):
        check_action(np.array([np.inf, 0, 0, 0, 0], dtype=np.float16), 5)
    a = np.array([0.1, 2, -3, 0, 0], dtype=np.float32)
    out = check_action(a, 5)
    assert out.dtype == np.float64 and out.tolist() == [float(np.float32(0.1)), 1, -1, 0, 0]
    assert check_action(np.arange(5, dtype=np.uint8), 5).tolist() == [0, 1, 1, 1, 1]
    out[0] = 9
    assert a[0] == np.float32(0.1)  # a copy


def test_invalid_kwargs_list_allowed_values():
    with pytest.raises(ValueError, match=r"\['fixed', 'random'\]"):
        gym.make("CubeBagClean-v5", camera_birth="sometimes")
    with pytest.raises(ValueError, match="image_size"):
        gym.make("CubeBagClean-v5", image_size=16)
    with pytest.raises(ValueError, match="unknown options"):
        gym.make("CubeBagClean-v5", colour="red")


@pytest.mark.parametrize("kw,needle", [
    # reset hung in the renderer
    ({"fov_deg": 1e-7}, "fov_deg must be a number in [1, 170) deg, got 1e-07"),
    ({"fov_deg": 0.5}, "fov_deg must be a number in [1, 170) deg"),
    ({"fov_deg": 170}, "fov_deg must be a number in [1, 170) deg"),
    # reset raised from the view matrix (look_at, OverflowError)
    ({"sphere_radius": 1e300}, "sphere_radius must be a number in (0.1, 12) units (the "
                               "camera's distance from the focus V0"),
    ({"sphere_radius": 1e-300}, "sphere_radius must be a number in (0.1, 12) units"),
    ({"sphere_radius": 12.0}, "sphere_radius must be a number in (0.1, 12) units"),
    ({"sphere_radius": 10**400}, "sphere_radius must be a number in (0.1, 12)"),
    # reset failed three full scene builds
    ({"max_stretch": 1e-9}, "max_stretch must be a number > 1 (edge length over rest length"),
    ({"max_stretch": 1.0}, "max_stretch must be a number > 1"),
    # TypeError, or a string read character by character
    ({"camera_fixed_deg": 5}, "camera_fixed_deg must be a pair of finite numbers (pitch, yaw) "
                              "in deg, got 5"),
    ({"camera_fixed_deg": "ab"}, "camera_fixed_deg must be a pair of finite numbers"),
    ({"pitch_limits_deg": "12"}, "pitch_limits_deg must be a pair of finite numbers (low, "
                                 "high), got '12'"),
    ({"yaw_limits_deg": {45: 0, 135: 1}}, "yaw_limits_deg must be a pair of finite numbers"),
    ({"ee_box_low": 0.5}, "ee_box_low must be 3 finite numbers, got 0.5"),
    ({"focus_offset": [0, True, 0]}, "focus_offset must be 3 finite numbers"),
    # a bool taken as a number
    ({"max_steps": True}, "max_steps must be an int in [1, 2**53], got True"),
    ({"max_steps": 10**400}, "max_steps must be an int in [1, 2**53]"),
    ({"shaping_rigid": True}, "shaping_rigid must be a non-negative finite number, got True"),
    ({"max_step_seconds": True}, "max_step_seconds must be a positive finite number, got True"),
    ({"ee_max_speed": 10**400}, "ee_max_speed must be a positive finite number"),
])
def test_out_of_range_or_mistyped_kwargs_fail_at_make(kw, needle):
    """One ValueError line at gym.make, naming the key and its range, before any scene."""
    with pytest.raises(ValueError) as info:
        gym.make("CubeBagClean-v5", **kw)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_the_bounds_keep_what_worked():
    from davs.envs.config import CubeBagConfig

    cfg = CubeBagConfig(fov_deg=1, sphere_radius=11.9, max_stretch=1.0001,
                        camera_fixed_deg=[-35, 60], max_steps=2**53)
    assert cfg.camera_fixed_deg == (-35.0, 60.0) and cfg.sphere_radius == 11.9
    assert CubeBagConfig(fov_deg=169.9, sphere_radius=0.11).fov_deg == 169.9


def test_blowup_guard_ends_episode_cleanly():
    env = make()
    env.reset(seed=0)
    default = env.config
    # from now on any stretch of the cloth counts as a blow-up
    env.config = default.replace(max_stretch=1.0001)
    obs, r, term, trunc, info = env.step(np.array([0, 1, 1, 0, 0], dtype=np.float32))
    assert trunc and not term and r == 0.0
    assert "stretch" in info["sim_failure"]
    assert all(np.all(np.isfinite(v)) for v in obs.values())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(5))
    # the next reset recovers
    env.config = default
    obs, info = env.reset(seed=1)
    assert all(np.all(np.isfinite(v)) for v in obs.values())


def test_cube_escape_and_runaway_step_end_the_episode():
    env = make()
    env.reset(seed=0)
    pose = env.camera.pitch_rad, env.camera.yaw_rad
    real = env.scene.cube_world
    env.scene.cube_world = lambda: real() + np.array([0.0, 0.0, 50.0])  # flung out of the bag
    obs, r, term, trunc, info = env.step(np.array([0, 0, 0, 1, 0], dtype=np.float32))
    assert trunc and "cube left the bag" in info["sim_failure"]
    # info describes the observation it comes with: the camera pose before the failed step
    assert (env.camera.pitch_rad, env.camera.yaw_rad) == pose
    np.testing.assert_allclose(info["camera_pitch_yaw"], pose)
    assert np.all(np.isfinite(info["cube_world"])) and info["cube_world"][2] < 10
    env.scene.cube_world = real
    env.reset(seed=0)
    env.config = env.config.replace(max_step_seconds=1e-9)
    _, _, _, trunc, info = env.step(np.zeros(5, dtype=np.float32))
    assert trunc and "runaway" in info["sim_failure"]


def test_runaway_check_counts_cpu_time_not_wall_time(monkeypatch):
    """A step that waits (a loaded machine) is not a runaway; one that computes as long is."""
    import time

    import davs.sim.scene as scene_mod

    env = make()
    env.reset(seed=0)
    env.config = env.config.replace(max_step_seconds=0.2)
    real = scene_mod.p.stepSimulation

    def waiting(*a, **k):  # 8 substeps x 40 ms = 0.32 s of wall time, almost no CPU
        time.sleep(0.04)
        return real(*a, **k)

    monkeypatch.setattr(scene_mod.p, "stepSimulation", waiting)
    _, _, _, trunc, info = env.step(np.zeros(5, dtype=np.float32))
    assert not trunc and info["sim_failure"] is None

    def computing(*a, **k):  # 8 x 40 ms of CPU
        t = time.process_time()
        while time.process_time() - t < 0.04:
            pass
        return real(*a, **k)

    monkeypatch.setattr(scene_mod.p, "stepSimulation", computing)
    _, _, _, trunc, info = env.step(np.zeros(5, dtype=np.float32))
    assert trunc and "runaway" in info["sim_failure"] and "CPU" in info["sim_failure"]
    env.close()


def test_external_obj_mesh_in_any_pose(tmp_path):
    from davs.sim.bag_mesh import generate_bag, write_obj

    m = generate_bag()
    v = m.vertices.copy()
    # turned by 90 deg and moved away from the origin: the loader puts it back
    m.vertices[:] = np.stack([-v[:, 1], v[:, 0], v[:, 2]], axis=1) + [3.0, -2.0, 5.0]
    path = tmp_path / "tote.obj"
    write_obj(m, path)
    env = make(bag_mesh=str(path))
    obs, info = env.reset(seed=0)
    assert info["shape"] == {"bag_mesh": str(path)}
    assert len(info["soi_world"]) >= 0.6 * len(m.rim)
    for _ in range(5):
        obs, _, _, trunc, info = env.step(np.array([1, 0, -0.4, 1, 0], dtype=np.float32))
        assert info["sim_failure"] is None
    with pytest.raises(ValueError, match="no boundary loop"):
        tet = tmp_path / "tet.obj"
        tet.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n")
        gym.make("CubeBagClean-v5", bag_mesh=str(tet))


@pytest.mark.parametrize("env_id", ["CubeBagClean-v5", "CubeBagObst-v5"])
def test_fixed_camera_birth_hides_the_cube(env_id):
    env = make(env_id)
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert info["cube_pixels"] == 0
        np.testing.assert_allclose(np.degrees(info["camera_pitch_yaw"]), [-35.0, 60.0])


def test_random_camera_birth_is_not_already_solved():
    env = make(camera_birth="random")
    for seed in range(4):
        _, info = env.reset(seed=seed)
        assert not info["success"]


def test_unseen_shape_env_uses_held_out_shapes():
    # Three resets, each of a new shape (an uncached empty-bag settle each): scenes 1-3 draw
    # three different held-out shapes (scenes 0-4 drew four; 0 and 2 the same one).
    env = make(shape="unseen")
    idx = set()
    for seed in range(1, 4):
        _, info = env.reset(seed=seed)
        idx.add(info["shape"]["shape_index"])
    assert len(idx) == 3 and idx <= set(range(len(env._unseen)))


def _elevations(info):
    n = sphere.to_unit(info["soi_world"], info["focus_world"])
    pitch, _ = sphere.pitch_yaw_from_unit(n)
    return pitch


@pytest.mark.parametrize(
    "direction", [(1, 1, 1), (-1, 1, -1), (1, -1, -1), (0, 1, 1), (-1, -1, 1)]
)
def test_projected_rim_stays_in_pitch_band(direction):
    """Drive the EE to a corner of its box; the rim seen from V0 stays above pitch -30."""
    env = make()
    _, info = env.reset(seed=0)
    hi = math.radians(env.config.pitch_limits_deg[1])
    assert np.all(_elevations(info) < hi)
    a = np.array([*direction, 0, 0], dtype=np.float32)
    for _ in range(45):
        _, _, term, trunc, info = env.step(a)
        assert info["sim_failure"] is None
        assert np.all(_elevations(info) < hi), np.degrees(_elevations(info)).max()
        if term or trunc:
            break


def test_perception_projection_agrees_with_renderer():
    from davs.methods.scripted import make_scripted
    from davs.probe import _open_with_oracle

    env = make()
    # open the bag (the oracle's EE, camera still) so that the cube is in view from above
    assert _open_with_oracle(env, make_scripted("oracle", task_version=3), 0) is None
    cam = env.camera
    n = 64
    cam.pitch_rad, cam.yaw_rad = math.radians(-60), math.radians(70)
    view, proj = cam.view_matrix(), cam.projection_matrix()
    depth, seg, _ = env.scene.render(view, proj, n, n, cam.near, cam.far)
    nodes = env.scene.bag_nodes_world()
    pix, d = perception.project_points(nodes, view, proj, n, n)
    r, c = np.rint(pix[:, 0]).astype(int), np.rint(pix[:, 1]).astype(int)
    ok = (r >= 0) & (r < n) & (c >= 0) & (c < n)
    on_bag = ok.copy()
    on_bag[ok] = seg[r[ok], c[ok]] == env.scene.bag_id
    assert on_bag.sum() > 100
    tol = perception.VISIBILITY_TOLERANCE
    # Vertices whose pixel shows the bag: a large share has exactly that pixel's depth
    # (the others are hidden behind another fold of cloth); flipped or shifted pixel
    # coordinates agree far less often.
    agree = np.mean(np.abs(d[on_bag] - depth[r[on_bag], c[on_bag]]) < tol)
    assert agree > 0.35
    # (A 5-pixel shift: the flap is a smooth surface, on which 3 pixels change depth little.)
    shifted = ((np.clip(r + 5, 0, n - 1), c), (r, np.clip(c + 5, 0, n - 1)))
    for rr, cc in ((n - 1 - r, c), (r, n - 1 - c), *shifted):
        assert agree > 2.5 * np.mean(np.abs(d[on_bag] - depth[rr[on_bag], cc[on_bag]]) < tol)
    # From above the opened bag, the cube is in full view.
    cam.pitch_rad, cam.yaw_rad = math.radians(-84), math.radians(90)
    view, proj = cam.view_matrix(), cam.projection_matrix()
    depth, seg, _ = env.scene.render(view, proj, n, n, cam.near, cam.far)
    # The cube's centre projects onto a cube pixel, whose depth is that of the cube's top
    # face: a little in front of the centre.
    assert perception.count_pixels(seg, env.scene.cube_id) > 30
    cube = env.scene.cube_world()[None]
    pc, dc = perception.project_points(cube, view, proj, n, n)
    rc, cc = np.rint(pc[0]).astype(int)
    assert 0 <= rc < n and 0 <= cc < n
    assert seg[rc, cc] == env.scene.cube_id
    assert 0 < dc[0] - depth[rc, cc] < 0.3


def test_oracle_solves_a_fixed_episode():
    from davs.methods.scripted import make_scripted

    env = make()
    pol = make_scripted("oracle")
    obs, info = env.reset(seed=0)
    pol.reset(info)
    total = 0.0
    for _ in range(200):
        obs, r, term, trunc, info = env.step(pol(obs, info))
        total += r
        if term or trunc:
            break
    assert term and info["success"]
    assert total == pytest.approx(100 * (200 - info["t"]), abs=25)


def test_spaces_are_one_definition_with_the_documented_layout():
    from davs.envs.spaces import action_space, observation_space

    obs = observation_space(48)
    assert set(obs.spaces) == {"image", "ee", "camera"}
    assert (obs["image"].shape, obs["image"].dtype) == ((2, 48, 48), np.uint8)
    assert obs["ee"].shape == (3,) and obs["camera"].shape == (2,)
    assert float(obs["ee"].low.min()) == -1.0 and float(obs["camera"].high.max()) == 1.0
    act = action_space()
    assert act.shape == (5,) and act.dtype == np.float32
    env = gym.make("CubeBagClean-v5", image_size=48)
    try:
        assert env.observation_space == obs and env.action_space == act
    finally:
        env.close()


def test_a_blown_up_empty_bag_is_not_cached(monkeypatch):
    from davs.envs import cube_bag

    cube_bag._SETTLED.clear()
    env = make()
    real = cube_bag.CubeBagEnv._relax

    def blown_up(self, ee_target, max_steps):
        if self._scene.cube_id < 0:  # the empty bag's settling (not run: 3 attempts of it)
            return self._scene.bag_nodes_world() * 3.0, max_steps  # every edge stretched 3x
        return real(self, ee_target, max_steps)

    monkeypatch.setattr(cube_bag.CubeBagEnv, "_relax", blown_up)
    with pytest.raises(RuntimeError, match="could not build a valid scene: cloth edge stretch"):
        env.reset(seed=0)
    assert cube_bag._SETTLED == {}
    monkeypatch.setattr(cube_bag.CubeBagEnv, "_relax", real)
    env.reset(seed=0)
    assert len(cube_bag._SETTLED) == 1
