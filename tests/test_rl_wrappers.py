"""Tests of the method wrappers: DAVS action mapping, visual servoing, static camera."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from davs.env_specs import ENV_IDS
from davs.experiments.config import PPOConfig, TrainConfig, check_method, check_omega
from davs.geometry import sphere
from davs.methods.servo import ServoLaw
from davs.methods.wrappers import DavsActionWrapper, make_env

SMALL = {"image_size": 36}


def _unit_cam(info):
    return sphere.unit_from_pitch_yaw(*info["camera_pitch_yaw"])


def _unit(p, info):
    return sphere.to_unit(np.asarray(p), info["focus_world"])


def _dist(a, b) -> float:
    return float(sphere.distance(a, b))


@pytest.fixture(scope="module")
def davs_env0():
    env = make_env("CubeBagClean-v1", SMALL, "davs", omega=0.0)
    yield env
    env.close()


def _davs_wrapper(env) -> DavsActionWrapper:
    e = env
    while not isinstance(e, DavsActionWrapper):
        e = e.env
    return e


def test_spaces_and_obs(davs_env0):
    env = davs_env0
    assert env.action_space.shape == (5,)
    assert env.observation_space["davs"].shape == (9,)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    f = obs["davs"]
    assert np.all(np.isfinite(f)) and f[2] == 0.0
    for k in (3, 5, 7):  # unit directions in the (up, side) frame
        assert math.hypot(f[k], f[k + 1]) == pytest.approx(1.0, abs=1e-5)
    assert info["davs_fallback"] == 0


def test_omega0_moves_along_geodesic_to_centroid(davs_env0):
    """omega = 0: every u_direction gives v0; the distance to O0 drops by the step exactly and
    the camera lands where the exp map says."""
    env = davs_env0
    w = _davs_wrapper(env)
    _, info = env.reset(seed=0)
    max_step = info["camera_max_step"]
    for u_dir, u_step in ((0.7, 1.0), (-1.0, 0.0), (0.0, -0.5)):
        d = w.davs
        o0 = _unit(d.centroid, info)
        c0 = _unit_cam(info)
        before = _dist(c0, o0)
        step = (u_step + 1) / 2 * max_step
        assert before > step  # far from the centroid: no overshoot
        direction = d.direction(u_dir, 0.0)
        expected = sphere.exp(c0, step * direction)
        _, _, _, _, info = env.step(np.array([0, 0, 0, u_dir, u_step], dtype=np.float32))
        c1 = _unit_cam(info)
        assert _dist(c1, expected) < 1e-6
        assert before - _dist(c1, o0) == pytest.approx(step, abs=1e-6)
        a_up, a_side = info["camera_action_env"]
        assert math.hypot(a_up, a_side) == pytest.approx((u_step + 1) / 2, abs=1e-9)


def test_omega1_direction_stays_in_sector_and_on_hemisphere():
    env = make_env("CubeBagClean-v1", SMALL, "davs", omega=1.0)
    w = _davs_wrapper(env)
    rng = np.random.default_rng(0)
    try:
        _, info = env.reset(seed=3)
        plim, ylim = info["pitch_limits"], info["yaw_limits"]
        for _ in range(25):
            d = w.davs
            assert d is not None
            u = float(rng.uniform(-1, 1))
            direction = d.direction(u, 1.0)
            # inside the sector spanned by v1 and v2 (theta1 + theta2 < pi): a non-negative
            # combination of their directions
            e1 = d.v1 / np.linalg.norm(d.v1)
            e2 = d.v2 / np.linalg.norm(d.v2)
            coef, *_ = np.linalg.lstsq(np.stack([e1, e2], axis=1), direction, rcond=None)
            assert np.all(coef >= -1e-9), coef
            assert np.allclose(np.stack([e1, e2], axis=1) @ coef, direction, atol=1e-9)
            a = np.concatenate([rng.uniform(-1, 1, 3), [u, rng.uniform(-1, 1)]])
            _, _, term, trunc, info = env.step(a.astype(np.float32))
            pitch, yaw = info["camera_pitch_yaw"]
            assert plim[0] - 1e-9 <= pitch <= plim[1] + 1e-9
            assert ylim[0] - 1e-9 <= yaw <= ylim[1] + 1e-9
            assert info["camera_world"][2] >= info["focus_world"][2]
            if term or trunc:
                break
    finally:
        env.close()


def test_fallback_on_degenerate_ring(davs_env0):
    env = davs_env0
    w = _davs_wrapper(env)
    _, info = env.reset(seed=0)
    bad = dict(info)
    bad["soi_world"] = np.repeat(info["soi_world"][:1], len(info["soi_world"]), axis=0)
    w._build(bad)  # what step() does with the new info
    assert w.davs is None and w._fallback_reason
    f = w.davs_features()
    assert np.all(np.isfinite(f)) and f[0] == 0 and f[1] == 0
    a_up, a_side = w.camera_action(0.3, 1.0)
    assert math.isfinite(a_up) and math.hypot(a_up, a_side) == pytest.approx(1.0)
    # the fallback moves towards the SOI's mean direction
    t = w._mean_direction(bad)
    target = _unit(bad["soi_world"][0], bad)
    assert float(t @ sphere.log(_unit_cam(bad), target)) > 0
    # camera at the target: no move, no NaN
    bad2 = dict(bad)
    bad2["camera_world"] = bad["focus_world"] + bad["sphere_radius"] * target
    w._build(bad2)
    assert w.camera_action(0.0, 1.0) == (0.0, 0.0)
    assert np.all(np.isfinite(w.davs_features()))
    # a real step after a fallback still works and reports the count
    w._build(bad)
    _, _, _, _, info = env.step(np.zeros(5, dtype=np.float32))
    assert info["davs_fallback"] >= 2 and np.isfinite(info["davs_ms"])


# ---------------------------------------------------------------- no SOI perceived
V0 = np.zeros(3)
R = 3.0
STEP = math.radians(5.0)


def _ring(cx: float, cy: float, z: float, r: float, n: int = 36) -> np.ndarray:
    """``(n, 3)`` a horizontal ring about ``(cx, cy, z)`` (world frame, units)."""
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + 0.5 * r * np.sin(a), np.full(n, z)], axis=1)


#: three SOIs far enough apart that their DAVSs' directions differ by degrees
PRIOR = _ring(0.6, 0.0, 1.3, 0.4)
SOI_1 = _ring(-0.5, 0.4, 1.0, 0.5)
SOI_2 = _ring(0.2, -0.6, 1.2, 0.3)
NONE = np.zeros((0, 3))


class _ScriptedSoiEnv(gym.Env):
    """A bag env stand-in: the camera on S²(3) about V0 = 0 moves as the sim's does; step
    ``t``'s ``soi_world`` is ``sois[t]`` (an empty one: no SOI perceived), and every info has
    ``soi_prior_world = prior`` unless it is None."""

    def __init__(self, sois: list[np.ndarray], prior: np.ndarray | None) -> None:
        self.sois, self.prior = sois, prior
        self.observation_space = spaces.Dict(
            {"camera": spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)})
        self.action_space = spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
        self.plim = (math.radians(-89), math.radians(-30))
        self.ylim = (math.radians(45), math.radians(135))

    def _info(self) -> dict:
        info = {"soi_world": self.sois[self.t].copy(),
                "camera_world": sphere.camera_position(V0, R, self.pitch, self.yaw),
                "focus_world": V0.copy(), "sphere_radius": R,
                "camera_pitch_yaw": np.array([self.pitch, self.yaw]),
                "pitch_limits": np.array(self.plim), "yaw_limits": np.array(self.ylim),
                "camera_max_step": STEP}
        if self.prior is not None:
            info["soi_prior_world"] = self.prior.copy()
        return info

    def reset(self, *, seed=None, options=None):
        self.t, self.pitch, self.yaw = 0, math.radians(-35.0), math.radians(60.0)
        return {"camera": np.zeros(2, np.float32)}, self._info()

    def step(self, action):
        self.t += 1
        self.pitch, self.yaw = sphere.move_on_sphere(
            self.pitch, self.yaw, float(action[3]) * STEP, float(action[4]) * STEP, self.plim,
            self.ylim)
        return {"camera": np.zeros(2, np.float32)}, 0.0, False, False, self._info()


def _features(d, info) -> np.ndarray:
    """The (9,) DAVS observation of ``d`` at ``info``'s camera (the wrapper's layout)."""
    from davs.methods.wrappers import _unit_up_side

    p, y = info["camera_pitch_yaw"]
    return np.array([d.theta1 / math.pi, d.theta2 / math.pi, 1.0, *_unit_up_side(d.forward, p, y),
                     *_unit_up_side(d.v1, p, y), *_unit_up_side(d.v2, p, y)], dtype=np.float32)


def _angle_deg(a, b) -> float:
    return math.degrees(float(sphere.angle_between(np.asarray(a), np.asarray(b))))


def test_without_a_perceived_soi_the_davs_comes_from_the_prior_then_the_held_soi():
    """Step 0 has no SOI (the lid at birth): the DAVS is the prior's; steps 1-2 perceive
    SOI_1 then SOI_2; step 3 has none again: the DAVS is SOI_2's (the last perceived),
    rebuilt at the camera's new pose - not the prior's (held before prior), not SOI_1's
    (the last one), not step 2's DAVS object (its directions are at the old pose)."""
    from davs.geometry.davs import build_davs

    w = DavsActionWrapper(_ScriptedSoiEnv([NONE, SOI_1, SOI_2, NONE], PRIOR), omega=1.0)
    act = np.array([0, 0, 0, 0.4, 1.0], dtype=np.float32)  # a full 5-degree step
    obs, info = w.reset()
    assert info["davs_soi_source"] == "prior" and w.soi_source == "prior"
    assert (info["davs_prior"], info["davs_held"], info["davs_fallback"]) == (1, 0, 0)
    want = build_davs(PRIOR, info["camera_world"], V0, R)
    np.testing.assert_allclose(obs["davs"], _features(want, info), atol=1e-6)
    # The camera moves at step 0, along the prior DAVS's direction.
    a_up, a_side = w.camera_action(0.4, 1.0)
    np.testing.assert_allclose((a_up, a_side), _unit_up_side_of(want.direction(0.4, 1.0), info),
                               atol=1e-9)
    assert math.hypot(a_up, a_side) == pytest.approx(1.0)
    infos, davss = [info], [w.davs]
    for _ in range(3):
        obs, _, _, _, info = w.step(act)
        infos.append(info)
        davss.append(w.davs)
    assert [i["davs_soi_source"] for i in infos] == ["prior", "perceived", "perceived", "held"]
    assert np.linalg.norm(infos[3]["camera_world"] - infos[2]["camera_world"]) > 0.2  # moved
    held = build_davs(SOI_2, info["camera_world"], V0, R)
    np.testing.assert_allclose(obs["davs"], _features(held, info), atol=1e-6)
    np.testing.assert_allclose(w.davs.forward, held.forward, atol=1e-12)
    # Distinct from what each other choice would give, by degrees:
    for other in (build_davs(PRIOR, info["camera_world"], V0, R),
                  build_davs(SOI_1, info["camera_world"], V0, R)):
        assert _angle_deg(other.forward, held.forward) > 3.0
    # step 2's Davs object read at the new pose: tangents at the old P0
    old = davss[2]
    assert np.abs(_features(old, info) - obs["davs"]).max() > 0.02
    assert (info["davs_prior"], info["davs_held"], info["davs_fallback"]) == (1, 1, 0)
    assert info["davs_fallback_reason"] is None
    # A reset clears the held SOI and the counts: no prior now, so nothing to build from.
    w2 = DavsActionWrapper(_ScriptedSoiEnv([SOI_1, NONE], None))
    w2.reset()
    _, _, _, _, info = w2.step(act)
    assert info["davs_soi_source"] == "held"
    w2.env.sois = [NONE, NONE]
    obs, info = w2.reset()
    assert info["davs_soi_source"] == "none" and w2.davs is None
    assert (info["davs_held"], info["davs_prior"], info["davs_fallback"]) == (0, 0, 1)
    assert "no SOI perceived (0 points)" in info["davs_fallback_reason"]
    assert w2.camera_action(0.4, 1.0) == (0.0, 0.0)  # today's behaviour: no move
    assert np.all(obs["davs"][3:] == 0)


