"""Screen CubeBagObst disc candidates on a few scenes, the way ``davs probe-task`` measures
them: T3 and T4 (the oracle's EE opens, camera still, then the 12 x 7 grid), L3 (camera at
the oracle's look pose, the oracle's EE opens), the oracle's episode from fixed births (T5
and L2), and T6 in the random camera / random EE cell (scene 0's oracle actions replayed
blind). One JSON line per candidate.

    python docs/probe/v5-calibration/screen.py SCENES T6_SCENES \\
        '[{"obstacle_offset": [-0.5, 0, 0.9], "look": [-72, 122]}]'

Each candidate is ``gym.make`` keywords of CubeBagObst-v5 (disc fields given in full) plus
``look``, the Obst oracle's look pose (pitch, yaw in deg); the first three lines of
``screen.jsonl`` ran on CubeBagObst-v4, whose disc they name by giving only ``look``.
``--map`` prints, per scene, the opened bag's grid (cube pixels / rim fraction per pose)
instead.
"""

import json
import math
import sys
import time

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs
from davs.envs.config import CubeBagConfig
from davs.geometry import sphere
from davs.ladder import ladder, ladder_delta
from davs.methods.scripted import V3_OPEN_OFFSET, OraclePolicy
from davs.probe import _actor_ladder, _grid, _open_with_oracle, _Replay, _run, camera_grid

ENV = "CubeBagObst-v5"


def oracle(look):
    return OraclePolicy(open_offset=V3_OPEN_OFFSET, look_pitch_yaw_deg=tuple(look))


def lad_summary(traces, delta):
    lads = [ladder(t[:-1], delta, after=t[-1]) for t in traces if t and len(t) > 1]
    if not lads:
        return None
    lp = [lad.longest_plateau for lad in lads]
    return {"median_plateau": float(np.median(lp)), "max_plateau": int(max(lp)),
            "first_rise": int(max(lad.first_rise for lad in lads)),
            "drawdown": round(float(max(lad.drawdown for lad in lads)), 3),
            "plateaus": lp, "first_rises": [lad.first_rise for lad in lads]}


def screen(cand, scenes, t6_scenes, show_map=False):
    t0 = time.perf_counter()
    cand = dict(cand)
    look = cand.pop("look")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in cand.items()}
    cfg = CubeBagConfig.for_env(ENV, **kwargs)
    grid = camera_grid(cfg)
    step_rad = math.radians(cfg.camera_max_step_deg)
    birth = sphere.unit_from_pitch_yaw(*np.radians(cfg.camera_fixed_deg))
    thr = cfg.success_cube_fraction * cfg.image_size ** 2
    delta = ladder_delta(cfg.shaping_rigid, cfg.shaping_ring)
    env = gym.make(ENV, **kwargs)
    out = {"candidate": {**cand, "look": look}, "t3": [], "t4": [], "nearest": [],
           "oracle": [], "oracle_len": [], "l3_end": []}
    l2, l3 = [], []
    for s in scenes:
        if _open_with_oracle(env, oracle(look), s):
            out["t3"].append(None)
            continue
        views = _grid(env, grid)
        if show_map:
            yaws = [round(y) for y in np.linspace(*cfg.yaw_limits_deg, 7)]
            print(f"scene {s}: pitch rows x yaw {yaws}")
            for i in range(12):
                row = views[i * 7:(i + 1) * 7]
                print(f"{row[0]['pitch_deg']:6.1f} " + " ".join(
                    f"{v['cube_pixels']:4d}/{v['ring_fraction']:.2f}{'*' if v['success'] else ' '}"
                    for v in row))
        ring_ok = [v for v in views if v["ring_fraction"] >= cfg.success_ring_fraction]
        out["t3"].append(round(max((v["cube_pixels"] for v in ring_ok), default=0) / thr, 3))
        hits = sorted((sphere.distance(birth, sphere.unit_from_pitch_yaw(
            math.radians(v["pitch_deg"]), math.radians(v["yaw_deg"]))), v["pitch_deg"],
            v["yaw_deg"]) for v in views if v["success"])
        out["t4"].append(math.ceil(hits[0][0] / step_rad - 1e-9) if hits else -1)
        out["nearest"].append([round(hits[0][1]), round(hits[0][2])] if hits else None)
        trace, end, _ = _actor_ladder(env, oracle(look), s)
        out["l3_end"].append(end)
        l3.append(trace)
        phi = []
        r = _run(env, oracle(look), s, phi=phi)
        out["oracle"].append(bool(r["success"]))
        out["oracle_len"].append(r["length"])
        l2.append(phi[:r["length"] + 1] if r["success"] else None)
    actions = []
    if t6_scenes:
        _run(env, oracle(look), 0, record=actions)
    env.close()
    out["l2"] = lad_summary(l2, delta)
    out["l3"] = lad_summary(l3, delta)
    ok = [x for x in out["t3"] if x is not None]
    out["t3_median"] = float(np.median(ok)) if ok else None
    t4 = [x for x in out["t4"] if x >= 0]
    out["t4_min"] = min(t4) if t4 else -1
    out["oracle_rate"] = float(np.mean(out["oracle"])) if out["oracle"] else None
    if t6_scenes:
        renv = gym.make(ENV, camera_birth="random", ee_birth="random", **kwargs)
        runs = [_run(renv, _Replay(actions), s) for s in t6_scenes]
        renv.close()
        out["t6_randrand"] = float(np.mean([r["success"] for r in runs]))
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--map"]
    n, n6, cands = int(args[0]), int(args[1]), json.loads(args[2])
    for c in cands:
        print(json.dumps(screen(c, list(range(n)), list(range(n6)), "--map" in sys.argv)),
              flush=True)
