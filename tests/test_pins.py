"""Tests that pin what the agents rely on: observation layouts and the returns.

A review planted three bugs that the suite let pass: pitch and yaw swapped in
``obs["camera"]``, v1 and v2 swapped in ``obs["davs"]``, and an off-by-one in the discounted
return. Each test below fails on one of them.
"""

from __future__ import annotations

import importlib.util
import math
import tomllib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import davs  # noqa: F401
from davs.envs.config import CubeBagConfig
from davs.experiments.evaluate import Agent, run_episode
from davs.geometry import sphere
from davs.methods.wrappers import make_env


def test_obs_camera_is_pitch_then_yaw_normalised_to_their_limits():
    env = gym.make("CubeBagClean-v1", image_size=36, camera_fixed_deg=(-50.0, 120.0))
    try:
        obs, info = env.reset(seed=0)
        # pitch -50 in [-89, -30] -> 2 * 39 / 59 - 1; yaw 120 in [45, 135] -> 2 * 75 / 90 - 1
        np.testing.assert_allclose(obs["camera"], [2 * 39 / 59 - 1, 2 * 75 / 90 - 1],
                                   atol=1e-6)
        # A pure "up" move raises the elevation: the pitch entry falls, the yaw entry stays.
        obs2, *_ = env.step(np.array([0, 0, 0, 1, 0], dtype=np.float32))
        assert obs2["camera"][0] < obs["camera"][0] - 0.05
        assert obs2["camera"][1] == pytest.approx(obs["camera"][1], abs=0.02)
    finally:
        env.close()


def test_obs_ee_is_xyz_normalised_to_the_box():
    env = gym.make("CubeBagClean-v1", image_size=36)
    try:
        obs, info = env.reset(seed=0)
        cfg = env.unwrapped.config
        lo = info["ee_rest_world"] + np.asarray(cfg.ee_box_low)
        hi = info["ee_rest_world"] + np.asarray(cfg.ee_box_high)
        np.testing.assert_allclose(obs["ee"], 2 * (info["ee_world"] - lo) / (hi - lo) - 1,
                                   atol=1e-5)
        # +x moves only the first entry up.
        obs2, *_ = env.step(np.array([1, 0, 0, 0, 0], dtype=np.float32))
        d = obs2["ee"] - obs["ee"]
        assert d[0] > 0.01 and abs(d[1]) < 0.2 * d[0] and abs(d[2]) < 0.5 * d[0]
    finally:
        env.close()


def test_obs_davs_layout_v0_then_v1_left_then_v2_right():
    env = make_env("CubeBagClean-v1", {"image_size": 36}, "davs", omega=1.0)
    try:
        obs, info = env.reset(seed=1)
        f = obs["davs"]
        pitch, yaw = (float(x) for x in info["camera_pitch_yaw"])
        up, side = sphere.tangent_frame(pitch, yaw)
        normal = sphere.unit_from_pitch_yaw(pitch, yaw)  # outward normal at the camera

        def tangent(k):
            return f[k] * up + f[k + 1] * side

        t0, t1, t2 = tangent(3), tangent(5), tangent(7)
        # P1 is on the left of v0 seen from outside the sphere, P2 on the right.
        assert normal @ np.cross(t0, t1) > 1e-3
        assert normal @ np.cross(t0, t2) < -1e-3
        # theta1 is the angle v0-v1, theta2 the angle v0-v2 (both divided by pi).
        assert math.acos(np.clip(t0 @ t1, -1, 1)) == pytest.approx(math.pi * f[0], abs=1e-3)
        assert math.acos(np.clip(t0 @ t2, -1, 1)) == pytest.approx(math.pi * f[1], abs=1e-3)
        assert f[2] == 1.0
    finally:
        env.close()