def _unit_up_side_of(direction, info):
    from davs.methods.wrappers import _unit_up_side

    return _unit_up_side(direction, *info["camera_pitch_yaw"])


def test_a_degenerate_ring_is_not_held_and_one_or_two_points_count_as_none_perceived():
    from davs.geometry.davs import build_davs

    flat = np.repeat(SOI_2[:1], 36, axis=0)  # enough points, no ring: today's fallback
    w = DavsActionWrapper(_ScriptedSoiEnv([SOI_1, flat, SOI_2[:2], NONE], PRIOR))
    _, info = w.reset()
    act = np.array([0, 0, 0, 0.0, 1.0], dtype=np.float32)
    _, _, _, _, info = w.step(act)
    assert info["davs_soi_source"] == "perceived" and w.davs is None  # mean direction
    assert info["davs_fallback"] == 1
    for _ in range(2):  # 2 points, then none: SOI_1 held, rebuilt where the camera is
        _, _, _, _, info = w.step(act)
        assert info["davs_soi_source"] == "held"
        want = build_davs(SOI_1, info["camera_world"], V0, R)
        np.testing.assert_allclose(w.davs.forward, want.forward, atol=1e-12)
    assert (info["davs_held"], info["davs_prior"], info["davs_fallback"]) == (2, 0, 1)


