"""CLI commands of the bag environments: ``davs demo`` and ``davs bench env``."""

from __future__ import annotations

import argparse
import json
import logging

from davs.cli.args import (
    add_bag_mesh,
    add_verbose,
    int_at_least,
    out_dir,
    out_file,
    setup_logging,
)
from davs.env_specs import ALL_ENV_IDS, ENV_IDS
from davs.envs.config import ALLOWED, CubeBagConfig
from davs.experiments.config import SCRIPTED_POLICIES


def _demo(args: argparse.Namespace) -> int:
    import sys

    from davs.demo import run_demo

    setup_logging(args.verbose)
    kwargs = {"camera_birth": args.camera_birth, "ee_birth": args.ee_birth}
    if args.dynamics:
        kwargs["dynamics"] = args.dynamics
    if args.shape:
        kwargs["shape"] = args.shape
    if args.bag_mesh:
        kwargs["bag_mesh"] = args.bag_mesh
    def show(e) -> None:  # one line per episode, as it ends
        print(
            f"seed {e.seed:4d}  success {int(e.success)}  length {e.length:3d}  "
            f"reward {e.reward:9.1f}" + (f"  failure: {e.sim_failure}" if e.sim_failure else ""),
            flush=True,
        )

    try:
        res = run_demo(
            env_id=args.env,
            policy=args.policy,
            episodes=args.episodes,
            seed=args.seed,
            out_dir=args.out,
            video=not args.no_video,
            env_kwargs=kwargs,
            on_episode=show,
        )
    except ValueError as exc:  # a bad --bag-mesh or option value: one line, exit 2
        print(f"davs demo: error: {exc}", file=sys.stderr)
        return 2
    for name, path in res.files.items():
        print(f"wrote {name}: {path}")
    print(json.dumps(res.summary()))
    return 0


def _bench_env(args: argparse.Namespace) -> int:
    from davs.bench.env_bench import bench_env

    setup_logging(args.verbose)
    r = bench_env(args.env, steps=args.steps, resets=args.resets, seed=args.seed,
                  dedo_actions=args.dedo_actions)
    print(f"env {r.env_id}, random actions, rendering and reward included")
    print(f"  one process, resets excluded : {r.steps_per_s_no_reset:7.1f} steps/s")
    parts = ", ".join(f"{k} {v:.2f}" for k, v in r.parts_ms_per_step.items())
    print(f"  time per step (ms)           : {parts}")
    print(f"  reset                        : median {r.reset_s_median:.3f} s "
          f"({r.reset_steps_median:.1f} steps), max {r.reset_s_max:.3f} s; cube moved "
          f"<= {r.cube_rest_motion_max:.4f} units over 3 zero-action steps")
    for length, sps in r.steps_per_s_episode.items():
        print(f"  whole episodes of {length:3d} steps : {sps:7.1f} steps/s (resets included)")
    par = r.parallel_steps_per_s
    print(f"  two processes in parallel    : {par[0]:.1f} + {par[1]:.1f} = "
          f"{sum(par):.1f} steps/s")
    print(f"  DEDO-style tote ({r.dedo_nodes} nodes): {r.dedo_ms_per_action:.2f} ms per action, "
          f"{r.speedup_vs_dedo:.2f}x the env step's time")
    print(json.dumps(r.summary()))
    return 0


def _probe_task(args: argparse.Namespace) -> int:
    import sys

    setup_logging(args.verbose)
    kwargs = {k: v for k, v in (("dynamics", args.dynamics), ("shape", args.shape),
                                ("bag_mesh", args.bag_mesh)) if v}
    try:
        return _probe_or_stability(args, kwargs)
    except ValueError as exc:  # a bad --bag-mesh or option value: one line, exit 2
        print(f"davs probe-task: error: {exc}", file=sys.stderr)
        return 2


