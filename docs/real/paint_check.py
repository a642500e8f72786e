"""How much of the cube the sim backend's rim paint hides from perception.

Runs the davs_seed0 checkpoint on the sim backend (overhead SOI, scenes 0-4) and, at every
step where the sim's own segmentation shows more than 20 cube pixels, counts the blue
pixels perception finds in the policy image with the paint and with the paint hidden.

    PYTHONPATH=src python docs/real/paint_check.py
"""

import warnings

from davs.experiments.evaluate import load_agent
from davs.methods.wrappers import make_env
from davs.real import perception as P
from davs.real.config import load_config
from davs.real.env import ENV_ID
from davs.real.sim import SimLab, SimSceneReset

warnings.simplefilter("ignore")
cfg = load_config()
agent = load_agent("results/v0/clean_fixcam_fixee/davs_seed0")
lab = SimLab(cfg, agent.env_id, agent.env_config)
env = make_env(ENV_ID, {"rig": lab.rig("overhead"), "config": cfg,
                        "env_config": agent.env_config, "scene_reset": SimSceneReset(lab)},
               "davs", agent.omega, agent.gamma, stats=False)
fmap = env.unwrapped.perception.fov_map
true = seen = unpainted = frames = 0
for seed in range(5):
    obs, info = env.reset(seed=seed)
    agent.reset(info)
    while True:
        obs, _, term, trunc, info = env.step(agent.act(obs, info))
        gt = lab.ground_truth()
        if gt["cube_pixels"] > 20:
            with lab.paint.hidden():
                update, lab.paint.update = lab.paint.update, lambda: None
                frame = lab.camera.frame()
                lab.paint.update = update
            mask = P.hsv_mask(frame.color_rgb, cfg.colour.cube_hsv_low, cfg.colour.cube_hsv_high)
            frames += 1
            true += gt["cube_pixels"]
            seen += info["cube_pixels"]
            unpainted += int(fmap.apply(mask, 0).sum())
        if term or trunc:
            break
env.close()
print(f"{frames} frames: sim segmentation {true} cube pixels, perception {seen} "
      f"({100 * seen / true:.1f} %), perception without the paint {unpainted} "
      f"({100 * unpainted / true:.1f} %)")
