"""EpisodeStatsWrapper against a fake env with known rewards."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from davs.methods.wrappers import EpisodeStatsWrapper


class _Fake(gym.Env):
    observation_space = spaces.Box(-1, 1, (1,))
    action_space = spaces.Box(-1, 1, (1,))

    def __init__(self, rewards, success):
        self.rewards, self.success, self.t = rewards, success, 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        r = self.rewards[self.t]
        self.t += 1
        done = self.t == len(self.rewards)
        info = {"success": self.success and done, "sim_failure": None}
        return np.zeros(1, np.float32), r, done and self.success, done and not self.success, info


@pytest.mark.parametrize("success", [True, False])
def test_returns_and_discounted_returns(success):
    rewards = [1.0, -2.0, 0.5, 100.0]
    env = EpisodeStatsWrapper(_Fake(rewards, success), gamma=0.9)
    env.reset()
    for _ in rewards:
        _, _, term, trunc, info = env.step(np.zeros(1))
    st = info["episode_stats"]
    assert st["return"] == pytest.approx(sum(rewards))
    assert st["discounted_return"] == pytest.approx(1.0 - 2.0 * 0.9 + 0.5 * 0.81 + 100 * 0.729)
    assert st["length"] == 4 and st["success"] is success
    assert info["episode"]["r"] == pytest.approx(sum(rewards)) and info["episode"]["l"] == 4
    # a new episode starts from zero
    env.reset()
    _, _, _, _, info = env.step(np.zeros(1))
    assert "episode_stats" not in info


def test_sim_failure_counts_as_failure_of_full_length():
    """An episode ended by a simulation failure is a failure of length T_max (200)."""
    import dataclasses

    from davs.experiments.evaluate import load_agent, run_episode

    agent = load_agent(policy="oracle")
    # every step now counts as a runaway: the episode ends at t = 1 with a failure
    agent = dataclasses.replace(agent, env_config=agent.env_config.replace(max_step_seconds=1e-9))
    env = agent.make_env()
    try:
        ep = run_episode(agent, env, seed=0)
    finally:
        env.close()
    assert ep.sim_failure and "runaway" in ep.sim_failure
    assert not ep.success and ep.length == 200
