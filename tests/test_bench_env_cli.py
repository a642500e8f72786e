"""``davs bench env`` ends with one JSON line of the issue-11 figures (format only: the
figures of a tiny run on a loaded machine mean nothing, so no value is bounded in time)."""

import functools
import json
import math

from davs.bench import env_bench
from davs.cli import main
from davs.sim import reference


def test_bench_env_last_line_is_the_summary_json(capsys, monkeypatch):
    # Short episodes so that the run stays tiny; the measurement itself is unchanged.
    monkeypatch.setattr(env_bench, "EPISODE_LENGTHS", (3,))
    # One untimed DEDO action instead of 20 (the 25 actions were a quarter of the test's
    # time); the timed ones are those of --dedo-actions, as in a real run.
    monkeypatch.setattr(reference, "dedo_tote_step",
                        functools.partial(reference.dedo_tote_step, warmup=1))
    assert main(["bench", "env", "--steps", "2", "--resets", "2", "--dedo-actions", "5"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) > 1  # the human-readable lines come first
    summary = json.loads(lines[-1])
    assert set(summary) == {"steps_per_second", "ms_per_step", "reset_ms_median",
                            "reset_ms_max", "episode_steps_per_second", "reset_steps_median",
                            "cube_rest_motion_max", "dedo_ms_per_action", "speedup_vs_dedo"}
    parts = summary["ms_per_step"]
    assert set(parts) == {"physics", "render", "perception", "reward"}
    assert all(math.isfinite(v) and v >= 0 for v in parts.values())
    assert parts["physics"] > 0 and parts["render"] > 0
    sps = summary["steps_per_second"]
    assert math.isfinite(sps) and sps > 0
    # ms per step of the parts fit in the measured step time (catches a per-second slip)
    assert sum(parts.values()) <= 1000.0 / sps
    # A reset loads a scene and settles it for tens of physics steps: milliseconds, not s.
    assert summary["reset_ms_max"] >= summary["reset_ms_median"] > 5.0
    # the ratios are the figures they are made of, in the same units
    step_ms = 1000.0 / sps
    assert math.isclose(summary["reset_steps_median"], summary["reset_ms_median"] / step_ms)
    assert math.isclose(summary["speedup_vs_dedo"], summary["dedo_ms_per_action"] / step_ms)
    assert summary["dedo_ms_per_action"] > 1.0  # 8 steps of a 1277-node cloth
    assert 0.0 <= summary["cube_rest_motion_max"] < 0.05
    assert set(summary["episode_steps_per_second"]) == {"3"}
    assert summary["episode_steps_per_second"]["3"] > 0
