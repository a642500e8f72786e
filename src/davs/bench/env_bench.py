"""Env speed benchmark: steps/s and where the time goes (physics, render, perception, reward).

Run by ``davs bench env``. Returns a result dataclass; only the CLI prints. Beside the env it
times the speed reference, one action of a DEDO-style tote
(:func:`davs.sim.reference.dedo_tote_step`), in the same run, so that the ratio of the two
does not depend on how loaded the machine was.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from davs.env_specs import ENV_IDS

__all__ = ["EPISODE_LENGTHS", "EnvBenchResult", "bench_env"]

#: episode lengths (steps) whose whole-episode speed, resets included, is measured
EPISODE_LENGTHS = (40, 200)


@dataclass(frozen=True)
class EnvBenchResult:
    env_id: str
    steps_per_s_no_reset: float
    parts_ms_per_step: dict[str, float]
    reset_s_median: float
    reset_s_max: float
    steps_per_s_episode: dict[int, float]
    parallel_steps_per_s: list[float]
    #: largest distance (units) the cube moved over the first three zero-action steps of an
    #: episode, over the timed resets (the reset's "at rest" criterion: <= 0.005)
    cube_rest_motion_max: float
    dedo_nodes: int
    dedo_ms_per_action: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "steps_per_s_no_reset": self.steps_per_s_no_reset,
            "parts_ms_per_step": self.parts_ms_per_step,
            "reset_s_median": self.reset_s_median,
            "reset_s_max": self.reset_s_max,
            "steps_per_s_episode": self.steps_per_s_episode,
            "parallel_steps_per_s": self.parallel_steps_per_s,
            "cube_rest_motion_max": self.cube_rest_motion_max,
            "dedo_nodes": self.dedo_nodes,
            "dedo_ms_per_action": self.dedo_ms_per_action,
        }

    @property
    def ms_per_step(self) -> float:
        """Wall milliseconds of one env step, everything included (resets excluded)."""
        return 1000.0 / self.steps_per_s_no_reset

    @property
    def reset_steps_median(self) -> float:
        """The median reset in units of env steps."""
        return 1000.0 * self.reset_s_median / self.ms_per_step

    @property
    def speedup_vs_dedo(self) -> float:
        """How many env steps run in the time of one DEDO-style tote action."""
        return self.dedo_ms_per_action / self.ms_per_step

    def summary(self) -> dict[str, Any]:
        """The figures of issue 11, the last line ``davs bench env`` prints.

        ``ms_per_step`` has the parts physics, render, perception and reward;
        ``episode_steps_per_second`` maps each episode length (a string, as JSON keys are)
        to its steps/s with resets included. ``reset_steps_median`` is the median reset in
        env steps, ``cube_rest_motion_max`` the cube's largest motion over an episode's
        first three zero-action steps, ``speedup_vs_dedo`` the DEDO-style tote action's
        time over the env step's (both measured in this run).
        """
        return {
            "steps_per_second": self.steps_per_s_no_reset,
            "ms_per_step": {k: self.parts_ms_per_step[k]
                            for k in ("physics", "render", "perception", "reward")},
            "reset_ms_median": 1000.0 * self.reset_s_median,
            "reset_ms_max": 1000.0 * self.reset_s_max,
            "episode_steps_per_second": {str(n): v for n, v in self.steps_per_s_episode.items()},
            "reset_steps_median": self.reset_steps_median,
            "cube_rest_motion_max": self.cube_rest_motion_max,
            "dedo_ms_per_action": self.dedo_ms_per_action,
            "speedup_vs_dedo": self.speedup_vs_dedo,
        }


def _no_reset_run(env_id: str, steps: int, seed: int) -> tuple[float, dict[str, float]]:
    import davs  # noqa: F401

    env = gym.make(env_id, max_steps=10**6).unwrapped
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    t_before = dict(env.timing())
    t0 = time.perf_counter()
    done, reset_time = 0, 0.0
    while done < steps:
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
        done += 1
        if term or trunc:  # rare with random actions; keep going on a new scene
            t_r = time.perf_counter()
            env.reset(seed=seed + done)
            reset_time += time.perf_counter() - t_r
    wall = time.perf_counter() - t0 - reset_time
    t_after = env.timing()
    parts = {k: 1000.0 * (t_after[k] - t_before[k]) / steps for k in t_after}
    env.close()
    return steps / wall, parts


def _worker(args: tuple[str, int, int]) -> float:
    return _no_reset_run(*args)[0]


def bench_env(
    env_id: str = ENV_IDS[0], steps: int = 300, resets: int = 5, seed: int = 0,
    dedo_actions: int = 150,
) -> EnvBenchResult:
    """Measure the env (random actions; rendering and reward included).

    Args:
        env_id: env to measure.
        steps: steps per measurement.
        resets: resets timed (after one untimed reset that fills the process's caches; the
            first reset of a process settles the empty bag once, see the task sheet).
        seed: first seed.
        dedo_actions: actions of the DEDO-style reference timed.
    """
    import davs  # noqa: F401
    from davs.sim.reference import dedo_tote_step

    sps, parts = _no_reset_run(env_id, steps, seed)
    dedo = dedo_tote_step(actions=dedo_actions, seed=seed)
    env = gym.make(env_id).unwrapped
    env.reset(seed=seed + resets)
    times, rest = [], []
    zero = np.zeros(5, dtype=np.float32)
    for k in range(resets):
        t0 = time.perf_counter()
        _, info = env.reset(seed=seed + k)
        times.append(time.perf_counter() - t0)
        cube0 = info["cube_world"]
        for _ in range(3):
            _, _, term, trunc, info = env.step(zero)
            if term or trunc:
                break
        rest.append(float(np.linalg.norm(info["cube_world"] - cube0)))
    env.close()
    episode = {}
    rng = np.random.default_rng(seed)
    for length in EPISODE_LENGTHS:
        env = gym.make(env_id, max_steps=length).unwrapped
        n_eps = max(1, steps // length)
        t0 = time.perf_counter()
        total = 0
        for k in range(n_eps):
            env.reset(seed=seed + k)
            while True:
                _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
                total += 1
                if term or trunc:
                    break
        episode[length] = total / (time.perf_counter() - t0)
        env.close()
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        par = pool.map(_worker, [(env_id, steps, seed), (env_id, steps, seed + 1)])
    return EnvBenchResult(
        env_id=env_id,
        steps_per_s_no_reset=sps,
        parts_ms_per_step=parts,
        reset_s_median=float(np.median(times)),
        reset_s_max=float(np.max(times)),
        steps_per_s_episode=episode,
        parallel_steps_per_s=[float(x) for x in par],
        cube_rest_motion_max=max(rest),
        dedo_nodes=dedo.nodes,
        dedo_ms_per_action=dedo.ms_per_action,
    )
