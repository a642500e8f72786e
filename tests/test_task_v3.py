"""Task v3 (the lid tote): what its calibration rests on, checked on a few scenes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import davs  # noqa: F401 - registers the envs
from davs.experiments.trace import TraceRecorder
from davs.methods.scripted import make_scripted


@pytest.fixture(scope="module")
def oracle_run():
    """One oracle episode on CubeBagClean-v5, scene 0, fixed births: (infos, rewards)."""
    env = gym.make("CubeBagClean-v5")
    try:
        obs, info = env.reset(seed=0)
        pol = make_scripted("oracle", task_version=3)
        pol.reset(info)
        infos, rewards, rec = [info], [], TraceRecorder(env.unwrapped.config.max_steps)
        rec.on_step(obs, info, None)
        for _ in range(80):
            a = pol(obs, info)
            obs, r, term, trunc, info = env.step(a)
            rec.on_step(obs, info, a)
            infos.append(info)
            rewards.append(r)
            if term or trunc:
                break
        rec.end_episode(0, len(rewards), bool(info["success"]))
        return infos, rewards, rec.arrays()
    finally:
        env.close()


def test_the_rim_is_hidden_from_the_fixed_birth():
    env = gym.make("CubeBagClean-v5")
    try:
        for seed in (0, 1, 2):
            _, info = env.reset(seed=seed)
            # L1: at most half the ring threshold (0.5)
            assert info["ring_fraction"] <= 0.25
            assert info["cube_pixels"] == 0
    finally:
        env.close()


def test_the_oracle_solves_scene_0_and_phi_pays_along_the_way(oracle_run):
    infos, rewards, _ = oracle_run
    assert infos[-1]["success"] and len(rewards) <= 60
    phi = np.array([i["potential"] for i in infos])
    # The shaping terms are the potential's differences (Eq. 6, potential-based).
    shaped = [i["reward_terms"]["rigid"] + i["reward_terms"]["ring"] for i in infos[1:]]
    np.testing.assert_allclose(shaped, np.diff(phi), atol=1e-9)
    # Phi climbs from the birth (no cube, at most a quarter of the rim: 5 * 0.25) to success.
    assert phi[0] <= 1.25 and phi[-1] > 5.0
    assert np.all(np.diff(phi[:-1]) > -0.6)  # no deep fall on the way


def test_the_mouth_opens_along_the_oracles_episode(oracle_run):
    infos, _, _ = oracle_run
    area = np.array([i["mouth_area"] for i in infos])
    assert 0.2 < area[0] < 0.5  # the slit, about 1.2 x 0.2 units plus the ends
    assert area[-1] > area[0] + 0.1


def test_the_trace_carries_phi_the_terms_and_the_opening(oracle_run):
    infos, rewards, tr = oracle_run
    n = len(infos)
    np.testing.assert_allclose(tr["potential"][0, :n], [i["potential"] for i in infos])
    np.testing.assert_allclose(tr["mouth_area"][0, :n], [i["mouth_area"] for i in infos])
    terms = tr["reward_rigid"][0] + tr["reward_ring"][0] + tr["reward_final"][0]
    np.testing.assert_allclose(terms[1:n], rewards)
    np.testing.assert_allclose(tr["reward"][0, 1:n], rewards)
    assert tr["reward_final"][0, n - 1] > 0 and tr["reward_final"][0, 0] == 0
    assert np.isnan(tr["potential"][0, n:]).all()
