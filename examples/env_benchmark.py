"""The env as a Gymnasium benchmark: one random episode on CubeBagClean-v5.

Prints the observation and action spaces, the keys of ``info`` after ``reset`` and after a
step, and what the episode did::

    python examples/env_benchmark.py                        # one full episode (200 actions)
    python examples/env_benchmark.py --env CubeBagObst-v5 --max-steps 20 --image-size 36

Nothing here is specific to davs beyond ``import davs``, which registers the ids: any
Gymnasium agent can train on them. The env ends an episode itself, with ``terminated`` on
success and ``truncated`` after ``max_steps`` actions or on a simulation failure.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers CubeBagClean-v5 and CubeBagObst-v5


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="CubeBagClean-v5", help="an env id (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="the scene seed (default 0)")
    ap.add_argument("--max-steps", type=int, default=200,
                    help="actions per episode (the env's max_steps; default 200)")
    ap.add_argument("--image-size", type=int, default=64,
                    help="image side in pixels, 36 to 512 (default 64)")
    args = ap.parse_args(argv)

    env = gym.make(args.env, image_size=args.image_size, max_steps=args.max_steps)
    print("observation space:", env.observation_space)
    print("action space:     ", env.action_space)
    env.action_space.seed(args.seed)

    obs, info = env.reset(seed=args.seed)
    print("info keys at reset:", ", ".join(sorted(info)))
    total, steps, t0 = 0.0, 0, time.perf_counter()
    step_keys: list[str] = []
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += float(reward)
        steps += 1
        step_keys = sorted(info)
        if terminated or truncated:
            break
    seconds = time.perf_counter() - t0
    env.close()

    print("info keys at a step:", ", ".join(step_keys))
    print("image:", obs["image"].shape, obs["image"].dtype, "ee:", np.round(obs["ee"], 3),
          "camera:", np.round(obs["camera"], 3))
    result = {
        "env": args.env,
        "steps": steps,
        "return": round(total, 3),
        "success": bool(info["success"]),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "sim_failure": info.get("sim_failure"),
        "potential": round(float(info["potential"]), 4),
        "mouth_area": round(float(info["mouth_area"]), 4),
        "steps_per_second": round(steps / seconds, 1),
    }
    print("episode:", result)
    return result


if __name__ == "__main__":
    main()
