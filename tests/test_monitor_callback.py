"""MonitorCallback against a stand-in model: the CSV row of each finished episode (its
columns in :data:`MONITOR_COLUMNS` order) and the means it logs at a rollout's end."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from davs.experiments.monitor import MONITOR_COLUMNS, MonitorCallback
from davs.experiments.monitor_csv import read_monitor


class _Logger:
    def __init__(self):
        self.records = {}

    def record(self, key, value):
        self.records[key] = value


def _stats(ret, disc, length, success, failure=None, fallback=0):
    return {"episode_stats": {"return": ret, "discounted_return": disc, "length": length,
                              "success": success, "sim_failure": failure,
                              "davs_fallback": fallback}}


def test_each_finished_episode_is_one_row_of_its_own_numbers(tmp_path):
    path = tmp_path / "monitor.csv"
    model = SimpleNamespace(num_timesteps=0, logger=_Logger())
    cb = MonitorCallback(path, episode_offset=5)
    cb.init_callback(model)
    infos = [{}, {}]
    cb.on_training_start({"infos": infos}, {})
    # step 64: worker 1 ends a successful episode; step 128: worker 0 a failed one
    model.num_timesteps = 64
    infos[:] = [{}, _stats(17806.5, 9000.25, 23, True, fallback=2)]
    cb.on_step()
    model.num_timesteps = 128
    infos[:] = [_stats(-1.5, -0.75, 200, False, failure="runaway\nstep"), {}]
    cb.on_step()
    cb.on_rollout_end()
    cb.on_training_end()
    assert path.read_text().splitlines()[0].split(",") == list(MONITOR_COLUMNS)
    rows = read_monitor(path)
    for r in rows:
        r.pop("wall_seconds")
    assert rows == [
        {"timesteps": 64, "episode": 5, "env": 1, "return": 17806.5,
         "discounted_return": 9000.25, "length": 23, "success": True, "sim_failure": None,
         "davs_fallback": 2},
        {"timesteps": 128, "episode": 6, "env": 0, "return": -1.5,
         "discounted_return": -0.75, "length": 200, "success": False,
         "sim_failure": "runaway step", "davs_fallback": 0},
    ]
    rec = model.logger.records
    assert rec["rollout/success_rate"] == pytest.approx(0.5)
    # the discounted returns' mean (the paper's Fig. 4), not the undiscounted one
    assert rec["rollout/ep_disc_return_mean"] == pytest.approx((9000.25 - 0.75) / 2)
    assert (rec["rollout/sim_failures"], rec["rollout/davs_fallback_steps"]) == (1, 2)