def test_in_sim_the_privileged_soi_is_always_perceived():
    """The sim's SOI is the 36 rim vertices at every step: the no-SOI rule never fires, so
    training observations and actions are what they were."""
    env = make_env("CubeBagClean-v5", SMALL, "davs", omega=1.0)
    rng = np.random.default_rng(0)
    try:
        _, info = env.reset(seed=0)
        infos = [info]
        for _ in range(6):
            _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
            infos.append(info)
            if term or trunc:
                break
        assert all(len(i["soi_world"]) == 36 for i in infos)
        assert {i["davs_soi_source"] for i in infos} == {"perceived"}
        assert infos[-1]["davs_held"] == infos[-1]["davs_prior"] == 0
        assert "soi_prior_world" not in infos[-1]  # the sim env has none
    finally:
        env.close()


def test_bad_actions_raise(davs_env0):
    env = davs_env0
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.array([0, 0, 0, np.nan, 0]))
    with pytest.raises(ValueError):
        env.step(np.zeros(3))


def test_static_camera_does_not_move():
    env = make_env("CubeBagClean-v1", SMALL, "static")
    try:
        assert env.action_space.shape == (3,)
        _, info = env.reset(seed=0)
        p0 = info["camera_pitch_yaw"].copy()
        for _ in range(3):
            _, _, _, _, info = env.step(np.array([0.5, 0.5, 0.0], dtype=np.float32))
        assert np.allclose(info["camera_pitch_yaw"], p0)
    finally:
        env.close()