def _probe_or_stability(args: argparse.Namespace, kwargs: dict) -> int:
    from davs.probe import probe_task

    if args.stability:
        from davs.probe import stability_check

        st = stability_check(args.env, episodes=args.episodes, seed=args.seed,
                             actions=args.actions, env_kwargs=kwargs)
        for line in st.failures:
            print(f"simulation failure: {line}")
        print(f"{st.steps} random full-speed actions in 4 birth modes x {st.episodes} scenes, "
              f"then the oracle once per scene: {sum(st.sim_failures.values())} simulation "
              f"failure(s); largest edge stretch {st.max_stretch_random:.3f} (random) / "
              f"{st.max_stretch_oracle:.3f} (oracle), at the EE-held handle "
              f"{st.max_handle_stretch_random:.3f} / {st.max_handle_stretch_oracle:.3f}; "
              f"oracle successes {st.oracle_successes}/{st.episodes}")
        if args.out:
            with open(args.out, "w") as fh:
                json.dump(st.summary(), fh, indent=1)
            print(f"wrote {args.out}")
        print(json.dumps(st.summary()))
        return 0
    # an unknown property is probe_task's ValueError: one line, exit 2, before any env is made
    res = probe_task(args.env, episodes=args.episodes, seed=args.seed, env_kwargs=kwargs,
                     on_progress=print, properties=args.properties)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"summary": res.summary(), "per_scene": res.per_scene}, fh, indent=1)
        print(f"wrote {args.out}")
    print(json.dumps(res.summary()))
    return 0


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("demo", help="run a scripted policy, write video, filmstrip, results")
    d.add_argument("--env", default=ENV_IDS[0], choices=ALL_ENV_IDS)
    d.add_argument("--policy", default=SCRIPTED_POLICIES[0], choices=SCRIPTED_POLICIES)
    d.add_argument("--episodes", type=int_at_least(1), default=20)
    d.add_argument("--seed", "--seed-start", dest="seed", type=int_at_least(0), default=0,
                   help="first scene seed")
    d.add_argument("--out", type=out_dir, default="runs/demo", help="output folder")
    d.add_argument("--no-video", action="store_true", help="skip the video and filmstrip")
    defaults = CubeBagConfig()
    d.add_argument("--camera-birth", default=defaults.camera_birth,
                   choices=ALLOWED["camera_birth"])
    d.add_argument("--ee-birth", default=defaults.ee_birth, choices=ALLOWED["ee_birth"])
    d.add_argument("--dynamics", choices=ALLOWED["dynamics"])
    d.add_argument("--shape", choices=ALLOWED["shape"])
    add_bag_mesh(d)
    add_verbose(d)
    d.set_defaults(func=_demo)

    pt = sub.add_parser(
        "probe-task",
        help="measure the task properties T1-T6 (task v1), L1-L4 (task v3) and L5",
        description="Measure a bag task's structure on scenes seed .. seed + episodes - 1: "
                    "T1-T6 of task v1 (hidden when closed, opening takes work, clear success, "
                    "the camera must travel, neither arm alone, perception pays; T6 in each "
                    "of the four birth cells) and L1-L5 (the ring condition not met at "
                    "birth; Eq. 6's potential a ladder for both arms and for the actor alone; "
                    "no gradient away from opening; no trap at the EE box's corners). "
                    "Definitions in davs.probe and davs.ladder. Prints one line per "
                    "property, then the summary as one JSON line (t* and l* keys; null for "
                    "a property not measured); about an hour on 20 scenes, L5 half of it.")
    pt.add_argument("--env", default=ENV_IDS[0], choices=ALL_ENV_IDS)
    pt.add_argument("--episodes", type=int_at_least(1), default=20, help="scenes per property")
    pt.add_argument("--seed", "--seed-start", dest="seed", type=int_at_least(0), default=0,
                    help="first scene seed")
    pt.add_argument("--dynamics", choices=ALLOWED["dynamics"])
    pt.add_argument("--shape", choices=ALLOWED["shape"])
    add_bag_mesh(pt)
    pt.add_argument("--out", type=out_file,
                    help="JSON file for the summary and the per-scene values")
    pt.add_argument("--properties", metavar="LIST",
                    help="measure only these, a comma list of t1..t6, l1..l5 (those they "
                         "need come too: l4 takes t1, l1, t5 and l2); default all")
    pt.add_argument("--stability", action="store_true",
                    help="instead: random full-speed actions (--actions per scene) in each "
                         "of the 4 birth modes, then the oracle once per scene from fixed "
                         "births; count simulation failures and report the largest edge "
                         "stretch (any edge, and at the EE-held handle)")
    pt.add_argument("--actions", type=int_at_least(1), default=200,
                    help="with --stability: random actions per scene and birth mode")
    add_verbose(pt)
    pt.set_defaults(func=_probe_task)

    b = bench_sub.add_parser("env", help="env steps/s and time per part")
    b.add_argument("--env", default=ENV_IDS[0], choices=ALL_ENV_IDS)
    b.add_argument("--steps", type=int_at_least(1), default=400)
    b.add_argument("--resets", type=int_at_least(1), default=8)
    b.add_argument("--seed", type=int_at_least(0), default=0)
    b.add_argument("--dedo-actions", type=int_at_least(5), default=150,
                   help="actions of the DEDO-style reference tote timed")
    add_verbose(b)
    b.set_defaults(func=_bench_env)


logging.getLogger("davs").addHandler(logging.NullHandler())
