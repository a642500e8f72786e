"""Physics candidates for a faster task version, on CubeBagClean-v3 with ``gym.make``
keywords: random full-speed actions in the 4 birth modes, then the oracle once per scene
(:func:`davs.probe.stability_check`), on scenes 0 .. N-1. One JSON line per candidate.

    python docs/probe/v3-speed/stability_candidates.py 3 60   # scenes, actions per scene
"""

import json
import sys
import time

from davs.probe import stability_check

CANDIDATES = {
    "sub4_dt1/250": {"physics_substeps": 4, "physics_time_step": 1 / 250},
    "sub6_dt1/375": {"physics_substeps": 6, "physics_time_step": 1 / 375},
    "spacing0.2": {"cloth_spacing": 0.2},
    "v3": {},
}

scenes, actions = int(sys.argv[1]), int(sys.argv[2])
for name, kwargs in CANDIDATES.items():
    t0 = time.perf_counter()
    st = stability_check("CubeBagClean-v3", episodes=scenes, seed=0, actions=actions,
                         env_kwargs=kwargs)
    d = st.summary()
    d.pop("failures")
    d.update(candidate=name, kwargs=kwargs, wall_s=time.perf_counter() - t0)
    print(json.dumps(d), flush=True)