class _ActionLog(gym.Env):
    """A (5,)-action env that records the actions it is given."""

    observation_space = spaces.Box(-1, 1, (1,))
    action_space = spaces.Box(-1, 1, (5,))

    def __init__(self):
        self.actions = []

    def reset(self, *, seed=None, options=None):
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.actions.append(np.asarray(action).copy())
        return np.zeros(1, np.float32), 0.0, False, False, {}


def test_static_wrapper_hands_the_ee_axes_on_in_order_with_the_camera_at_zero():
    from davs.methods.wrappers import StaticCameraWrapper

    log = _ActionLog()
    env = StaticCameraWrapper(log)
    env.reset()
    env.step(np.array([0.25, -0.5, 0.75], dtype=np.float32))
    env.step(np.array([3.0, 0.0, -1.0]))  # clipped to [-1, 1], as the env would
    np.testing.assert_array_equal(log.actions[0], [0.25, -0.5, 0.75, 0.0, 0.0])
    np.testing.assert_array_equal(log.actions[1], [1.0, 0.0, -1.0, 0.0, 0.0])


def test_servo_signs_and_sweep():
    law = ServoLaw()
    s = 64
    base = {"camera_pitch_yaw": np.radians([-40.0, 90.0]), "yaw_limits": np.radians([45, 135]),
            "pitch_limits": np.radians([-89, -30])}
    # ring above the image centre (small rows) -> move up; right of it -> move to +side
    info = {**base, "ring_pixels": np.array([[5.0, 31.5], [8.0, 31.5]]),
            "ring_visible_mask": np.array([True, True])}
    a_up, a_side = law(info, s)
    assert a_up > 0.5 and abs(a_side) < 1e-9
    law.reset()
    info = {**base, "ring_pixels": np.array([[31.5, 60.0]]), "ring_visible_mask": np.array([1],
                                                                                        bool)}
    a_up, a_side = law(info, s)
    assert a_side > 0.5 and abs(a_up) < 1e-9
    # nothing visible: sweep upwards and sideways, turning at the yaw limit
    law.reset()
    none = {**base, "ring_pixels": -np.ones((2, 2)), "ring_visible_mask": np.zeros(2, bool)}
    a_up, a_side = law(none, s)
    assert a_up > 0 and a_side > 0 and math.hypot(a_up, a_side) <= 1 + 1e-9
    at_limit = {**none, "camera_pitch_yaw": np.radians([-40.0, 135.0])}
    assert law(at_limit, s)[1] < 0


