"""Why the real loop's perceived ring fraction lagged the sim's on v3.

The real loop's SOI bins the rim pixels by azimuth into 36 bins about a vertical line; it
was V0's, and v3's V0 lies some 0.5 units (xy) off the rim's centroid, outside the mouth.
This bins the sim's own visible rim (16 points along each rim edge whose two vertices are
visible) the same way, about V0, about the bag's axis (V0 less ``focus_offset``: the fix)
and about the rim's centroid, beside the sim's ring fraction (visible rim vertices over
36). "all@V0" bins the whole rim about V0, the most that binning about V0 could give.
``davs evaluate``'s agent (ppo seed 0) on scenes 0 and 1, every second action:

    python results/v3/clean_fixcam_fixee/deploy/ring_bins.py \\
        > results/v3/clean_fixcam_fixee/deploy/ring_bins.txt
"""

import math

import numpy as np

from davs.experiments.evaluate import load_agent, run_episode

BINS = 36
agent = load_agent("results/v3/clean_fixcam_fixee/ppo_seed0")
env = agent.make_env()
base = env.unwrapped


def binned(rim: np.ndarray, mask: np.ndarray, centre: np.ndarray, dense: int = 16) -> float:
    """Fraction of the azimuth bins about ``centre`` that the visible rim reaches."""
    pts = []
    for i in range(len(rim)):
        j = (i + 1) % len(rim)
        if mask[i] and mask[j]:
            t = np.linspace(0, 1, dense, endpoint=False)[:, None]
            pts.append(rim[i] + t * (rim[j] - rim[i]))
        elif mask[i]:
            pts.append(rim[i][None])
    if not pts:
        return 0.0
    p = np.concatenate(pts)
    az = np.arctan2(p[:, 1] - centre[1], p[:, 0] - centre[0])
    idx = np.minimum(((az + math.pi) / (2 * math.pi) * BINS).astype(int), BINS - 1)
    return len(np.unique(idx)) / BINS


def main() -> None:
    for seed in (0, 1):
        rows = []

        def hook(obs, info, action, rows=rows):
            sc = base.scene
            rim = sc.bag_nodes_world()[sc.mesh.rim]
            mask = np.asarray(info["ring_visible_mask"], bool)
            v0 = np.asarray(base.camera.focus_world)
            axis = v0 - np.asarray(base.config.focus_offset)
            c = rim.mean(axis=0)
            rows.append((len(rows), float(info["ring_fraction"]), binned(rim, mask, v0),
                         binned(rim, mask, axis), binned(rim, mask, c),
                         binned(rim, np.ones_like(mask), v0),
                         float(np.linalg.norm((c - v0)[:2]))))

        ep = run_episode(agent, env, seed, on_step=hook)
        print(f"scene {seed}: success {ep.success} in {ep.length} actions")
        print("  action  sim ring  binned: @V0  @axis  @centroid  all@V0  |centroid - V0|xy")
        for r in rows[::2] + ([rows[-1]] if len(rows) % 2 == 0 else []):
            print(f"  {r[0]:6d}  {r[1]:8.2f}  {r[2]:11.2f}  {r[3]:5.2f}  {r[4]:9.2f}  "
                  f"{r[5]:6.2f}  {r[6]:17.2f}")


if __name__ == "__main__":
    main()
