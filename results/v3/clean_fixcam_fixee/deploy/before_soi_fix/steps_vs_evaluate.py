"""Step by step, the real loop (``davs deploy --backend sim``, sim-speed config, overhead
SOI) against ``davs evaluate``'s trace on the same scenes: camera pose, EE offset from rest,
cube fraction and ring fraction every 4 actions, and the safety events.

    python results/v3/clean_fixcam_fixee/deploy/before_soi_fix/steps_vs_evaluate.py \\
        > results/v3/clean_fixcam_fixee/deploy/before_soi_fix/steps_vs_evaluate.txt

The .txt was made before commits 2711964 and c4a1e9d (the example's actor box was v2's, the
SOI binned about V0); run now, the script shows the loop after them. The deploy's ring
fraction is the perceived one (rim points the SOI perception finds and the camera sees);
the trace's is the sim's (rim vertices the camera sees).
"""

import numpy as np

from davs.real.deploy import deploy

RUN = "results/v3/clean_fixcam_fixee"
rows: dict[int, list[tuple]] = {}


def hook(seed: int, info: dict) -> None:
    ee = np.asarray(info["ee_world"]) - np.asarray(info["ee_rest_world"])
    rows.setdefault(seed, []).append((
        int(info["t"]), np.degrees(info["camera_pitch_yaw"]).round(1).tolist(),
        ee.round(2).tolist(), round(float(info["cube_fraction"]), 4),
        round(float(info["ring_fraction"]), 2),
        sorted({str(e).split(" (")[0][:42] for e in info.get("safety", [])})))


deploy(f"{RUN}/ppo_seed0", backend="sim", config="docs/real/sim_speed.toml", episodes=2,
       seed_start=0, soi_source="overhead", on_step=hook)
trace = np.load(f"{RUN}/trace/ppo_seed0.npz")
for seed in (0, 1):
    print(f"scene {seed}: action, camera (pitch, yaw) deg, EE offset (units), cube, ring")
    for r in rows[seed][::4]:
        print("  deploy  ", *r)
    for t in range(0, int(trace["length"][seed]) + 1, 4):
        print("  evaluate", t, trace["camera_pitch_yaw_deg"][seed, t].round(1).tolist(),
              trace["ee_offset_world"][seed, t].round(2).tolist(),
              round(float(trace["cube_fraction"][seed, t]), 4),
              round(float(trace["ring_fraction"][seed, t]), 2))
