"""Evaluate a committed checkpoint on a few scenes, with the package's evaluation API.

Loads the final checkpoint of a run under ``results/`` (by default ``davs`` seed 1 of the
first task-v3 result, trained on CubeBagClean-v3 with fixed camera and fixed EE), runs it
deterministically on scenes 0, 1, ... of CubeBagClean-v5 (the same task as
CubeBagClean-v3, bit for bit) and sets each episode beside the committed evaluation of the
same scene (the run's ``eval.json``, 100 scenes, written by ``davs evaluate``)::

    python examples/evaluate_checkpoint.py                       # 5 scenes
    python examples/evaluate_checkpoint.py --episodes 2 --out /tmp/x/eval.json
    python examples/evaluate_checkpoint.py --checkpoint results/v3/clean_fixcam_fixee/ppo_seed0

The same as ``davs evaluate --checkpoint RUN --env CubeBagClean-v5 --episodes N --out FILE``.
Each scene ends at the same step with the same success as in the committed file; the reward
can differ in its shaping by up to a tenth (the policy's float arithmetic in another
process), against some 18 100 for a success.
Needs the learning stack (torch, stable-baselines3), as the whole package does.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from davs.experiments.checkpoint import resolve_checkpoint
from davs.experiments.evaluate import evaluate

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "results" / "v3" / "clean_fixcam_fixee" / "davs_seed1"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(RUN),
                    help="a run folder, its final/ or a model.zip (default: davs seed 1 of "
                         "results/v3)")
    ap.add_argument("--env", default="CubeBagClean-v5", help="the env id (default %(default)s)")
    ap.add_argument("--episodes", type=int, default=5, help="scenes 0 .. N-1 (default 5)")
    ap.add_argument("--out", default=None, help="also write the evaluation JSON there")
    args = ap.parse_args(argv)

    def show(ep) -> None:
        print(f"scene {ep.seed:3d}: success {int(ep.success)}  length {ep.length:3d}"
              f"  reward {ep.reward:9.1f}")

    # The births the run was trained (and its eval.json evaluated) with: on another task
    # version's id, evaluate() starts from that version's defaults (fixed births) otherwise.
    trained = resolve_checkpoint(args.checkpoint).config.env
    births = {"camera_birth": trained.camera_birth, "ee_birth": trained.ee_birth}
    result = evaluate(args.checkpoint, env_id=args.env, episodes=args.episodes,
                      seed_start=0, overrides=births, out=args.out, on_episode=show)
    meta, summary = result["meta"], result["summary"]
    lo, hi = summary["success_rate_ci95"]
    print(f"{meta['method']} (seed {meta['train_seed']}, {meta['num_timesteps']} env steps,"
          f" trained on {meta['train_env_id']}) on {meta['env_id']}, camera birth"
          f" {meta['camera_birth']}, EE birth {meta['ee_birth']}:"
          f" success {summary['success_rate']:.0%} (95 % interval"
          f" {lo:.0%}-{hi:.0%}), mean length {summary['mean_length']:.1f}")

    # The run's committed evaluation: eval.json in the run folder (above final/ or model.zip).
    run = Path(args.checkpoint)
    run = run if run.is_dir() else run.parent
    committed = next((p / "eval.json" for p in (run, run.parent)
                      if (p / "eval.json").exists()), None)
    if committed is not None:
        rows = {e["seed"]: e for e in json.loads(committed.read_text())["episodes"]}
        same = [e for e in result["episodes"] if e["seed"] in rows
                and (rows[e["seed"]]["success"], rows[e["seed"]]["length"])
                == (e["success"], e["length"])]
        name = committed.relative_to(ROOT) if committed.is_relative_to(ROOT) else committed
        print(f"committed {name}: {len(same)} of {len(result['episodes'])} scenes give the"
              " same success and length")
    if args.out:
        print("wrote", args.out)
    return result


if __name__ == "__main__":
    main()
