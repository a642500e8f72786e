"""CubeBagObst disc candidates with physics keywords, on scenes 0 .. N-1: T3 and T4 as
``davs probe-task`` measures them (the oracle opens, camera still; the 12 x 7 grid), then
the oracle's whole episode from fixed births (T5). One JSON line per candidate.

    python docs/probe/v3-speed/obst_disc.py 20 \\
        '{"physics_substeps": 4, "physics_time_step": 0.004}' \\
        '[[[-0.4, 0, 0.9], [-72, 122]]]'

The last argument lists ``[disc centre, the oracle's look (pitch, yaw)]`` pairs.

With ``'{}'`` and v3's disc it gives the T4 of ``docs/probe/CubeBagObst-v3.json`` scene by
scene.
"""

import json
import math
import sys
import time

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs
from davs.envs.config import CubeBagConfig
from davs.experiments.evaluate import Agent, run_episode
from davs.geometry import sphere
from davs.methods.scripted import V3_OPEN_OFFSET, OraclePolicy
from davs.probe import _grid, _open_with_oracle, camera_grid

scenes, physics, candidates = int(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])
for offset, look in candidates:
    t0 = time.perf_counter()
    kwargs = dict(physics, obstacle_offset=tuple(offset))
    cfg = CubeBagConfig.for_env("CubeBagObst-v3", **kwargs)
    grid = camera_grid(cfg)
    step_rad = math.radians(cfg.camera_max_step_deg)
    birth = sphere.unit_from_pitch_yaw(*np.radians(cfg.camera_fixed_deg))
    thr = cfg.success_cube_fraction * cfg.image_size ** 2
    env = gym.make("CubeBagObst-v3", **kwargs)
    t3, t4, nearest, success, lengths = [], [], [], [], []
    for s in range(scenes):
        oracle = OraclePolicy(open_offset=V3_OPEN_OFFSET, look_pitch_yaw_deg=tuple(look))
        if _open_with_oracle(env, oracle, s):
            t3.append(None)
            t4.append(None)
            continue
        views = _grid(env, grid)
        ring_ok = [v for v in views if v["ring_fraction"] >= cfg.success_ring_fraction]
        t3.append(max((v["cube_pixels"] for v in ring_ok), default=0) / thr)
        hits = sorted((sphere.distance(birth, sphere.unit_from_pitch_yaw(
            math.radians(v["pitch_deg"]), math.radians(v["yaw_deg"]))), v["pitch_deg"],
            v["yaw_deg"]) for v in views if v["success"])
        t4.append(math.ceil(hits[0][0] / step_rad - 1e-9) if hits else -1)
        nearest.append([round(hits[0][1]), round(hits[0][2])] if hits else None)
        oracle = OraclePolicy(open_offset=V3_OPEN_OFFSET, look_pitch_yaw_deg=tuple(look))
        ep = run_episode(Agent("oracle", "CubeBagObst-v3", cfg, None, oracle, oracle.reset),
                         env, s)
        success.append(bool(ep.success))
        lengths.append(ep.length)
    env.close()
    ok = [x for x in t4 if x is not None and x >= 0]
    print(json.dumps({"obstacle_offset": offset, "look": look, "physics": physics,
                      "t3_median": float(np.median([x for x in t3 if x is not None])),
                      "t4_min": min(ok) if ok else -1, "t4": t4, "nearest_success_pose": nearest,
                      "oracle_success": float(np.mean(success)), "oracle_lengths": lengths,
                      "seconds": round(time.perf_counter() - t0, 1)}), flush=True)
