"""Is the EE box's corner where ppo's random-EE actor settles a local maximum of Eq. 6's Phi?

Issue 20's second cell: `ppo` seed 0 drives the EE to (+0.3, +0.4, -0.6) from rest (the
EE box's corner) and stays there, Phi flat at about 4.2. This measures, on CubeBagClean-v3
(= -v4) with fixed births, scenes 0-9:

* the *line out*: the EE driven from rest to fractions 0, 0.25, 0.5, 0.75, 1 of the way
  to the corner (a fresh reset for each), held 40 actions;
* the *way back*: from the corner, the EE driven in 5 equal legs towards the oracle's
  opening target (rest + (-1.5, 0, 0.6)), held 10 actions after each leg.

At each point: the best Phi over the probe's 12 x 7 camera grid (the camera's best
answer to that EE state) and the mouth area. A local maximum at the corner shows as a
way back that first falls below the corner's best Phi.

    cd results/v3/clean_fixcam_randee/corner && python corner_probe.py > corner_probe.txt
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs
from davs.probe import camera_grid

CORNER = np.array([0.3, 0.4, -0.6])
OPEN = np.array([-1.5, 0.0, 0.6])


def drive(env, target_world, hold):
    u = env.unwrapped
    speed = u.config.ee_max_speed * u.scene.params.time_step * u.scene.params.substeps
    arrived, info = None, {}
    for k in range(200):
        err = target_world - u.scene.ee_world()
        if arrived is None and float(np.max(np.abs(err))) < 0.02:
            arrived = k
        if arrived is not None and k >= arrived + hold:
            return "held", info
        a = np.zeros(5, dtype=np.float32)
        a[:3] = np.clip(err / speed, -1.0, 1.0)
        _, _, term, trunc, info = env.step(a)
        if info.get("sim_failure"):
            return info["sim_failure"], info
        if term or trunc:
            return "ended", info
    return "not reached", info


def measure(env, grid):
    phis = [env.unwrapped.view_from(p, y)["potential"] for p, y in grid]
    i = int(np.argmax(phis))
    return phis[i], grid[i]


def row(seed, leg, f, end, phi, pose, mouth) -> None:
    print(f"{seed:5d}  {leg:9s}  {f:4.2f}  {end:6s}  {phi:8.3f}  "
          f"({pose[0]:6.1f}, {pose[1]:5.1f})  {mouth:.3f}", flush=True)


def main() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make("CubeBagClean-v3")
    grid = camera_grid(env.unwrapped.config)
    print("scene  leg        frac  end     best_phi  at_pose(pitch,yaw)  mouth_area")
    for seed in range(10):
        for f in (0.0, 0.25, 0.5, 0.75, 1.0):
            _, info = env.reset(seed=seed)
            rest = np.asarray(info["ee_rest_world"])
            end, last = drive(env, rest + f * CORNER, hold=40)
            phi, pose = measure(env, grid)
            mouth = last.get("mouth_area", info["mouth_area"])
            row(seed, "out", f, end, phi, pose, mouth)
        for k in range(1, 6):
            f = k / 5
            end, last = drive(env, rest + CORNER + f * (OPEN - CORNER), hold=10)
            phi, pose = measure(env, grid)
            mouth = last.get("mouth_area", float("nan"))
            row(seed, "back", f, end, phi, pose, mouth)
            if end != "held":
                break
    env.close()


if __name__ == "__main__":
    main()