def test_the_rigid_potential_compensates_the_camera_cube_distance():
    """Eq. 6's ``d`` is the camera's distance to the cube, not to the focus V0 (which is
    the sphere's radius ``r`` exactly): v0's top-down view sees the cube at reset."""
    from davs.envs.reward import Visibility, potential

    with pytest.warns(DeprecationWarning):
        env = gym.make("CubeBagClean-v0", image_size=36, camera_fixed_deg=(-89.0, 120.0))
    try:
        cfg = env.unwrapped.config
        pot = dict(radius=cfg.sphere_radius, cube_threshold=cfg.success_cube_fraction,
                   shaping_rigid=cfg.shaping_rigid, shaping_ring=cfg.shaping_ring)

        def phi(info):
            d = float(np.linalg.norm(info["camera_world"] - info["cube_world"]))
            return d, potential(Visibility(info["cube_fraction"], info["ring_visible"],
                                           len(info["ring_visible_mask"]), d), **pot)

        _, info0 = env.reset(seed=0)
        d0, phi0 = phi(info0)
        assert info0["cube_pixels"] > 0 and abs(d0 / cfg.sphere_radius - 1) > 0.01
        assert info0["potential"] == pytest.approx(phi0, rel=1e-9)
        *_, info1 = env.step(np.array([0, 0, 0, 0, 1], dtype=np.float32))
        d1, phi1 = phi(info1)
        assert info1["cube_pixels"] > 0 and info1["potential"] == pytest.approx(phi1, rel=1e-9)
        lam = cfg.shaping_rigid / cfg.success_cube_fraction
        rigid = lam * ((d1 / cfg.sphere_radius) ** 2 * info1["cube_fraction"]
                       - (d0 / cfg.sphere_radius) ** 2 * info0["cube_fraction"])
        assert info1["reward_terms"]["rigid"] == pytest.approx(rigid, rel=1e-9, abs=1e-12)
    finally:
        env.close()


class _ScriptedRewards(gym.Env):
    """Three steps with rewards 1, 2, 3, then termination."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self._t += 1
        done = self._t == 3
        info = {"sim_failure": None} if done else {}
        return np.zeros(1, dtype=np.float32), float(self._t), done, False, info


def test_run_episode_returns_undiscounted_and_discounted_sums():
    agent = Agent("fake", "CubeBagClean-v1", CubeBagConfig(), None,
                  lambda o, i: np.zeros(1), lambda i: None, gamma=0.5)
    ep = run_episode(agent, _ScriptedRewards(), seed=4)
    assert ep.length == 3 and ep.success
    assert ep.reward == 6.0
    assert ep.discounted_return == pytest.approx(1 + 0.5 * 2 + 0.25 * 3)


def test_methods_import_nothing_from_experiments(fresh_python):
    # methods sit below experiments: the rules they share live in davs.methods.rules
    out = fresh_python("import sys; import davs.methods.wrappers, davs.methods.servo, "
                       "davs.methods.scripted, davs.methods.rules; "
                       "print(sorted(m for m in sys.modules if m.startswith('davs.experiments')))")
    assert out.strip().splitlines()[-1] == "[]"


def test_the_report_reads_a_probe_without_importing_the_probe(fresh_python):
    # experiments sit below the probe (which runs episodes through experiments.evaluate):
    # the birth cells both name live in davs.envs.config
    probe = Path(__file__).resolve().parents[1] / "docs/probe/CubeBagClean-v5_t6_l5.json"
    out = fresh_python("import sys; from davs.experiments.report import read_probe; "
                       f"t6 = read_probe({str(probe)!r}).t6_by_cell; "
                       "print(*(t6[c] for c in [('fixed', 'fixed'), ('random', 'fixed'), "
                       "('fixed', 'random'), ('random', 'random')]), "
                       "'davs.probe' in sys.modules)")
    # the committed probe's four cells, each under its own births
    assert out.split() == ["1.0", "0.35", "1.0", "0.3", "False"]
    from davs.envs.config import BIRTH_CELLS
    from davs.probe import T6_CELLS

    assert T6_CELLS is BIRTH_CELLS


def test_the_rules_have_one_home():
    from davs.experiments import config
    from davs.methods import rules, wrappers

    assert config.check_method is rules.check_method is wrappers.check_method
    assert config.check_omega is rules.check_omega is wrappers.check_omega
    assert config.METHODS is rules.METHODS


def test_the_davs_agents_aliases_are_gone():
    # kept for one version (0.2.0), removed in 0.3.0
    assert importlib.util.find_spec("davs.agents") is None


def test_package_version_is_pyprojects():
    with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as fh:
        assert tomllib.load(fh)["project"]["version"] == davs.__version__
