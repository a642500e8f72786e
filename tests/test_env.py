"""Behaviour of CubeBagClean-v0 / CubeBagObst-v0."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import davs  # noqa: F401 - registers the envs
from davs import perception
from davs.geometry import sphere


def make(env_id="CubeBagClean-v0", **kw):
    return gym.make(env_id, **kw).unwrapped


@pytest.mark.parametrize("env_id", ["CubeBagClean-v0", "CubeBagObst-v0"])
@pytest.mark.parametrize("camera_birth,ee_birth", [("fixed", "fixed"), ("random", "random")])
def test_check_env(env_id, camera_birth, ee_birth):
    env = gym.make(env_id, camera_birth=camera_birth, ee_birth=ee_birth)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_mixed_birth_modes():
    for cam, ee in (("fixed", "random"), ("random", "fixed")):
        env = make(camera_birth=cam, ee_birth=ee)
        check_env(env, skip_render_check=True)
        env.close()


def rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return out, rewards


def test_seeded_determinism():
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, size=(12, 5))
    env1, env2 = make(ee_birth="random"), make(ee_birth="random")
    o1, r1 = rollout(env1, 7, actions)
    o2, r2 = rollout(env2, 7, actions)
    assert r1 == r2
    for a, b in zip(o1, o2, strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    # a different seed gives a different scene
    o3, _ = rollout(env1, 8, actions[:1])
    assert not np.array_equal(o3[0]["image"], o1[0]["image"])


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
    # the episode goes on after a rejected action; out-of-range values are clipped
    obs, r, term, trunc, info = env.step(np.array([5.0, -5.0, 0, 0, 0]))
    assert info["t"] == 1 and np.all(np.isfinite(obs["ee"]))


def test_invalid_kwargs_list_allowed_values():
    with pytest.raises(ValueError, match=r"\['fixed', 'random'\]"):
        gym.make("CubeBagClean-v0", camera_birth="sometimes")
    with pytest.raises(ValueError, match="image_size"):
        gym.make("CubeBagClean-v0", image_size=16)
    with pytest.raises(ValueError, match="unknown options"):
        gym.make("CubeBagClean-v0", colour="red")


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


def test_fixed_camera_birth_hides_the_cube():
    env = make()
    for seed in range(4):
        _, info = env.reset(seed=seed)
        assert info["cube_pixels"] == 0
        np.testing.assert_allclose(np.degrees(info["camera_pitch_yaw"]), [-35.0, 60.0])


def test_random_camera_birth_is_not_already_solved():
    env = make(camera_birth="random")
    for seed in range(4):
        _, info = env.reset(seed=seed)
        assert not info["success"]


def test_unseen_shape_env_uses_held_out_shapes():
    env = make(shape="unseen")
    idx = set()
    for seed in range(5):
        _, info = env.reset(seed=seed)
        idx.add(info["shape"]["shape_index"])
    assert len(idx) >= 3 and -1 not in idx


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
    env = make()
    env.reset(seed=0)
    cam = env.camera
    cam.pitch_rad, cam.yaw_rad = math.radians(-70), math.radians(110)
    view, proj = cam.view_matrix(), cam.projection_matrix()
    n = 64
    depth, seg, _ = env.scene.render(view, proj, n, n, cam.near, cam.far)
    nodes = env.scene.bag_nodes_world()
    pix, d = perception.project_points(nodes, view, proj, n, n)
    r, c = np.rint(pix[:, 0]).astype(int), np.rint(pix[:, 1]).astype(int)
    ok = (r >= 0) & (r < n) & (c >= 0) & (c < n)
    on_bag = ok.copy()
    on_bag[ok] = seg[r[ok], c[ok]] == env.scene.bag_id
    diff = d[on_bag] - depth[r[on_bag], c[on_bag]]
    # Vertices whose pixel shows the bag: a large share has exactly that pixel's depth
    # (the others are hidden behind another fold of cloth). A mirrored or shifted
    # projection would give almost none.
    assert np.mean(np.abs(diff) < perception.VISIBILITY_TOLERANCE) > 0.4
    # The cube's centre projects onto cube pixels when the cube is seen.
    cube = env.scene.cube_world()[None]
    pc, dc = perception.project_points(cube, view, proj, n, n)
    rc, cc = np.rint(pc[0]).astype(int)
    if seg[rc, cc] == env.scene.cube_id:
        assert 0 < dc[0] - depth[rc, cc] < 0.3  # centre lies behind the visible face


def test_oracle_solves_a_fixed_episode():
    from davs.agents.scripted import OraclePolicy

    env = make()
    pol = OraclePolicy()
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
