"""Tests of :mod:`davs.experiments.evaluate` that need no simulation: the env a checkpoint
is evaluated on, and what each episode's row records."""

from __future__ import annotations

import numpy as np
import pytest

from davs.envs.config import OPTION_DEFAULTS, CubeBagConfig
from davs.experiments.evaluate import _env_config


def test_a_checkpoint_of_another_task_version_keeps_its_births_on_the_new_one():
    """A v4 checkpoint trained with random births, evaluated on v5, lost them: the other
    version's defaults replaced the whole config, fixed births included."""
    base = CubeBagConfig.for_env("CubeBagClean-v4", camera_birth="random", ee_birth="random",
                                 dynamics="new", shape="unseen", image_size=48)
    cfg = _env_config(base, "CubeBagClean-v5", {})
    assert (cfg.task_version, cfg.obstacle) == (5, False)
    assert (cfg.camera_birth, cfg.ee_birth, cfg.dynamics, cfg.shape, cfg.image_size) == (
        "random", "random", "new", "unseen", 48)
    # an override still wins over the checkpoint's option
    cfg = _env_config(base, "CubeBagObst-v5", {"ee_birth": "fixed"})
    assert (cfg.task_version, cfg.obstacle, cfg.camera_birth, cfg.ee_birth) == (
        5, True, "random", "fixed")


def test_the_other_versions_task_fields_are_its_own():
    # v0's camera step is 5 degrees, v5's 2: the task fields follow the evaluated id, the
    # episode options (OPTION_DEFAULTS) the checkpoint
    base = CubeBagConfig.for_env("CubeBagClean-v0", camera_birth="random")
    v5 = CubeBagConfig.for_env("CubeBagClean-v5")
    assert base.camera_max_step_deg != v5.camera_max_step_deg
    cfg = _env_config(base, "CubeBagClean-v5", {})
    assert cfg.camera_max_step_deg == v5.camera_max_step_deg
    assert cfg.to_dict() == v5.replace(camera_birth="random").to_dict()
    assert set(OPTION_DEFAULTS) >= {"camera_birth", "ee_birth", "dynamics", "shape"}


def test_the_same_version_keeps_the_checkpoints_config():
    base = CubeBagConfig.for_env("CubeBagClean-v5", ee_birth="random", camera_max_step_deg=5.0)
    cfg = _env_config(base, "CubeBagClean-v5", {"dynamics": "new"})
    assert (cfg.ee_birth, cfg.camera_max_step_deg, cfg.dynamics) == ("random", 5.0, "new")
    with pytest.raises(ValueError, match="cannot override"):
        _env_config(base, "CubeBagClean-v5", {"max_steps": 50})
    assert np.isfinite(cfg.camera_max_step_deg)


class _OneStep:
    """An env of one step whose reset ``info`` carries ``shape``."""

    def __init__(self, shape):
        self.shape = shape

    def reset(self, seed=None):
        info = {} if self.shape is None else {"shape": self.shape}
        return np.zeros(1, dtype=np.float32), info

    def step(self, action):
        return np.zeros(1, dtype=np.float32), 1.0, True, False, {"sim_failure": None}


@pytest.mark.parametrize("shape,index", [({"shape_index": 7, "height": 1.0}, 7),
                                         ({"shape_index": 0}, 0),
                                         ({"shape_index": -1}, None),  # the training shape
                                         ({"bag_mesh": "x.obj"}, None), (None, None)])
def test_each_episode_records_its_unseen_shape(shape, index):
    from dataclasses import asdict

    from davs.experiments.evaluate import Agent, run_episode

    agent = Agent("fake", "CubeBagClean-v5", CubeBagConfig(), None,
                  lambda o, i: np.zeros(1), lambda i: None)
    ep = run_episode(agent, _OneStep(shape), seed=3)
    assert ep.shape_index == index
    assert asdict(ep)["shape_index"] == index
    assert (ep.seed, ep.success, ep.length, ep.reward) == (3, True, 1, 1.0)


class _Truncated:
    """An env whose one episode is cut at the horizon after 2 steps (no failure)."""

    def reset(self, seed=None):
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return (np.zeros(1, dtype=np.float32), 0.5, False, self.t == 2,
                {"sim_failure": None, "success": False})


def test_an_episode_cut_at_the_horizon_is_no_success():
    from davs.experiments.evaluate import Agent, run_episode, summarize

    agent = Agent("fake", "CubeBagClean-v5", CubeBagConfig(), None,
                  lambda o, i: np.zeros(1), lambda i: None)
    ep = run_episode(agent, _Truncated(), seed=0)
    assert (ep.success, ep.length, ep.reward, ep.sim_failure) == (False, 2, 1.0, None)
    assert summarize([ep])["successes"] == 0
