"""The task probe (T1-T6, L1-L4) of CubeBagClean-v3 with physics keywords: a candidate for a
faster task version, measured as ``davs probe-task`` measures a registered id.

    python docs/probe/v3-speed/probe_candidate.py '{"cloth_spacing": 0.2}' OUT.json
"""

import json
import sys

from davs.probe import probe_task

kwargs = json.loads(sys.argv[1])
res = probe_task("CubeBagClean-v3", episodes=20, seed=0, env_kwargs=kwargs,
                 on_progress=lambda m: print(m, flush=True))
with open(sys.argv[2], "w") as fh:
    json.dump({"summary": res.summary(), "per_scene": res.per_scene, "env_kwargs": kwargs}, fh,
              indent=1)
print(json.dumps(res.summary()))
