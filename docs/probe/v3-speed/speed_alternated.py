"""Env steps/s of physics candidates on CubeBagClean-v3, alternated (every candidate in
turn, three rounds) in one process: 300 random actions after a reset, resets excluded, the
loop of ``davs bench env``'s one-process figure, with the env's own timers' physics time per
action. One JSON line per candidate.

    python docs/probe/v3-speed/speed_alternated.py
"""

import json
import statistics
import time

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs

CANDIDATES = {
    "v3": {},
    "sub4": {"physics_substeps": 4, "physics_time_step": 1 / 250},
    "sub6": {"physics_substeps": 6, "physics_time_step": 1 / 375},
    "spacing0.2": {"cloth_spacing": 0.2},
    "sub6+spacing0.2": {"physics_substeps": 6, "physics_time_step": 1 / 375,
                        "cloth_spacing": 0.2},
}

rates: dict[str, list[float]] = {k: [] for k in CANDIDATES}
physics_ms: dict[str, list[float]] = {k: [] for k in CANDIDATES}
nodes: dict[str, int] = {}
for _ in range(3):
    for name, kwargs in CANDIDATES.items():
        env = gym.make("CubeBagClean-v3", max_steps=10**6, **kwargs).unwrapped
        env.reset(seed=0)
        nodes[name] = env.scene.mesh.num_nodes
        rng = np.random.default_rng(0)
        before = env.timing()["physics"]
        t0 = time.perf_counter()
        for _ in range(300):
            env.step(rng.uniform(-1, 1, 5).astype(np.float32))
        rates[name].append(300 / (time.perf_counter() - t0))
        physics_ms[name].append(1000 * (env.timing()["physics"] - before) / 300)
        env.close()
base = statistics.median(rates["v3"])
for name, kwargs in CANDIDATES.items():
    med = statistics.median(rates[name])
    print(json.dumps({"candidate": name, "kwargs": kwargs, "nodes": nodes[name],
                      "steps_per_s": [round(x, 1) for x in rates[name]],
                      "median": round(med, 1), "vs_v3": round(med / base, 2),
                      "physics_ms_per_action": [round(x, 2) for x in physics_ms[name]]}))
