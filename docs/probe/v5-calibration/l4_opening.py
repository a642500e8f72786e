"""Why CubeBagObst-v5 misses L4: the disc caps the oracle's EE rise (a diagnostic, not a
candidate: it changes nothing and measures the screened discs).

For each disc (v4's, candidates 6, 8 = v5, 9 and 10 of the screen, and no disc), the Obst
oracle's episode from fixed births on scenes 0-4: the EE's offset from rest at success (the
end of L4's opening direction) and that direction's angle to straight up. In every scene of
CubeBagObst-v5's and CubeBagClean-v4's 20-scene probes, L4's best held direction is straight
up, so L4 holds in a scene iff straight up lies within 60 deg of the opening direction (and
beats the rest by 2 delta). Run: ``python docs/probe/v5-calibration/l4_opening.py``;
its output is ``l4_opening.jsonl`` beside it.
"""

import json
import math

import gymnasium as gym
import numpy as np

import davs  # noqa: F401  (registers the ids)
from davs.methods.scripted import V3_OPEN_OFFSET, OraclePolicy

DISCS = {
    "v4 (-0.5, 0, 0.9) r 0.45, look (-72, 122)": ({"obstacle_offset": (-0.5, 0.0, 0.9),
                                                  "obstacle_radius": 0.45}, (-72, 122)),
    "6 (-0.35, 0.03, 1.2) r 0.30": ({"obstacle_offset": (-0.35, 0.03, 1.2),
                                     "obstacle_radius": 0.30}, (-70, 90)),
    "8 = v5 (-0.3, 0.03, 1.2) r 0.33": ({}, (-70, 90)),
    "9 (-0.35, 0.03, 1.3) r 0.33": ({"obstacle_offset": (-0.35, 0.03, 1.3),
                                     "obstacle_radius": 0.33}, (-70, 90)),
    "10 (-0.35, 0.03, 1.2) r 0.35": ({"obstacle_offset": (-0.35, 0.03, 1.2),
                                      "obstacle_radius": 0.35}, (-70, 90)),
    "no disc (r 0.01)": ({"obstacle_radius": 0.01}, (-70, 90)),
}


def main(scenes=range(5)):
    for name, (kwargs, look) in DISCS.items():
        env = gym.make("CubeBagObst-v5", **kwargs)
        ends, angles = [], []
        for s in scenes:
            obs, info = env.reset(seed=s)
            pol = OraclePolicy(open_offset=V3_OPEN_OFFSET, look_pitch_yaw_deg=look)
            pol.reset(info)
            rest = np.asarray(info["ee_rest_world"], dtype=float)
            top = -np.inf
            for _ in range(200):
                obs, _, term, trunc, info = env.step(pol(obs, info))
                top = max(top, float(info["ee_world"][2] - rest[2]))
                if term or trunc:
                    break
            d = np.asarray(info["ee_world"], dtype=float) - rest
            ends.append([round(float(x), 3) for x in d])
            angles.append(round(math.degrees(math.acos(d[2] / np.linalg.norm(d))), 1))
        env.close()
        print(json.dumps({"disc": name, "scenes": list(scenes), "ee_end_offset": ends,
                          "up_to_opening_deg": angles,
                          "l4_holds_by_angle": [a < 60.0 for a in angles]}), flush=True)


if __name__ == "__main__":
    main()