def test_servo_increases_ring_visibility_from_side_view():
    env = make_env("CubeBagClean-v1", {"camera_fixed_deg": (-30.0, 45.0)}, "vs")
    try:
        assert env.action_space.shape == (3,)
        _, info = env.reset(seed=1)
        n0 = info["ring_visible"]
        counts = []
        for _ in range(20):
            _, _, term, trunc, info = env.step(np.zeros(3, dtype=np.float32))
            counts.append(info["ring_visible"])
            if term or trunc:
                break
        assert np.mean(counts[-5:]) > n0
        assert info["camera_pitch_yaw"][0] < np.radians(-60)  # it climbed
    finally:
        env.close()


def test_config_validation():
    with pytest.raises(ValueError, match="omega"):
        check_omega(1.5)
    with pytest.raises(ValueError, match=r"\['ppo', 'davs', 'vs', 'static'\]"):
        check_method("sac")
    with pytest.raises(ValueError, match="omega"):
        TrainConfig(method="davs", omega=-0.1)
    assert TrainConfig(method="ppo", omega=0.5).omega is None
    with pytest.raises(ValueError, match="n_steps"):
        PPOConfig(n_steps=0)
    cfg = TrainConfig(env_id=ENV_IDS[1], method="davs", omega=0.5)  # the newest obstacle env
    assert cfg.env.obstacle and "obstacle" not in cfg.env_kwargs
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({**cfg.to_dict(), "bogus": 1})


@pytest.mark.parametrize("bad,needle", [
    # a string iterated as the layers: "64" was net_arch (6, 4)
    ({"net_arch": "64"}, "net_arch must be a list of ints in [1, 65_536] (the hidden layers' "
                         "widths), got '64'"),
    ({"net_arch": [float("inf")]}, "net_arch must be a list of ints"),  # was OverflowError
    ({"net_arch": [10**40]}, "net_arch must be a list of ints"),
    ({"net_arch": [64.5]}, "net_arch must be a list of ints"),  # was silently 64
    ({"net_arch": [True]}, "net_arch must be a list of ints"),
    ({"features_dim": 10**12}, "features_dim must be an int in [1, 65_536]"),
    ({"norm_obs": "yes"}, "norm_obs must be true or false, got 'yes'"),
    ({"norm_reward": 0}, "norm_reward must be true or false, got 0"),
    ({"log_std_init": float("nan")}, "log_std_init must be a number in [-40, 40]"),
    ({"log_std_init": 1e300}, "log_std_init must be a number in [-40, 40]"),
    ({"log_std_init": True}, "log_std_init must be a number"),
    ({"learning_rate": True}, "learning_rate must be a positive finite number, got True"),
    ({"learning_rate": 10**400}, "learning_rate must be a positive finite number"),
    ({"gamma": True}, "gamma must be in (0, 1], got True"),
    ({"ent_coef": float("nan")}, "ent_coef must be a non-negative finite number"),
])
def test_ppo_config_refuses_mistyped_values_naming_the_field(bad, needle):
    with pytest.raises(ValueError) as info:
        PPOConfig(**bad)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_ppo_config_keeps_what_it_accepted():
    assert PPOConfig(net_arch=[32, 16]).net_arch == (32, 16)
    assert PPOConfig(net_arch=[]).net_arch == ()  # linear heads
    assert PPOConfig(log_std_init=-1).log_std_init == -1
    assert PPOConfig.from_dict(PPOConfig().to_dict()) == PPOConfig()
    with pytest.raises(ValueError, match="checkpoint_minutes must be positive, got True"):
        TrainConfig(checkpoint_minutes=True)
